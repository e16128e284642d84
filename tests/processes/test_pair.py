"""sitl and flightstack as real processes over loopback (MAVLink HIL on TCP, zenoh).

Every process gets free loopback ports and is ended by its own pid (the Pair
context manager); every wait is bounded.
"""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from bench.closed_loop import run
from bench.sitl_pair import Pair, run_pair, wait_for_line
from protocols import messages as msgs
from protocols import zenoh_link as zl


def _state(truth):
    return np.array([np.concatenate([[m.t], m.p_W, m.q_WB, m.v_W, m.omega_B]) for m in truth])


def test_static_impact_over_processes_matches_the_in_process_loop():
    pair = run_pair("static", 0.5, 0.8, seed=2, duration=10.0, timeout_s=300)
    ref = run("dca", "static", 0.5, 0.8, seed=2)
    assert pair["sitl_rc"] == 0 and pair["samples"] == 5000
    assert not pair["failed"] and not ref["failed"]
    assert pair["truth_gaps"] == 0 and pair["status_gaps"] == 0
    assert abs(pair["mae_v_cm_s"] - ref["mae_v_cm_s"]) <= 0.02 * ref["mae_v_cm_s"], (pair, ref)
    assert pair["mae_v_cm_s"] <= 16.6
    # the processes' own time accounting adds up: the simulator's loop is build + post +
    # wait; the flight stack's answer fits inside the simulator's post + wait; the
    # preparation is part of the post-answer work, the command part of the answer
    prof = pair["profile_us_per_sample"]
    parts = prof["sim_compute"] + prof["sim_post"] + prof["sim_wait"]
    assert all(prof[k] > 0 for k in ("sim_compute", "sim_post", "sim_wait", "fs_answer",
                                      "fs_command", "fs_post", "fs_prepare"))
    assert parts <= prof["wall"] <= parts * 1.05, prof
    assert prof["fs_answer"] <= prof["sim_post"] + prof["sim_wait"], prof
    assert prof["fs_prepare"] < prof["fs_post"] and prof["fs_command"] < prof["fs_answer"]
    assert prof["transport_idle"] >= 0.0


def test_lockstep_runs_are_deterministic():
    a = _state(run_pair("static", 0.5, 0.2, seed=5, duration=3.5, timeout_s=120)["_truth"])
    b = _state(run_pair("static", 0.5, 0.2, seed=5, duration=3.5, timeout_s=120)["_truth"])
    assert a.shape == (1750, 14)
    assert np.array_equal(a, b)


def _slow_pair(*sitl_args, **kw):
    # Real time, long duration: the pair is still flying when the test acts.
    return Pair(["--scenario", "static", "--speed", "1", "--duration", "600", *sitl_args],
                ["--scenario", "static"], **kw)


def test_killing_the_flight_stack_leaves_the_simulator_waiting():
    with _slow_pair(record=False) as pair:
        wait_for_line(pair.log_dir / "sitl.err", "flight stack connected", 60, pair.sitl)
        time.sleep(0.5)
        pair.fs.kill()
        pair.fs.wait(timeout=10)
        wait_for_line(pair.log_dir / "sitl.err", "flight stack disconnected", 10, pair.sitl)
        assert pair.sitl.poll() is None  # still there, waiting for a flight stack
        pair.start_flightstack()  # and it takes a new one
        wait_for_line(pair.log_dir / "sitl.err", "flight stack connected", 60, pair.sitl,
                      count=2)
        time.sleep(0.3)
        t0 = time.monotonic()
        pair.sitl.send_signal(signal.SIGTERM)
        assert pair.sitl.wait(timeout=10) == 0
        assert time.monotonic() - t0 < 5.0
        assert pair.fs.wait(timeout=10) == 3  # and the flight stack saw it go


def test_killing_the_simulator_makes_the_flight_stack_report_and_exit():
    with _slow_pair(record=False) as pair:
        wait_for_line(pair.log_dir / "sitl.err", "flight stack connected", 60, pair.sitl)
        time.sleep(0.5)
        pair.sitl.kill()
        t0 = time.monotonic()
        assert pair.fs.wait(timeout=10) == 3
        assert time.monotonic() - t0 < 5.0
        assert "simulator link lost" in pair.log("flightstack")


def _first_reply(session, key, msg, cls, timeout_s=15.0):
    """The queryable becomes visible shortly after the session opens: retry until then."""
    t0 = time.monotonic()
    while True:
        try:
            return zl.request(session, key, msg, cls, timeout_s=5)
        except zl.RequestError as exc:
            if "no reply" not in str(exc) or time.monotonic() - t0 > timeout_s:
                raise
            time.sleep(0.2)


def test_payload_and_reset_queries_over_zenoh():
    import zenoh

    with _slow_pair("--no-payload", record=True) as pair:
        wait_for_line(pair.log_dir / "sitl.err", "flight stack connected", 60, pair.sitl)
        # Flying, not still at the first sample: a reset at t = 0 would not send time back,
        # and the flight stack's reset below would never come.
        end = time.monotonic() + 30
        while not (pair.recorder.truth and pair.recorder.truth[-1].t > 0.2):
            assert time.monotonic() < end, "the pair never got going"
            time.sleep(0.05)
        with zenoh.open(zl.make_config(listen=None, connect=[pair.endpoint])) as s:
            key = zl.key(1, zl.SIM_PAYLOAD)
            rep = _first_reply(s, key, msgs.PayloadRequest(0.2, 0.5, (0.1, -0.1)),
                               msgs.PayloadReply)
            assert rep.ok and rep.impact_speed_m_s == pytest.approx(np.sqrt(2 * 9.80665 * 0.5))
            assert rep.impulse_Ns > 0 and np.all(np.isfinite(rep.domega_B))
            # A second drop while the first is pending is refused with a reason.
            rep2 = zl.request(s, key, msgs.PayloadRequest(0.2, 0.5, (0.1, -0.1)),
                              msgs.PayloadReply, timeout_s=10)
            assert not rep2.ok and "already" in rep2.error
            # Reset: back to t = 0 with a fresh vehicle; the payload can be dropped again.
            rr = zl.request(s, zl.key(1, zl.SIM_RESET), msgs.ResetRequest(), msgs.ResetReply,
                            timeout_s=10)
            assert rr.ok and rr.t == 0.0
            bad = zl.request(s, key, msgs.PayloadRequest(0.2, 0.5, (2.0, 2.0)),
                             msgs.PayloadReply, timeout_s=10)
            assert not bad.ok and "off the airframe" in bad.error
        wait_for_line(pair.log_dir / "flightstack.err", "controller reset", 30, pair.fs)


@pytest.mark.parametrize("argv, words", [
    (["sitl.cli", "start", "--speed", "0"], "--speed"),
    (["sitl.cli", "start", "--scenario", "loop"], "--scenario"),
    (["sitl.cli", "start", "--impact-point", "1,1"], "off the airframe"),
    (["flightstack.cli", "start", "--sim", "udp:1.2.3.4:5"], "--sim"),
    (["flightstack.cli", "start", "--controller", "pid"], "unknown controller"),
])
def test_bad_start_arguments_exit_2_with_one_line(argv, words):
    r = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], r.stderr
