"""A careless ground station against the real processes (issue 15): ``sitl start``
(idle, twice real time) and ``flightstack start`` on free loopback ports, driven by
pymavlink on the API link. Every process is ended by its own pid (the Pair context
manager) and every wait is bounded.

* A mode change is never ACKed without being made: POSCTL, AUTO.LOITER, POSCTL within
  the duplicate window ends in POSCTL (the vehicle's HEARTBEAT custom_mode).
"""

import os
import time

import pytest

os.environ["MAVLINK20"] = "1"
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavutil  # noqa: E402 - after the MAVLink 2 environment

from bench.sitl_pair import Pair, wait_for_line  # noqa: E402
from flightstack import gcs as G  # noqa: E402
from tests.mavlink_client import command, drain, pump, udp_port  # noqa: E402

M = mavutil.mavlink
ACCEPTED = M.MAV_RESULT_ACCEPTED
POSCTL, LOITER = (3, 0), (4, 3)  # PX4 (main, sub) modes
SPEED = "2"  # sim seconds per wall second: the duplicate window is wall time (monotonic)


def _mode(hb) -> tuple[int, int]:
    """PX4 custom_mode = main << 16 | sub << 24."""
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def _heartbeats(m, n: int, timeout_s: float) -> list:
    """The vehicle's next ``n`` HEARTBEATs (the autopilot component)."""
    out, end = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
        if hb is not None and hb.get_srcComponent() == 1:
            out.append(hb)
    assert len(out) == n, f"{len(out)} of {n} HEARTBEATs in {timeout_s} s"
    return out


def _wait_mode(m, mode, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    seen = None
    while time.monotonic() < end:
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
        if hb is not None and hb.get_srcComponent() == 1:
            seen = _mode(hb)
            if seen == mode:
                return
    raise AssertionError(f"mode {mode} not seen in {timeout_s} s (last {seen})")


@pytest.fixture()
def vehicle():
    """(pair, connection): the pair up, a pymavlink ground station (255/190) on the API
    link that has seen the vehicle's HEARTBEAT."""
    api = udp_port()
    fs_args = ["--api-port", str(api), "--gcs-port", str(udp_port()),
               "--api-local-port", str(udp_port()), "--gcs-local-port", str(udp_port())]
    with Pair(["--scenario", "idle", "--speed", SPEED], fs_args, record=False) as pair:
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 120, pair.fs)
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api}", source_system=255,
                                       source_component=190)
        try:
            assert m.wait_heartbeat(timeout=15) is not None
            pump(m, 0.5)  # the first state samples (pre-arm: a position measurement)
            yield pair, m
        finally:
            m.close()


def _fly(m) -> None:
    assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert command(m, M.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
    _wait_mode(m, LOITER, 30)  # AUTO.LOITER at MIS_TAKEOFF_ALT


def _set_mode(m, mode, confirmation=0) -> int:
    """DO_SET_MODE (PX4 custom main / sub mode); the COMMAND_ACK result."""
    drain(m)
    m.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, confirmation,
                            M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode[0], mode[1], 0, 0, 0, 0)
    end = time.monotonic() + 5.0
    while time.monotonic() < end:
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is not None and ack.command == M.MAV_CMD_DO_SET_MODE:
            return ack.result
    raise AssertionError("no COMMAND_ACK for DO_SET_MODE")


@pytest.mark.parametrize("third_confirmation", [0, 1])
def test_mode_sequence_a_b_a_within_the_duplicate_window_ends_in_a(vehicle,
                                                                   third_confirmation):
    """POSCTL, AUTO.LOITER, POSCTL in flight, all ACCEPTED within the duplicate window:
    the vehicle ends in POSCTL. The third is a new command (confirmation 0), or looks
    like a retransmission of the first (confirmation 1) that the second superseded;
    either way it must be made, not answered from the cache. Then the reverse
    (LOITER, POSCTL, LOITER) ends in LOITER."""
    _pair, m = vehicle
    _fly(m)
    for a, b in ((POSCTL, LOITER), (LOITER, POSCTL)):
        t0 = time.monotonic()
        results = [_set_mode(m, a), _set_mode(m, b), _set_mode(m, a, third_confirmation)]
        dt = time.monotonic() - t0
        assert results == [ACCEPTED] * 3
        assert dt < G.DUPLICATE_WINDOW_S, f"the sequence took {dt:.2f} s: not within the window"
        # the mode the HEARTBEAT reports (1 Hz): A, and it stays A
        _wait_mode(m, a, 5)
        assert [_mode(hb) for hb in _heartbeats(m, 2, 5)] == [a, a]
