"""Nothing lost: a mission's .tlog and .rrd are complete and readable however it ends:
the ground station stopped by SIGINT/SIGTERM, the flight stack killed, the simulator
stopped mid-flight. The recorder's zenoh gap counts come out in the report of `log`."""

import json
import signal
import time

import pytest

from groundstation.flight import load_rrd
from groundstation.report import report_file
from tests.groundstation.conftest import gs_popen, vehicle  # noqa: F401 - the fixture
from tests.groundstation.test_flights import tlog_counts


def _flying_mission(vehicle, tmp_path):  # noqa: F811
    summary = tmp_path / "summary.json"
    p = gs_popen("mission", "hover", "--alt", 1.5, "--hold", 60, "--arm", "--log-dir", tmp_path,
                 "--json", summary, *vehicle.args)
    rec = vehicle.pair.recorder
    end = time.monotonic() + 60
    while time.monotonic() < end:
        if rec.truth and rec.truth[-1].p_W[2] > 1.4:
            break
        assert p.poll() is None, p.communicate()
        time.sleep(0.2)
    else:
        pytest.fail("never took off")
    time.sleep(2.0)
    return p


def _logs(tmp_path):
    tlogs, rrds = sorted(tmp_path.glob("*.tlog")), sorted(tmp_path.glob("*.rrd"))
    assert len(tlogs) == 1 and len(rrds) == 1, list(tmp_path.iterdir())
    return tlogs[0], rrds[0]


def _readable(tmp_path, min_s: float):
    tlog, rrd = _logs(tmp_path)
    counts = tlog_counts(tlog)
    assert counts.get("HEARTBEAT", 0) >= 3 and counts.get("LOCAL_POSITION_NED", 0) >= 20
    f = load_rrd(rrd)
    assert f.finalised
    assert f.duration_s > min_s
    rep = report_file(str(rrd))
    assert rep["mae_p_cm"] is not None
    return f, rep


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ground_station_stopped_by_a_signal(vehicle, tmp_path, sig):  # noqa: F811
    p = _flying_mission(vehicle, tmp_path)
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    _readable(tmp_path, 2.0)


def test_flight_stack_killed_mid_flight(vehicle, tmp_path):  # noqa: F811
    p = _flying_mission(vehicle, tmp_path)
    t_kill = time.monotonic()
    vehicle.pair.fs.send_signal(signal.SIGKILL)
    out, err = p.communicate(timeout=60)
    print(f"flight stack killed: the mission ended after {time.monotonic() - t_kill:.1f} s: "
          f"{err.strip()}")
    assert p.returncode == 1 and "link lost" in err
    _readable(tmp_path, 2.0)


def test_simulator_stopped_mid_flight(vehicle, tmp_path):  # noqa: F811
    p = _flying_mission(vehicle, tmp_path)
    vehicle.pair.sitl.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 1, out[-1500:] + err
    assert "disarmed" in err
    assert "Simulator link lost" in out  # the vehicle's STATUSTEXT, shown by the mission
    f, _ = _readable(tmp_path, 2.0)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert not s["completed"]
