"""A careless ground station against the real processes (issue 15): ``sitl start``
(idle, twice real time) and ``flightstack start`` on free loopback ports, driven by
pymavlink on the API link. Every process is ended by its own pid (the Pair context
manager) and every wait is bounded.

* A mode change is never ACKed without being made: POSCTL, AUTO.LOITER, POSCTL within
  the duplicate window ends in POSCTL (the vehicle's HEARTBEAT custom_mode).
* ±inf is never "unset" (only NaN is): refused in mission items (the legacy float
  MISSION_ITEM) and in commands (DO_REPOSITION, NAV_TAKEOFF, DO_ORBIT; COMMAND_LONG and
  COMMAND_INT), the stored mission, the mode and the position unchanged.
"""

import math
import os
import time

import pytest

os.environ["MAVLINK20"] = "1"
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavutil  # noqa: E402 - after the MAVLink 2 environment

from bench.sitl_pair import Pair, wait_for_line  # noqa: E402
from flightstack import mavlink as G  # noqa: E402
from flightstack.params import load_params  # noqa: E402
from protocols import frames  # noqa: E402
from tests.mavlink_client import command, drain, pump, udp_port  # noqa: E402

M = mavutil.mavlink
ACCEPTED = M.MAV_RESULT_ACCEPTED
POSCTL, LOITER = (3, 0), (4, 3)  # PX4 (main, sub) modes
DENIED = M.MAV_RESULT_DENIED
INF, NAN = math.inf, math.nan
HOME = frames.PX4_HOME  # the flight stack's default geodetic home (the local origin)
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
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


def test_vfr_hud_throttle_is_the_hover_thrust(vehicle):
    """VFR_HUD.throttle is the collective thrust command relative to its maximum: 0 on the
    ground disarmed, about m g / (4 VEH_F_MAX) in a hover (1.9 kg, 16 N rotors: 29 %). It
    was always 0 (the link read a ``throttle_pct`` the commander never had)."""
    _pair, m = vehicle
    drain(m)
    hud = _recv(m, "VFR_HUD")
    assert hud is not None and hud.throttle == 0
    _fly(m)
    pump(m, 2.0)  # settled in the hover
    drain(m)
    veh = load_params().vehicle  # the shipped parameters, as the flight stack starts
    hover = 100 * veh.mass_kg * 9.80665 / (4 * veh.f_max_N)
    got = [_recv(m, "VFR_HUD").throttle for _ in range(8)]
    assert all(abs(x - hover) < 4.0 for x in got), (got, hover)


# --- ±inf -----------------------------------------------------------------------------------


def _recv(m, mtype, timeout_s=3.0, cond=None):
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        msg = m.recv_match(type=mtype, blocking=True, timeout=min(0.5, left))
        if msg is not None and (cond is None or cond(msg)):
            return msg
    return None


def _command_int(m, cmd, frame, p1=NAN, p2=NAN, p3=NAN, p4=NAN, x=0, y=0, z=NAN) -> int:
    drain(m)
    m.mav.command_int_send(1, 1, frame, cmd, 0, 0, p1, p2, p3, p4, x, y, z)
    ack = _recv(m, "COMMAND_ACK", 5.0, lambda a: a.command == cmd)
    assert ack is not None, f"no COMMAND_ACK for {cmd}"
    return ack.result


def _item(seq, command, lat_deg=0.0, lon_deg=0.0, z=0.0, p=(0.0, 0.0, 0.0, NAN)):
    """A mission item's fields (frame GLOBAL_RELATIVE_ALT: z above home), lat/lon in deg."""
    return dict(seq=seq, frame=REL, command=command, current=0, autocontinue=1,
                param1=p[0], param2=p[1], param3=p[2], param4=p[3], x=lat_deg, y=lon_deg, z=z)


def _upload(m, items, legacy):
    """Answer the vehicle's MISSION_REQUEST(_INT)s with ``items`` (legacy: the float
    MISSION_ITEM, else MISSION_ITEM_INT, 1e7 deg); the final MISSION_ACK's type."""
    drain(m)
    m.mav.mission_count_send(1, 1, len(items), 0)
    while True:
        msg = _recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5.0)
        assert msg is not None, "the mission upload stalled"
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        it = dict(items[msg.seq])
        if legacy:
            m.mav.mission_item_send(1, 1, **it)
        else:
            it["x"], it["y"] = round(it["x"] * 1e7), round(it["y"] * 1e7)
            m.mav.mission_item_int_send(1, 1, **it)


def _download(m) -> list:
    """The stored mission as (command, x, y, z) of MISSION_ITEM_INT."""
    drain(m)
    m.mav.mission_request_list_send(1, 1, 0)
    cnt = _recv(m, "MISSION_COUNT")
    assert cnt is not None
    out = []
    for seq in range(cnt.count):
        m.mav.mission_request_int_send(1, 1, seq, 0)
        it = _recv(m, "MISSION_ITEM_INT", cond=lambda x, s=seq: x.seq == s)
        assert it is not None, seq
        out.append((it.command, it.x, it.y, round(it.z, 3)))
    m.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, 0)
    return out


def _position_ned(m):
    pos = _recv(m, "LOCAL_POSITION_NED")
    assert pos is not None
    return pos.x, pos.y, pos.z


def test_infinite_coordinates_are_refused_and_change_nothing(vehicle):
    _pair, m = vehicle
    lat, lon, _ = frames.local_to_geodetic([3.0, 4.0, 0.0], HOME)  # 5 m from home
    # on the ground, armed: a take-off to an infinite altitude is refused (it was read as
    # "unset" and climbed to MIS_TAKEOFF_ALT); the vehicle stays on the ground
    assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, INF) == DENIED
    assert _command_int(m, M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL, z=INF) == DENIED
    pump(m, 1.0)
    assert _position_ned(m)[2] > -0.1, "it took off"
    assert _mode(_heartbeats(m, 1, 5)[0]) == POSCTL
    assert command(m, M.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
    _wait_mode(m, LOITER, 30)
    # a mission, then uploads with an infinite latitude / longitude (legacy float items)
    good = [_item(0, M.MAV_CMD_NAV_TAKEOFF, z=2.0),
            _item(1, M.MAV_CMD_NAV_WAYPOINT, lat, lon, 3.0)]
    assert _upload(m, good, legacy=False) == M.MAV_MISSION_ACCEPTED
    stored = _download(m)
    assert len(stored) == 2 and stored[1][1:3] == (round(lat * 1e7), round(lon * 1e7))
    for bad, want in (((INF, lon), M.MAV_MISSION_INVALID_PARAM5_X),
                      ((-INF, lon), M.MAV_MISSION_INVALID_PARAM5_X),
                      ((lat, INF), M.MAV_MISSION_INVALID_PARAM6_Y),
                      ((INF, -INF), M.MAV_MISSION_INVALID_PARAM5_X)):
        items = [good[0], _item(1, M.MAV_CMD_NAV_WAYPOINT, bad[0], bad[1], 3.0)]
        assert _upload(m, items, legacy=True) == want, bad
        assert _download(m) == stored  # unchanged
    # an infinite altitude in either form, an infinite speed or yaw
    items = [good[0], _item(1, M.MAV_CMD_NAV_WAYPOINT, lat, lon, INF)]
    assert _upload(m, items, legacy=False) == M.MAV_MISSION_INVALID_PARAM7
    items = [good[0], _item(1, M.MAV_CMD_NAV_WAYPOINT, lat, lon, 3.0, (0.0, 0.0, 0.0, INF))]
    assert _upload(m, items, legacy=True) == M.MAV_MISSION_INVALID_PARAM4
    assert _download(m) == stored
    # commands with coordinates: none is executed
    p0 = _position_ned(m)
    amsl = HOME.alt_m + 3.0
    lat7, lon7 = round(lat * 1e7), round(lon * 1e7)
    refused = [
        lambda: command(m, M.MAV_CMD_DO_REPOSITION, NAN, 1, NAN, NAN, INF, lon, amsl),
        lambda: command(m, M.MAV_CMD_DO_REPOSITION, NAN, 1, NAN, NAN, lat, -INF, amsl),
        lambda: command(m, M.MAV_CMD_DO_REPOSITION, NAN, 1, NAN, NAN, NAN, NAN, INF),
        lambda: command(m, M.MAV_CMD_DO_REPOSITION, INF, 1, NAN, NAN, lat, lon, amsl),
        lambda: _command_int(m, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL, x=lat7, y=lon7,
                             z=INF),
        lambda: _command_int(m, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL, p1=-INF, x=lat7,
                             y=lon7, z=amsl),
        lambda: command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, INF),
        lambda: command(m, M.MAV_CMD_DO_ORBIT, 2.0, 1.0, 0, NAN, -INF, lon, amsl),
        lambda: _command_int(m, M.MAV_CMD_DO_ORBIT, M.MAV_FRAME_GLOBAL, p1=2.0, p2=1.0,
                             x=lat7, y=lon7, z=-INF),
    ]
    results = [send() for send in refused]
    assert results == [DENIED] * len(refused)
    pump(m, 1.5)
    assert _mode(_heartbeats(m, 1, 5)[0]) == LOITER
    p1 = _position_ned(m)
    assert math.dist(p0, p1) < 0.3, (p0, p1)
    # and a finite reposition still works (the refusals left nothing behind)
    assert command(m, M.MAV_CMD_DO_REPOSITION, NAN, 1, NAN, NAN, lat, lon, amsl) == ACCEPTED
