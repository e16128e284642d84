"""Simulator link lost under a ground-station flight: the flight stack stops commanding,
disarms, tells the ground station, keeps its links up, and takes a new simulator."""

import os
import signal
import time

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavutil  # noqa: E402

from bench.sitl_pair import Pair, wait_for_line  # noqa: E402
from tests.mavlink_client import command as _command  # noqa: E402
from tests.mavlink_client import pump  # noqa: E402
from tests.mavlink_client import udp_port as _udp_port  # noqa: E402

M = mavutil.mavlink


def _wait_text(m, needle, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
        if msg is not None and needle in msg.text:
            return time.monotonic()
    raise AssertionError(f"no STATUSTEXT with {needle!r}")


def _armed(m, timeout_s=3.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.5)
        if hb is not None and hb.get_srcComponent() == 1:
            return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    raise AssertionError("no heartbeat")


def test_flight_stack_waits_for_a_new_simulator():
    api = _udp_port()
    fs_args = ["--api-port", str(api), "--gcs-port", str(_udp_port()),
               "--api-local-port", str(_udp_port()), "--gcs-local-port", str(_udp_port())]
    with Pair(["--scenario", "idle", "--speed", "1"], fs_args, record=False) as pair:
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 120, pair.fs)
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api}", source_system=245,
                                       source_component=190)
        try:
            assert m.wait_heartbeat(timeout=10) is not None
            time.sleep(1.0)
            assert _command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            assert _command(m, M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
            pump(m, 3.0)  # climbing; read meanwhile, or the coming STATUSTEXT may be dropped
            t_kill = time.monotonic()
            pair.sitl.send_signal(signal.SIGKILL)
            pair.sitl.wait(timeout=10)
            t_said = _wait_text(m, "Simulator link lost", 10)
            print(f"simulator killed: reported after {t_said - t_kill:.3f} s")
            assert t_said - t_kill < 2.0
            assert pair.fs.poll() is None  # still there, links up
            assert not _armed(m)
            # The flight stack keeps answering ground stations meanwhile.
            assert _command(m, M.MAV_CMD_REQUEST_MESSAGE,
                            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
            # A new simulator on the same port: the flight stack connects to it.
            t_new = time.monotonic()
            pair.start_sitl()
            t_back = _wait_text(m, "Simulator link regained", 30)
            print(f"new simulator: connected {t_back - t_new:.2f} s after its start")
            pump(m, 1.5)
            assert _command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            assert _armed(m)
            assert _command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
        finally:
            m.close()
        assert "simulator link lost" in pair.log("flightstack")
