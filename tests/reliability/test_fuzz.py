"""Hostile input against every listening socket of the real processes (issue 8).

One pair for the module: ``sitl start`` (idle, real time) and ``flightstack
start`` for ground stations on free loopback ports. Before the flight stack is
started the fuzzer is the HIL server's only client; then, phase by phase, the
HIL port as a second client, the GCS and API UDP links and the simulator's
zenoh queryables get a few thousand hostile inputs each (``bench.fuzz``'s
seeded generators, bounded loops). After every phase: both processes run,
they still serve (a valid request is answered), and refusals follow the
protocol. The last test checks that RSS grew by less than 50 MB. Figures are
printed (``-s``). Also in-process checks of the simulator's query handlers.
"""

from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest

from bench import fuzz as F
from bench.sitl_pair import Pair, wait_for_line
from protocols import messages as msgs
from protocols import zenoh_link as zl

M = F.M
SEED = 8
RSS_GROWTH_MAX_MB = 50.0
ROWS: list[dict] = []  # the figures, printed as a table by the last test


class Rig:
    def __init__(self, pair: Pair, gcs_local: int, api_local: int):
        self.pair = pair
        self.gcs_local = gcs_local
        self.api_local = api_local
        self.rng = random.Random(SEED)
        self.rss_start: dict = {}
        self.lone: F.Tally | None = None
        self.session = None

    def rss(self) -> dict:
        return {k: F.rss_mb(p.pid) for k, p in (("sitl", self.pair.sitl), ("fs", self.pair.fs))
                if p is not None}

    def assert_running(self) -> None:
        for name, p in (("sitl", self.pair.sitl), ("flightstack", self.pair.fs)):
            assert p.poll() is None, (f"{name} exited with {p.returncode}: "
                                      f"{self.pair.log(name)[-3000:]}")

    def assert_truth_flows(self) -> int:
        n = F.truth_flows(self.pair.recorder, 1.0)
        assert n > 100, f"only {n} truth messages in 1 s (500 Hz at real time expected)"
        return n

    def record(self, tally: F.Tally, before: dict, serving: bool, **extra) -> None:
        after = self.rss()
        crashes = sum(1 for p in (self.pair.sitl, self.pair.fs) if p.poll() is not None)
        ROWS.append({"socket": tally.socket, "inputs": tally.inputs, "bytes": tally.bytes,
                     "crashes": crashes, "serving": serving, "rss_before_mb": before,
                     "rss_after_mb": after, **extra})
        print(f"\n{tally.socket}: {tally.inputs} inputs, {tally.bytes} bytes, {crashes} crashes, "
              f"serving {serving}, RSS MB {_fmt(before)} -> {_fmt(after)}; kinds {tally.kinds}; "
              f"client errors {tally.errors}")


def _fmt(rss: dict) -> str:
    return ", ".join(f"{k} {v:.1f}" for k, v in rss.items())


@pytest.fixture(scope="module")
def rig():
    import zenoh

    gcs_local, api_local = F.udp_port(), F.udp_port()
    fs_args = ["--api-port", str(F.udp_port()), "--gcs-port", str(F.udp_port()),
               "--api-local-port", str(api_local), "--gcs-local-port", str(gcs_local)]
    pair = Pair(["--scenario", "idle", "--speed", "1"], fs_args, record=True)
    try:
        r = Rig(pair, gcs_local, api_local)
        pair.start_sitl()
        r.rss_start = r.rss()
        # The fuzzer as the HIL server's only client: connect, send, close, repeat.
        r.lone_before = r.rss()
        r.lone = F.fuzz_hil(pair.hil_port, F.hil_chunks(r.rng, 2000), "HIL TCP (only client)",
                            per_connection=20, read=True)
        pair.start_flightstack()
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 120, pair.fs)
        r.rss_start["fs"] = F.rss_mb(pair.fs.pid)
        with zenoh.open(zl.make_config(listen=[], connect=[pair.endpoint])) as session:
            r.session = session
            yield r
    finally:
        pair.__exit__(None, None, None)


# --- HIL TCP -----------------------------------------------------------------------------------


def test_hil_only_client_then_the_flight_stack_connects(rig):
    t = rig.lone
    assert t.inputs >= 1500, t.as_dict()
    # The server accepted every connection and sent its sample at once (the fuzzer read
    # the three frames of a sample on most of them).
    assert t.replies >= 3 * 50, t.as_dict()
    rig.assert_running()
    n = rig.assert_truth_flows()  # the flight stack connected after the garbage: lockstep runs
    log = rig.pair.log("sitl")
    assert "bad actuator message ignored" in log  # NaN/inf controls refused, counted
    rig.record(t, rig.lone_before, True, truth_per_s=n)


def test_hil_second_client_while_the_flight_stack_is_connected(rig):
    """The server serves one connection at a time (listen backlog 1): a second client
    waits in the backlog, its bytes unread, until the first one goes; further connects
    time out. The flight stack's run goes on undisturbed."""
    before = rig.rss()
    t = F.fuzz_hil(rig.pair.hil_port, F.hil_chunks(rig.rng, 1000), "HIL TCP (2nd client)",
                   per_connection=100, connect_timeout_s=0.3)
    assert t.inputs + 100 * sum(t.errors.values()) >= 1000
    rig.assert_running()
    n = rig.assert_truth_flows()
    with F.UdpPeer(rig.gcs_local) as peer:
        chk = F.check_link(peer)
    assert chk["serving"], chk
    rig.record(t, before, True, truth_per_s=n, refused_connects=t.errors)


# --- MAVLink UDP -------------------------------------------------------------------------------


def _fuzz_link(rig, port: int, name: str, n: int = 4000) -> None:
    before = rig.rss()
    with F.UdpPeer(port) as peer:
        t = F.fuzz_udp(peer, F.mavlink_frames(rig.rng, n), name)
        assert t.inputs == n, t.errors
        time.sleep(0.5)  # let the vehicle read what is queued
        rig.assert_running()
        chk = F.check_link(peer)
    print(f"\n{name} check: {chk}")
    assert chk["request_message_ack"] == M.MAV_RESULT_ACCEPTED, chk
    assert chk["param_read"] is not None, chk  # PARAM_VALUE of MIS_TAKEOFF_ALT
    assert math.isfinite(chk["param_read"]) and 0 < chk["param_read"] < 1000, chk
    assert chk["mission_count_65535_ack"] == M.MAV_MISSION_NO_SPACE, chk
    assert chk["unknown_command_ack"] == M.MAV_RESULT_UNSUPPORTED, chk
    assert chk["other_sysid_acks"] == 0, chk
    assert chk["bogus_param_values"] == 0, chk
    assert any("NO_SUCH_PARAM" in x for x in chk["bogus_param_texts"]), chk
    n_truth = rig.assert_truth_flows()
    rig.record(t, before, chk["serving"], truth_per_s=n_truth)


def test_gcs_udp_link(rig):
    _fuzz_link(rig, rig.gcs_local, "GCS UDP")


def test_api_udp_link(rig):
    _fuzz_link(rig, rig.api_local, "API UDP")


# --- zenoh queryables --------------------------------------------------------------------------


def _fuzz_query(rig, key: str, gen, name: str, n: int = 2000) -> None:
    before = rig.rss()
    t, outcome = F.fuzz_zenoh(rig.session, zl.key(1, key), gen(rig.rng, n), name)
    samples = outcome.pop("samples")
    print(f"\n{name} outcomes: {outcome}")
    for k, v in sorted(samples.items()):
        print(f"  {k}: {v[:150]}")
    assert t.inputs == n
    assert outcome["silent"] == 0, samples  # every query answered
    assert outcome["ok_undecodable"] == 0, samples
    rig.assert_running()
    chk = F.check_zenoh(rig.session)
    print(f"{name} check: {chk}")
    assert chk["reset_ok"] is True and chk["payload_ok"] is True, chk
    assert chk["nan_mass"].startswith("ok=False") and "mass" in chk["nan_mass"], chk
    assert chk["garbage"].startswith("ok=False") and "bad request" in chk["garbage"], chk
    n_truth = rig.assert_truth_flows()
    rig.record(t, before, chk["serving"], truth_per_s=n_truth, outcome=outcome)


def test_zenoh_sim_payload(rig):
    _fuzz_query(rig, zl.SIM_PAYLOAD, F.payload_queries, "zenoh sim/payload")


def test_zenoh_sim_reset(rig):
    _fuzz_query(rig, zl.SIM_RESET, F.reset_queries, "zenoh sim/reset")


# --- memory and the table ----------------------------------------------------------------------


def test_memory_bounded_and_the_table(rig):
    rig.assert_running()
    rig.assert_truth_flows()
    end = rig.rss()
    growth = {k: end[k] - rig.rss_start[k] for k in end}
    print("\n" + F.table(ROWS))
    print(f"RSS at start (MB): {_fmt(rig.rss_start)}; at end: {_fmt(end)}; "
          f"growth: {_fmt(growth)}")
    for k, g in growth.items():
        assert g < RSS_GROWTH_MAX_MB, (k, growth)
    assert all(r["crashes"] == 0 for r in ROWS)


# --- the simulator's query handlers in process -------------------------------------------------


class _Payload:
    def __init__(self, data: bytes):
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Query:
    key_expr = "quad/1/sim/x"

    def __init__(self, data: bytes | None):
        self.payload = None if data is None else _Payload(data)
        self.replies: list = []

    def reply(self, key, data) -> None:
        self.replies.append(("ok", msgs.decode(data)))

    def reply_err(self, data) -> None:
        self.replies.append(("err", bytes(data).decode()))


@pytest.fixture()
def server():
    from sitl.airframe import load_airframe
    from sitl.config import load_sim_params
    from sitl.scenario import Scenario
    from sitl.server import SimServer

    sp = load_sim_params(None)
    return SimServer(load_airframe(None), sp,
                     Scenario.from_defaults("idle", sp.scenario, payload=None))


def _drop(server, *args) -> tuple:
    q = _Query(msgs.encode(msgs.PayloadRequest(*args)))
    server._payload_query(q)
    assert len(q.replies) == 1
    return q.replies[0]


def test_a_query_without_payload_is_answered(server):
    for handler, cls in ((server._payload_query, msgs.PayloadReply),
                         (server._reset_query, msgs.ResetReply)):
        q = _Query(None)
        handler(q)  # raised AttributeError into zenoh before: the querier got silence
        (kind, rep), = q.replies
        assert kind == "ok" and isinstance(rep, cls) and not rep.ok
        assert "without a payload" in rep.error


@pytest.mark.parametrize("args, word", [
    ((1e308, 0.5, np.zeros(2), math.nan), "mass"),  # NaN state, the serve loop died
    ((0.2, 1e308, np.zeros(2), 2.0), "height"),  # OverflowError, a half-scheduled drop
    ((0.2, 1e30, np.zeros(2), 2.0), "height"),
    ((math.nan, 0.5, np.zeros(2), math.nan), "mass"),
    ((0.2, math.nan, np.zeros(2), math.nan), "height"),
    ((0.2, 0.5, np.array([1e308, 1e308]), 2.0), "off the airframe"),
])
def test_absurd_payloads_are_refused_and_leave_the_sim_as_it_was(server, args, word):
    kind, rep = _drop(server, *args)
    assert kind == "ok" and not rep.ok and word in rep.error, rep
    assert server.sim._drop is None and server.sim.payload_state == "none"
    kind, rep = _drop(server, 0.2, 0.5, np.zeros(2), math.nan)  # a valid one still works
    assert kind == "ok" and rep.ok, rep
    for _ in range(1000):
        server.sim.advance(server._u_N)
    server._sample_bytes()  # finite, encodable


def test_reset_to_idle_schedules_no_payload(server):
    q = _Query(msgs.encode(msgs.ResetRequest("idle", 3)))
    server._reset_query(q)
    assert q.replies[0][1].ok
    assert server.sim._drop is None  # the CLI's idle has none; from_defaults gave one
    assert _drop(server, 0.2, 0.5, np.zeros(2), math.nan)[1].ok


def test_a_handler_error_is_an_error_reply(server, monkeypatch):
    def boom(req):
        raise RuntimeError("kaput")

    monkeypatch.setattr(server, "_drop", boom)
    q = _Query(msgs.encode(msgs.PayloadRequest(0.2, 0.5, np.zeros(2))))
    server._payload_query(q)
    assert q.replies == [("err", "RuntimeError: kaput")]


def test_events_are_bounded(server):
    from sitl.server import MAX_EVENTS

    for i in range(MAX_EVENTS + 50):
        server._reset_query(_Query(msgs.encode(msgs.ResetRequest("", i))))
    assert len(server.stats.events) == MAX_EVENTS
    assert server.stats.events_dropped == 50
