"""Ground-station-side failsafes against the real processes, with their reaction times:
the GCS link lost (hold, then return: NAV_DLL_ACT 2) and the offboard stream lost
(position hold), seen by a pymavlink ground station as PX4's would see them."""

import os
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavutil  # noqa: E402

from bench.sitl_pair import ROOT, Pair, wait_for_line  # noqa: E402
from tests.mavlink_client import command as _command  # noqa: E402
from tests.mavlink_client import udp_port as _udp_port  # noqa: E402

M = mavutil.mavlink
DL_LOSS_T, FAIL_ACT_T = 5, 1.0


def _mode(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def _wait_mode(m, mode, timeout_s, heartbeat=False):
    """Until a vehicle HEARTBEAT shows ``mode``; returns the monotonic time it arrived."""
    end = time.monotonic() + timeout_s
    next_hb = 0.0
    while time.monotonic() < end:
        if heartbeat and time.monotonic() > next_hb:
            m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = time.monotonic() + 1.0
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
        if hb is not None and hb.get_srcComponent() == 1 and _mode(hb) == mode:
            return time.monotonic()
    raise AssertionError(f"mode {mode} not seen in {timeout_s} s")


def _params_file(tmp_path: Path) -> Path:
    text = (ROOT / "flightstack" / "params.toml").read_text()
    text = text.replace("com_dl_loss_t = 10", f"com_dl_loss_t = {DL_LOSS_T}")
    text = text.replace("com_fail_act_t = 5.0", f"com_fail_act_t = {FAIL_ACT_T}")
    out = tmp_path / "params.toml"
    out.write_text(text)
    return out


def _vehicle(tmp_path):
    api = _udp_port()
    fs_args = ["--api-port", str(api), "--gcs-port", str(_udp_port()),
               "--api-local-port", str(_udp_port()), "--gcs-local-port", str(_udp_port()),
               "--params", str(_params_file(tmp_path))]
    return api, Pair(["--scenario", "idle", "--speed", "1"], fs_args, record=False)


def _fly(m, alt_hb=True):
    assert m.wait_heartbeat(timeout=10) is not None
    time.sleep(1.0)
    m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert _command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert _command(m, M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
    _wait_mode(m, (4, 3), 20, heartbeat=alt_hb)  # AUTO.LOITER at the take-off altitude


def test_gcs_link_loss_holds_then_returns(tmp_path):
    api, pair = _vehicle(tmp_path)
    with pair:
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 120, pair.fs)
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api}", source_system=255,
                                       source_component=190)
        try:
            _fly(m)
            m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            t_last = time.monotonic()  # the ground station goes silent
            # the loss is noticed on the vehicle's clock: COM_DL_LOSS_T after the last one
            t_lost = None
            end = time.monotonic() + DL_LOSS_T + 5
            while time.monotonic() < end and t_lost is None:
                msg = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
                if msg is not None and "ground station lost" in msg.text:
                    t_lost = time.monotonic()
            assert t_lost is not None
            t_rtl = _wait_mode(m, (4, 5), FAIL_ACT_T + 5)
            print(f"GCS silent: loss reported after {t_lost - t_last:.2f} s "
                  f"(COM_DL_LOSS_T {DL_LOSS_T} s), RTL {t_rtl - t_lost:.2f} s later "
                  f"(COM_FAIL_ACT_T {FAIL_ACT_T} s; mode seen in the 1 Hz HEARTBEAT)")
            assert DL_LOSS_T - 0.5 < t_lost - t_last < DL_LOSS_T + 1.5
            assert FAIL_ACT_T - 0.5 < t_rtl - t_lost < FAIL_ACT_T + 1.5
        finally:
            m.close()


def test_offboard_stream_loss_leaves_for_position_hold(tmp_path):
    api, pair = _vehicle(tmp_path)
    with pair:
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 120, pair.fs)
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api}", source_system=255,
                                       source_component=190)
        try:
            _fly(m)
            mask = 0b110111111000  # position only

            def setpoint():
                m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask,
                                                         0.5, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)

            for _ in range(10):
                setpoint()
                time.sleep(0.05)
            assert _command(m, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            6, 0) == M.MAV_RESULT_ACCEPTED
            end = time.monotonic() + 3
            while time.monotonic() < end:  # fly offboard for a while, 20 Hz
                setpoint()
                m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                time.sleep(0.05)
            t_stop = time.monotonic()
            t_hold = _wait_mode(m, (3, 0), 5, heartbeat=True)  # POSCTL
            print(f"offboard setpoints stopped: position hold after {t_hold - t_stop:.2f} s "
                  "(COM_OF_LOSS_T 1 s)")
            assert 0.5 < t_hold - t_stop < 2.5
        finally:
            m.close()
