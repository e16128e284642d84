"""groundstation.rrd / report / tlog: write a synthetic flight, read it back, report on it.

The flight: a hover at p_ref = (0, 0, 1.5) m, v_ref = 0, 2 ms samples for 4 s. The
position error is along x, 1 cm before the impact (sample 750), 10 cm for 0.5 s after
it, then 2 cm; the velocity error is 3 cm/s along y throughout. Status samples 10..19
are missing (those truth samples are unpaired) and one extra status sample has no
truth partner, so

    MAE_p = (740 * 1 + 250 * 10 + 1000 * 2) / 1990 cm,  MAE_v = 3 cm/s,

the recovery threshold is max(5, 2 * 1 + 1) = 5 cm and the recovery time 0.5 s.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from bench.sitl_pair import metrics
from groundstation import flight, rrd, tlog
from groundstation import report as rep
from groundstation import rrd_layout as layout
from protocols import frames
from protocols.messages import (
    PAYLOAD_ATTACHED,
    PAYLOAD_FALLING,
    PAYLOAD_NONE,
    ControlStatusMsg,
    TruthMsg,
)

ROOT = Path(__file__).resolve().parents[2]
DT = 0.002
N = 2000
K_IMPACT = 750
K_FALL = 600
K_RECOVERED = 1000
MISSING_STATUS = range(10, 20)
P_REF = np.array([0.0, 0.0, 1.5])
YAW = math.radians(30.0)
Q_YAW = np.array([math.cos(YAW / 2), 0.0, 0.0, math.sin(YAW / 2)])


@pytest.fixture(autouse=True)
def strict_rerun():
    """Rerun raises instead of logging a warning on bad input (catches API misuse)."""
    old = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(old)


def e_x(k: int) -> float:
    return 0.01 if k < K_IMPACT else (0.10 if k < K_RECOVERED else 0.02)


def payload_state(k: int) -> int:
    return PAYLOAD_NONE if k < K_FALL else (PAYLOAD_FALLING if k < K_IMPACT else PAYLOAD_ATTACHED)


def truth_msg(k: int) -> TruthMsg:
    s = payload_state(k)
    pp = np.full(3, np.nan) if s == PAYLOAD_NONE else np.array([0.2, 0.2, 1.6 + 0.001 * k])
    return TruthMsg(k * DT, P_REF + [e_x(k), 0.0, 0.0], Q_YAW, np.array([0.0, 0.03, 0.0]),
                    np.array([0.0, 0.0, 0.1]), np.full(4, 4.6 + 1e-4 * k), np.full(4, 4.6), s,
                    pp, 1.9 if s != PAYLOAD_ATTACHED else 2.4, k)


def status_msg(k: int, t: float | None = None) -> ControlStatusMsg:
    ran = k % 5 == 0
    return ControlStatusMsg(
        k * DT if t is None else t, np.full(4, 4.7), P_REF.copy(), np.zeros(3), 18.6,
        np.zeros(3), 18.7, np.zeros(3), 1.0 + 1e-5 * k, np.arange(8.0) + k, np.full(3, 0.01),
        np.full(3, 0.02), np.zeros(4, bool), np.zeros(4), ran, 0.001 + 1e-6 * k, 0,
        np.tile(np.r_[P_REF, np.zeros(10)], (21, 1)) if ran else None, "dca", k)


def flight_messages():
    truth = [truth_msg(k) for k in range(N)]
    status = [status_msg(k) for k in range(N) if k not in MISSING_STATUS]
    status.append(status_msg(N + 5, t=100.0))  # no truth partner
    return truth, status


MAE_P_CM = (740 * 1 + 250 * 10 + 1000 * 2) / 1990
MAE_V_CM_S = 3.0


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """The synthetic flight written with RrdLogger, status lagging truth by 100 samples."""
    path = tmp_path_factory.mktemp("rrd") / "flight.rrd"
    truth, status = flight_messages()
    old = rr.strict_mode()
    rr.set_strict_mode(True)
    try:
        with rrd.RrdLogger(path, recording_name="synthetic", background=False) as lg:
            lag = 100  # status arrives 100 samples behind truth: pairs span flushes
            for i in range(max(len(truth), len(status) + lag)):
                if i < len(truth):
                    lg.add_truth(truth[i])
                if 0 <= i - lag < len(status):
                    lg.add_status(status[i - lag])
                if i == 5:
                    lg.add_event(truth[5].t, "Takeoff detected")
                if i % 300 == 299:
                    lg.flush()
    finally:
        rr.set_strict_mode(old)
    assert lg.stats["flush_errors"] == 0
    return path, truth, status, lg


def scalars(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, values) of a Scalars entity read with rerun's own reader."""
    ts, vs = [], []
    for c in rr.chunk.RrdReader(path).stream():
        if c.entity_path != "/" + entity or c.is_static:
            continue
        rb = c.to_record_batch()
        ts.append(rb.column("sim_time").to_numpy().astype("timedelta64[ns]").astype(np.int64))
        vs.append(np.array(rb.column("Scalars:scalars").to_pylist(), dtype=float))
    t = np.concatenate(ts)
    order = np.argsort(t, kind="stable")
    return t[order] / 1e9, np.concatenate(vs)[order]


# --- rrd ----------------------------------------------------------------------------------


def test_entities_and_blueprint(logged):
    path, *_ = logged
    reader = rr.chunk.RrdReader(path)
    entities = {c.entity_path.lstrip("/") for c in reader.stream()}
    missing = set(layout.ENTITIES) - entities
    assert not missing, missing
    # one blueprint, written at close: the layout zoomed on the impact (issue 14)
    assert len(reader.blueprints()) == 1
    rec = reader.recordings()[0]
    assert rec.application_id == "dca-sitl"


def test_load_rrd_round_trip(logged):
    path, truth, status, _ = logged
    f = flight.load_rrd(path)
    assert f.source == "rrd" and f.finalised
    t = np.array([m.t for m in truth])
    np.testing.assert_allclose(f.t_truth, t, rtol=0, atol=1e-9)  # stored as integer ns
    np.testing.assert_array_equal(f.p_W, [m.p_W for m in truth])
    np.testing.assert_array_equal(f.v_W, [m.v_W for m in truth])
    np.testing.assert_allclose(f.t_att, t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(f.q_WB, [m.q_WB for m in truth])
    np.testing.assert_array_equal(f.payload_state, [m.payload_state for m in truth])
    np.testing.assert_array_equal(f.mass_kg, [m.mass_kg for m in truth])
    st = sorted(status, key=lambda m: m.t)
    np.testing.assert_allclose(f.t_status, [m.t for m in st], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(f.p_ref_W, [m.p_ref_W for m in st])
    np.testing.assert_array_equal(f.v_ref_W, [m.v_ref_W for m in st])
    np.testing.assert_array_equal(f.k_t, [m.k_t for m in st])
    np.testing.assert_array_equal(f.u_rotor_N, [m.u_rotor_N for m in st])
    ran = [m for m in st if m.nmpc_ran]
    np.testing.assert_allclose(f.t_nmpc, [m.t for m in ran], rtol=0, atol=1e-9)
    np.testing.assert_allclose(f.nmpc_solve_s, [m.nmpc_solve_s for m in ran], rtol=1e-12)
    texts = [x for _, x in f.events]
    assert texts[0] == "Takeoff detected" and f.events[0][0] == pytest.approx(truth[5].t)
    assert any(x.startswith("payload falling") for x in texts)
    imp = [(ti, x) for ti, x in f.events if "impact" in x]
    assert len(imp) == 1 and imp[0][0] == pytest.approx(K_IMPACT * DT, abs=1e-9)
    assert "WARN" in f.event_levels


def test_live_series(logged):
    """The full-rate plots and the live-matched error are what the messages say."""
    path, truth, _, _ = logged
    t, att = scalars(path, layout.ATTITUDE)
    assert len(t) == N
    np.testing.assert_allclose(att, np.tile([0.0, 0.0, 30.0], (N, 1)), atol=1e-9)
    t, e = scalars(path, layout.POSITION_ERROR)
    keep = [k for k in range(N) if k not in MISSING_STATUS]
    np.testing.assert_allclose(t, [truth[k].t for k in keep], atol=1e-9)
    np.testing.assert_allclose(e[:, 0], [e_x(k) for k in keep], atol=1e-12)
    t, solve = scalars(path, layout.NMPC_SOLVE_MS)
    ran = [k for k in range(N) if k % 5 == 0 and k not in MISSING_STATUS] + [N + 5]
    assert len(t) == len(ran)
    np.testing.assert_allclose(solve[:, 0], [1e3 * status_msg(k).nmpc_solve_s for k in ran])
    t_pose = [c.num_rows for c in rr.chunk.RrdReader(path).stream()
              if c.entity_path == "/" + layout.VEHICLE]
    assert 190 <= sum(t_pose) <= 210  # 4 s at ~50 Hz


def test_report_matches_bench_metrics(logged):
    path, truth, status, _ = logged
    d = rep.compute_report(flight.load_rrd(path))
    m = metrics(truth, status)
    assert d["samples"] == m["samples"] == 1990
    assert d["mae_p_cm"] == pytest.approx(m["mae_p_cm"], rel=1e-12)
    assert d["mae_v_cm_s"] == pytest.approx(m["mae_v_cm_s"], rel=1e-12)
    assert d["max_pos_err_cm"] == pytest.approx(m["max_pos_err_cm"], rel=1e-12)
    assert d["mae_p_cm"] == pytest.approx(MAE_P_CM, rel=1e-9)
    assert d["mae_v_cm_s"] == pytest.approx(MAE_V_CM_S, rel=1e-9)
    assert d["max_pos_err_cm"] == pytest.approx(10.0, rel=1e-9)
    assert d["max_vel_err_cm_s"] == pytest.approx(3.0, rel=1e-9)
    assert d["impact_time_s"] == pytest.approx(K_IMPACT * DT, abs=1e-9)
    assert d["recovery_threshold_cm"] == pytest.approx(5.0)
    assert d["recovery_time_s"] == pytest.approx((K_RECOVERED - K_IMPACT) * DT, abs=1e-9)
    assert d["max_pos_err_after_impact_cm"] == pytest.approx(10.0, rel=1e-9)
    assert d["mae_p_pre_impact_cm"] == pytest.approx(1.0, rel=1e-9)
    assert d["duration_s"] == pytest.approx((N - 1) * DT, abs=1e-9)
    assert d["tilt_max_deg"] == pytest.approx(0.0, abs=1e-6)
    solves = [s.nmpc_solve_s for s in status if s.nmpc_ran]
    assert d["nmpc"]["count"] == len(solves)
    assert d["nmpc"]["median_ms"] == pytest.approx(1e3 * np.median(solves), rel=1e-9)
    assert d["nmpc"]["p99_ms"] == pytest.approx(1e3 * np.percentile(solves, 99), rel=1e-9)
    assert d["nmpc"]["max_ms"] == pytest.approx(1e3 * max(solves), rel=1e-9)
    table = rep.format_report(d)
    assert "MAE_p" in table and f"{MAE_P_CM:.2f} cm" in table and "recovery time" in table
    assert rep.report_file(path)["mae_p_cm"] == d["mae_p_cm"]


def test_recovery_time_definition():
    t = np.arange(0, 5, 0.01)
    e = np.full_like(t, 0.01)
    assert rep.recovery_time(t, e, 1.0, 0.05) == 0.0  # never left the band
    e[(t >= 1.0) & (t < 1.3)] = 0.2
    e[(t >= 1.6) & (t < 1.65)] = 0.06  # a relapse inside the hold window
    assert rep.recovery_time(t, e, 1.0, 0.05) == pytest.approx(0.65, abs=1e-9)
    e[t >= 4.5] = 0.2  # not back for a whole second before the log ends
    e[(t >= 1.0) & (t < 4.0)] = 0.2
    assert rep.recovery_time(t, e, 1.0, 0.05) is None
    assert rep.recovery_threshold(t, np.full_like(t, 0.03), 1.0) == pytest.approx(0.07)


def test_report_without_impact(tmp_path):
    path = tmp_path / "hover.rrd"
    with rrd.RrdLogger(path, background=False) as lg:
        for k in range(200):
            m = truth_msg(k)
            lg.add_truth(TruthMsg(m.t, m.p_W, m.q_WB, m.v_W, m.omega_B, m.f_rotor, m.u_rotor,
                                  PAYLOAD_NONE, np.full(3, np.nan), 1.9))
            lg.add_status(status_msg(k))
    d = rep.compute_report(flight.load_rrd(path))
    assert d["impact_time_s"] is None and d["recovery_time_s"] is None
    assert d["mae_p_pre_impact_cm"] is None
    assert d["mae_p_cm"] == pytest.approx(1.0, rel=1e-9)
    assert "-" in rep.format_report(d)


# --- a writer that dies -------------------------------------------------------------------

WRITER = textwrap.dedent("""
    import signal, sys, time
    import numpy as np
    sys.path.insert(0, {root!r})
    from groundstation.rrd import RrdLogger
    from protocols.messages import ControlStatusMsg, TruthMsg

    def truth_msg(k):
        return TruthMsg(k * 0.002, np.array([1e-3 * k, 0.0, 1.5]), np.array([1.0, 0, 0, 0]),
                        np.zeros(3), np.zeros(3), np.full(4, 4.6), np.full(4, 4.6), 0,
                        np.full(3, np.nan), 1.9, k)

    def status_msg(k):
        return ControlStatusMsg(k * 0.002, np.full(4, 4.6), np.array([0.0, 0.0, 1.5]),
                                np.zeros(3), 18.6, np.zeros(3), 18.6, np.zeros(3), 1.0,
                                np.zeros(8), np.zeros(3), np.zeros(3), np.zeros(4, bool),
                                np.zeros(4), False, 0.0, 0, None, "dca", k)

    lg = RrdLogger({path!r}, flush_every_s=0.1)
    if {handler}:
        def stop(signum, frame):
            lg.close()
            sys.exit(0)
        signal.signal(signal.SIGTERM, stop)
    for k in range({n}):
        lg.add_truth(truth_msg(k))
        lg.add_status(status_msg(k))
    while lg.stats["truth"] < {n}:  # the background thread has flushed them
        time.sleep(0.01)
    print("flushed", flush=True)
    time.sleep(60)
""")


def _start_writer(path: Path, n: int, handler: bool) -> subprocess.Popen:
    code = WRITER.format(root=str(ROOT), path=str(path), n=n, handler=handler)
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=ROOT)


def _wait_flushed(proc: subprocess.Popen) -> None:
    line = proc.stdout.readline()
    assert line.strip() == "flushed", (line, proc.poll())


def test_killed_writer_leaves_a_readable_file(tmp_path):
    """SIGKILL after a background flush: everything flushed is there (no footer);
    SIGTERM with a handler that calls close(): all of it, finalised."""
    killed, termed = tmp_path / "killed.rrd", tmp_path / "termed.rrd"
    pk = _start_writer(killed, 400, handler=False)
    pt = _start_writer(termed, 300, handler=True)
    try:
        _wait_flushed(pk)
        _wait_flushed(pt)
        pk.send_signal(signal.SIGKILL)
        pt.send_signal(signal.SIGTERM)
        assert pk.wait(10) == -signal.SIGKILL
        assert pt.wait(10) == 0
    finally:
        for p in (pk, pt):
            if p.poll() is None:
                p.kill()
                p.wait()
    f = flight.load_rrd(killed)
    assert not f.finalised
    assert len(f.t_truth) == 400 and len(f.t_status) == 400
    np.testing.assert_array_equal(f.p_W[:, 0], 1e-3 * np.arange(400))
    f = flight.load_rrd(termed)
    assert f.finalised and len(f.t_truth) == 300
    ents = {c.entity_path for c in rr.chunk.RrdReader(termed).stream()}
    assert "/" + layout.TRAJ_TRUE in ents


def test_close_is_idempotent_and_drops_late_messages(tmp_path):
    lg = rrd.RrdLogger(tmp_path / "x.rrd", flush_every_s=0.05)
    lg.add_truth(truth_msg(0))
    time.sleep(0.15)
    lg.close()
    lg.close()
    lg.add_truth(truth_msg(1))
    lg.flush()
    assert lg.closed and lg.stats["dropped_after_close"] == 1
    assert len(flight.load_rrd(tmp_path / "x.rrd").t_truth) == 1


def test_close_while_locks_are_held(tmp_path):
    """close() from a signal handler that interrupted add_truth (buffer lock held by this
    thread) while the background thread is in a flush (flush lock held): no deadlock."""
    lg = rrd.RrdLogger(tmp_path / "l.rrd", background=False)
    lg.add_truth(truth_msg(0))
    holding = threading.Event()

    def slow_flush():
        with lg._flush_lock:
            holding.set()
            time.sleep(0.2)

    th = threading.Thread(target=slow_flush)
    th.start()
    holding.wait()
    with lg._buf_lock:
        lg.close()
    th.join(5)
    assert lg.closed
    assert len(flight.load_rrd(tmp_path / "l.rrd").t_truth) == 1


def test_sim_reset_is_an_event(tmp_path):
    path = tmp_path / "reset.rrd"
    with rrd.RrdLogger(path, background=False) as lg:
        for ks in (range(100), range(50), range(50, 120)):  # one flush each
            for k in ks:
                lg.add_truth(truth_msg(k))
                lg.add_status(status_msg(k))
            lg.flush()
    assert lg.stats["flush_errors"] == 0
    f = flight.load_rrd(path)
    assert len(f.t_truth) == 220
    assert sum("went back" in x for _, x in f.events) == 2  # truth and status


# --- bad files ----------------------------------------------------------------------------


def test_bad_files(tmp_path):
    with pytest.raises(flight.LogError, match="nope.rrd: no such file"):
        flight.load_rrd(tmp_path / "nope.rrd")
    empty = tmp_path / "empty.rrd"
    empty.write_bytes(b"")
    with pytest.raises(flight.LogError, match="empty.rrd: empty file"):
        flight.load_rrd(empty)
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"this is not a rerun file\n" * 100)
    with pytest.raises(flight.LogError, match="junk.rrd: not a readable Rerun"):
        flight.load_rrd(junk)
    other = tmp_path / "other.rrd"
    rec = rr.RecordingStream("someone-else")
    rec.save(str(other))
    rec.send_columns("camera/x", indexes=[rr.TimeColumn("sim_time", duration=[0.0, 1.0])],
                     columns=rr.Scalars.columns(scalars=[1.0, 2.0]))
    rec.flush()
    rec.disconnect()
    with pytest.raises(flight.LogError, match=r"other.rrd: no plots/position .*camera/x"):
        flight.load_rrd(other)
    with pytest.raises(flight.LogError, match=r"flight.csv: unknown log type '.csv'"):
        (tmp_path / "flight.csv").write_text("t,x\n")
        rep.report_file(tmp_path / "flight.csv")
    with pytest.raises(flight.LogError, match="gone.tlog: no such file"):
        rep.report_file(tmp_path / "gone.tlog")
    (tmp_path / "empty.tlog").write_bytes(b"")
    with pytest.raises(flight.LogError, match="empty.tlog: empty file"):
        tlog.read_tlog(tmp_path / "empty.tlog")
    (tmp_path / "junk.tlog").write_bytes(bytes(range(256)) * 8)
    with pytest.raises(flight.LogError, match="junk.tlog: no"):
        tlog.read_tlog(tmp_path / "junk.tlog")


# --- tlog ---------------------------------------------------------------------------------

T0_UNIX = 1_700_000_000.0
LONG_TEXT = "Mission item 3 refused: altitude 250 m above the geofence ceiling of 120 m"


def write_tlog(path: Path) -> None:
    """A 3 s hover: position 2 cm east of the reference, yaw 30 deg, rotors at 30 %."""
    M = tlog.mavlink
    p_ned = frames.enu_to_ned(P_REF + [0.02, 0.0, 0.0])
    v_ned = frames.enu_to_ned([0.0, 0.05, 0.0])
    r_ned = frames.enu_to_ned(P_REF)
    q_ned = frames.quat_enu_flu_to_ned_frd(Q_YAW)
    gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
    with tlog.TlogWriter(path) as w:
        for k in range(0, 1500):  # 2 ms ticks of vehicle time
            t = k * DT
            ms = int(round(t * 1000))
            rx = T0_UNIX + t + 0.003
            if k % 17 == 0:  # ~30 Hz
                w.write(M.MAVLink_local_position_ned_message(ms, *p_ned, *v_ned), rx)
            if k % 50 == 0:  # 10 Hz
                w.write(M.MAVLink_position_target_local_ned_message(
                    ms, M.MAV_FRAME_LOCAL_NED, 0b110111000000, *r_ned, 0.0, 0.0, 0.0,
                    0.0, 0.0, 0.0, 0.0, 0.0), rx)
                w.write(M.MAVLink_actuator_output_status_message(
                    int(t * 1e6), 15, [0.3] * 4 + [0.0] * 28), rx)
            if k % 10 == 0:  # 50 Hz
                w.write(M.MAVLink_attitude_quaternion_message(ms, *q_ned, 0.0, 0.0, 0.0,
                                                              [0.0] * 4), rx)
            if k == 500:
                w.write(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"Takeoff", 0, 0),
                        rx + 0.1)
                raw = LONG_TEXT.encode()
                for i, c in enumerate([raw[:50], raw[50:]]):
                    w.write(M.MAVLink_statustext_message(M.MAV_SEVERITY_WARNING, c, 7, i),
                            rx + 0.2)
                # another system's frame (a ground station): ignored
                w.write_raw(M.MAVLink_local_position_ned_message(ms, 9, 9, 9, 0, 0, 0).pack(
                    gcs), rx)


def test_tlog_read_report_and_convert(tmp_path):
    path = tmp_path / "flight.tlog"
    write_tlog(path)
    f = tlog.read_tlog(path)
    assert f.source == "tlog" and f.payload_state is None
    assert len(f.t_truth) == len(range(0, 1500, 17))
    np.testing.assert_allclose(f.p_W, np.tile(P_REF + [0.02, 0, 0], (len(f.t_truth), 1)),
                               atol=1e-6)
    np.testing.assert_allclose(f.v_W[:, 1], 0.05, atol=1e-6)
    np.testing.assert_allclose(f.p_ref_W, np.tile(P_REF, (len(f.t_status), 1)), atol=1e-6)
    np.testing.assert_allclose(f.v_ref_W, 0.0, atol=1e-6)
    np.testing.assert_allclose(flight.rpy_deg(f.q_WB), np.tile([0, 0, 30.0], (len(f.t_att), 1)),
                               atol=1e-4)
    np.testing.assert_allclose(f.u_rotor_N, 0.3 * 16.0, atol=1e-5)
    assert f.t_truth[1] == pytest.approx(17 * DT, abs=1e-9)
    assert [x for _, x in f.events] == ["Takeoff", LONG_TEXT]
    assert f.event_levels == ["INFO", "WARN"]
    assert f.events[0][0] == pytest.approx(1.1, abs=1e-3)  # vehicle time, not UNIX time
    assert f.events[1][0] == pytest.approx(1.2, abs=1e-3)

    d = rep.report_file(path)
    # positions after the last target are not paired (no extrapolation)
    assert d["samples"] == int(np.sum(f.t_truth <= f.t_status[-1])) == len(f.t_truth) - 3
    assert d["mae_p_cm"] == pytest.approx(2.0, abs=1e-4)
    assert d["mae_v_cm_s"] == pytest.approx(5.0, abs=1e-4)
    assert d["nmpc"] is None and d["impact_time_s"] is None
    assert d["tilt_max_deg"] == pytest.approx(0.0, abs=1e-3)

    out = tmp_path / "flight.rrd"
    tlog.tlog_to_rrd(path, out)
    g = flight.load_rrd(out)
    np.testing.assert_allclose(g.p_W, f.p_W, atol=1e-12)
    np.testing.assert_allclose(g.p_ref_W, f.p_ref_W, atol=1e-12)
    np.testing.assert_allclose(g.q_WB, f.q_WB, atol=1e-12)
    assert [x for _, x in g.events] == ["Takeoff", LONG_TEXT]
    ents = {c.entity_path.lstrip("/") for c in rr.chunk.RrdReader(out).stream()}
    for e in (layout.VEHICLE, layout.TRAJ_TRUE, layout.TRAJ_REF, layout.POSITION,
              layout.POSITION_REF, layout.POSITION_ERROR, layout.ATTITUDE, layout.ROTOR_COMMAND,
              layout.EVENTS):
        assert e in ents, e
    assert g.source == "tlog"  # so its report pairs as a .tlog's does
    d2 = rep.report_file(out)
    for key in ("samples", "mae_p_cm", "mae_v_cm_s", "max_pos_err_cm", "tilt_max_deg"):
        assert d2[key] == pytest.approx(d[key], rel=1e-12, abs=1e-12), key


def test_display_rotors_match_the_simulated_airframe():
    """The drawing's constant geometry is the X650 the simulator flies."""
    from sitl.airframe import load_airframe

    np.testing.assert_allclose(rrd.X650_ROTORS_B, load_airframe().rotor_positions_B)


def test_every_status_field_is_placed_in_the_log(logged):
    """Each field of the status record is logged somewhere or skipped with a reason, and
    every entity named is really in the file (a new field fails here until placed)."""
    from protocols.status import CONTROL_STATUS

    names = [f.name for f in CONTROL_STATUS]
    assert set(layout.STATUS_FIELDS) == set(names), set(names) ^ set(layout.STATUS_FIELDS)
    path, *_ = logged
    entities = {c.entity_path.lstrip("/") for c in rr.chunk.RrdReader(path).stream()}
    for name, (entity, why) in layout.STATUS_FIELDS.items():
        if entity is None:
            assert why, f"{name}: skipped without a reason"
        else:
            assert entity in entities, (name, entity)

