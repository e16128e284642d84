"""A payload hits the vehicle while it orbits under ground-station control.

Real processes at real time (sitl idle, flightstack for ground stations), a
pymavlink client on the API link, the payload dropped through zenoh sim
control. The vehicle must keep flying the orbit and land afterwards.
"""

import math
import os
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavutil  # noqa: E402

from bench.sitl_pair import Pair, wait_for_line  # noqa: E402
from protocols import messages as msgs  # noqa: E402
from protocols import zenoh_link as zl  # noqa: E402
from tests.mavlink_client import command as _command  # noqa: E402
from tests.mavlink_client import drain as _drain  # noqa: E402
from tests.mavlink_client import udp_port as _udp_port  # noqa: E402


def _wait_state(rec, cond, timeout_s, what):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        truth = rec.truth
        if truth and cond(truth[-1]):
            return truth[-1]
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def test_orbit_survives_a_payload_and_lands():
    api = _udp_port()
    fs_args = ["--api-port", str(api), "--gcs-port", str(_udp_port()),
               "--api-local-port", str(_udp_port()), "--gcs-local-port", str(_udp_port())]
    with Pair(["--scenario", "idle", "--speed", "1"], fs_args, record=True) as pair:
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 60, pair.fs)
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api}", source_system=245,
                                       source_component=190)
        try:
            assert m.wait_heartbeat(timeout=10) is not None
            m.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 2.0,
                                 mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            rec = pair.recorder
            ok = mavutil.mavlink.MAV_RESULT_ACCEPTED
            assert _command(m, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ok
            assert _command(m, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF) == ok
            _wait_state(rec, lambda s: s.p_W[2] > 1.95, 20, "2 m")
            # Orbit the current position: r = 2 m at 1.5 m/s.
            assert _command(m, mavutil.mavlink.MAV_CMD_DO_ORBIT, 2.0, 1.5) == ok
            # The reference flown and the rotor outputs are in the telemetry too.
            _drain(m)
            tgt = m.recv_match(type="POSITION_TARGET_LOCAL_NED", blocking=True, timeout=3)
            act = m.recv_match(type="ACTUATOR_OUTPUT_STATUS", blocking=True, timeout=3)
            assert tgt is not None and tgt.z == pytest.approx(-2.0, abs=0.1)
            assert act is not None and act.active == 0b1111
            assert all(0.1 < a < 0.9 for a in act.actuator[:4])
            # ... and they are the controller's rotor commands of that very sample
            # (u_rotor_N / f_max, f_max = 16 N), checked against its zenoh status.
            time.sleep(0.3)
            status = {round(st.t * 1e6): st for st in rec.status}
            k = int(act.time_usec)
            st = status.get(k) or status.get(k - 1) or status.get(k + 1)
            assert st is not None, "no control status for the actuator sample"
            np.testing.assert_allclose(np.array(act.actuator[:4]) * 16.0, st.u_rotor_N,
                                       rtol=1e-5, atol=1e-4)
            time.sleep(8.0)  # onto the circle and up to speed
            with_payload = zl.request(rec.session, zl.key(1, zl.SIM_PAYLOAD),
                                      msgs.PayloadRequest(0.5, 0.8, (0.2, 0.2)),
                                      msgs.PayloadReply, timeout_s=5)
            assert with_payload.ok, with_payload.error
            t_imp = with_payload.impact_time_s
            _wait_state(rec, lambda s: s.t > t_imp + 5.0, 20, "5 s after the impact")
            truth = {round(s.t * 1e6): s for s in rec.truth}
            errs, tilts = [], []
            for st in rec.status:
                s = truth.get(round(st.t * 1e6))
                if s is not None and t_imp <= st.t <= t_imp + 5.0:
                    errs.append(np.linalg.norm(s.p_W - st.p_ref_W))
                    tilts.append(2 * math.asin(min(1.0, math.hypot(s.q_WB[1], s.q_WB[2]))))
            print(f"after the impact: max position error {max(errs):.3f} m, last-second "
                  f"mean {float(np.mean(errs[-500:])):.4f} m, "
                  f"max tilt {math.degrees(max(tilts)):.1f} deg")
            assert len(errs) > 2000
            assert rec.truth[-1].payload_state == msgs.PAYLOAD_ATTACHED
            assert max(errs) < 0.6, max(errs)  # it keeps flying the orbit
            assert float(np.mean(errs[-500:])) < 0.05  # and is back on it within 4 s
            assert max(tilts) < math.radians(60)
            assert _command(m, mavutil.mavlink.MAV_CMD_NAV_LAND) == ok
            _wait_state(rec, lambda s: s.p_W[2] < 0.02 and np.linalg.norm(s.v_W) < 0.05, 30,
                        "touchdown")
            _drain(m)
            end = time.monotonic() + 10
            while time.monotonic() < end:
                hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
                if hb and not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                    break
            else:
                pytest.fail("still armed after landing")
        finally:
            m.close()
