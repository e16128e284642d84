import json
import math
import socket
import threading
import time

import numpy as np
import pytest
import zenoh

from protocols import messages as pm
from protocols import zenoh_link as zl


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _wait(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


# --- keys, ports, config ------------------------------------------------------------------


def test_keys():
    assert zl.key(1, zl.TRUTH) == "quad/1/truth"
    assert zl.key(2, zl.CONTROL_STATUS) == "quad/2/control/status"
    assert zl.key(1, zl.SIM_PAYLOAD) == "quad/1/sim/payload"
    assert zl.key(1, zl.SIM_RESET) == "quad/1/sim/reset"
    assert zl.key(3, "sim", "fault") == "quad/3/sim/fault"
    for bad in [(0, "truth"), (256, "truth"), (True, "truth"), (1, "*"), (1, "a/**"),
                (1, "a//b"), (1, ""), (1, "x$y")]:
        with pytest.raises(ValueError):
            zl.key(*bad)
    with pytest.raises(ValueError):
        zl.key(1)


def test_port_scheme_never_collides():
    mavlink = set()
    for i in range(zl.MAX_INSTANCE + 1):
        mavlink |= {4560 + i, 14540 + i, 14550 + i, 14580 + i, 18570 + i}
    ours = [zl.zenoh_port(r, i) for i in range(zl.MAX_INSTANCE + 1) for r in zl.ROLES]
    assert len(set(ours)) == len(ours)
    assert not set(ours) & mavlink
    assert 7447 not in ours and max(ours) < 32768
    assert zl.zenoh_port("sitl", 0) == 7450 and zl.zenoh_port("flightstack", 2) == 7471
    assert zl.sim_endpoint(1) == "tcp/127.0.0.1:7460"
    assert zl.default_endpoints("flightstack", 0) == (["tcp/127.0.0.1:7451"],
                                                       ["tcp/127.0.0.1:7450"])
    assert zl.default_endpoints("groundstation", 0)[0] == []
    with pytest.raises(ValueError):
        zl.zenoh_port("sitl", 255)
    with pytest.raises(ValueError):
        zl.zenoh_port("gcs", 0)


def test_make_config_peer_no_multicast_only_given_endpoints():
    cfg = zl.make_config(["tcp/127.0.0.1:7450"], ["tcp/127.0.0.1:7451"])
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7450"]
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7451"]
    cfg = zl.make_config(None, None)
    assert json.loads(cfg.get_json("listen/endpoints")) == []
    with pytest.raises(ValueError):
        zl.make_config(["127.0.0.1:7450"], None)


def test_make_config_from_file(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "client", connect: { endpoints: ["tcp/10.0.0.2:7447"] } }\n')
    cfg = zl.make_config(["tcp/127.0.0.1:1"], None, config_file=str(path))
    assert json.loads(cfg.get_json("mode")) == "client"
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/10.0.0.2:7447"]


# --- SequenceCounter ----------------------------------------------------------------------


def test_sequence_counter():
    c = zl.SequenceCounter(window=16)
    assert [c.update(s) for s in (5, 6, 7)] == ["ok"] * 3
    assert c.gaps == 0 and c.received == 3
    assert c.update(10) == "gap" and c.gaps == 2  # 8, 9 missing
    assert c.update(9) == "reordered" and c.lost == 1
    assert c.update(9) == "duplicate" and c.update(10) == "duplicate"
    assert c.update(11) == "ok"
    assert c.update(0) == "reordered"  # never seen, within the window: a late arrival
    c2 = zl.SequenceCounter(window=16)
    for s in range(100):
        c2.update(s)
    assert c2.update(3) == "restart" and c2.restarts == 1 and c2.update(4) == "ok"
    assert c2.as_dict() == {"received": 102, "gaps": 0, "lost": 0, "duplicates": 0,
                            "reordered": 0, "restarts": 1}
    c3 = zl.SequenceCounter(window=8)
    c3.update(0)
    assert c3.update(100) == "gap" and c3.gaps == 99 and c3.update(101) == "ok"


# --- two sessions over loopback -----------------------------------------------------------


@pytest.fixture(scope="module")
def pair():
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    a = zenoh.open(zl.make_config([ep], None))  # the listener first: no connect retry delay
    b = zenoh.open(zl.make_config(None, [ep]))
    try:
        assert _wait(lambda: len(b.info.peers_zid()) > 0, 5.0), "sessions did not connect"
        yield a, b
    finally:
        b.close()
        a.close()


def _truth(seq):
    return pm.TruthMsg(seq * 0.002, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]),
                       np.zeros(3), np.zeros(3), np.full(4, 4.5), np.full(4, 4.5),
                       pm.PAYLOAD_NONE, np.full(3, np.nan), 1.8, seq=seq)


def _collector(n):
    """(seqs received, an Event set at the n-th message, the callback)."""
    got, done = [], threading.Event()

    def on_msg(m):
        got.append(m.seq)
        if len(got) == n:
            done.set()

    return got, done, on_msg


def test_1000_truth_messages_arrive_in_order(pair):
    a, b = pair
    k = zl.key(1, zl.TRUTH)
    stats = zl.RxStats()
    got, done, on_msg = _collector(1000)
    sub = zl.declare_typed_subscriber(b, k, pm.TruthMsg, on_msg, stats)
    pub = zl.declare_publisher(a, k, block=True)
    try:
        assert zl.wait_matching(pub, 5.0), "the subscriber never became visible"
        for s in range(1000):
            pub.put(pm.encode(_truth(s)))
        assert done.wait(10.0), f"received {len(got)} of 1000"
        assert got == list(range(1000))
        assert stats.seq.gaps == 0 and stats.seq.lost == 0 and stats.seq.duplicates == 0
        assert stats.decode_errors == 0 and stats.callback_errors == 0
        pub.put(b"garbage")  # counted, never raised into zenoh
        assert _wait(lambda: stats.decode_errors == 1, 5.0)
    finally:
        pub.undeclare()
        sub.undeclare()


def test_queryable_answers_a_payload_request(pair):
    a, b = pair
    k = zl.key(1, zl.SIM_PAYLOAD)
    seen = []

    def handle(req: pm.PayloadRequest) -> pm.PayloadReply:
        seen.append(req)
        if req.mass_kg > 5.0:
            raise ValueError("mass out of range")
        v = math.sqrt(2 * 9.81 * req.height_m)
        return pm.PayloadReply(True, "", 1.5, v, req.mass_kg * v, np.array([0, 0, -0.1]),
                               np.array([0.5, -0.5, 0.0]), seq=req.seq)

    qbl = zl.declare_typed_queryable(a, k, pm.PayloadRequest, handle)
    try:
        querier = b.declare_querier(k)
        assert zl.wait_matching(querier, 5.0), "the queryable never became visible"
        querier.undeclare()
        rep = zl.request(b, k, pm.PayloadRequest(0.5, 0.8, np.array([0.2, 0.2]), seq=9),
                         pm.PayloadReply, timeout_s=5.0)
        assert isinstance(rep, pm.PayloadReply) and rep.ok and rep.seq == 9
        assert rep.impact_speed_m_s == pytest.approx(math.sqrt(2 * 9.81 * 0.8))
        assert np.isnan(seen[0].impact_time_s) and seen[0].point_B.tolist() == [0.2, 0.2]
        with pytest.raises(zl.RequestError, match="mass out of range"):
            zl.request(b, k, pm.PayloadRequest(9.0, 0.8, np.zeros(2)), pm.PayloadReply, 5.0)
        with pytest.raises(zl.RequestError, match="DecodeError"):  # a ResetRequest: wrong type
            zl.request(b, k, pm.ResetRequest(), pm.PayloadReply, 5.0)
    finally:
        qbl.undeclare()
    t0 = time.monotonic()
    with pytest.raises(zl.RequestError, match="no reply"):
        zl.request(b, zl.key(1, "nobody", "home"), pm.ResetRequest(), pm.ResetReply, 2.0)
    assert time.monotonic() - t0 < 3.0


class _FakePublisher:
    def __init__(self):
        self.sent = []

    def put(self, payload):
        self.sent.append(payload)


def test_batch_publisher_flushes_on_count_age_and_demand():
    now = [0.0]
    fake = _FakePublisher()
    bp = zl.BatchPublisher(fake, max_count=4, max_age_s=0.01, clock=lambda: now[0])
    enc = [pm.encode(_truth(s)) for s in range(12)]
    for b in enc[:4]:  # by count
        bp.put(b)
    assert len(fake.sent) == 1 and bp.pending == 0
    assert [m.seq for m in pm.decode_all(fake.sent[0])] == [0, 1, 2, 3]
    bp.put(enc[4])
    now[0] = 0.011  # by age, at the next put
    bp.put(enc[5])
    assert [m.seq for m in pm.decode_all(fake.sent[1])] == [4, 5]
    bp.put(enc[6])
    bp.flush()  # on demand; a single message goes out plain
    assert fake.sent[2] == enc[6]
    bp.flush()  # nothing queued: nothing sent
    assert len(fake.sent) == 3 and bp.samples_put == 3
    with pytest.raises(ValueError):
        zl.BatchPublisher(fake, max_count=0)


def test_batched_stream_arrives_whole_and_in_order(pair):
    a, b = pair
    k = zl.key(3, zl.TRUTH)
    stats = zl.RxStats()
    got, done, on_msg = _collector(1003)
    sub = zl.declare_typed_subscriber(b, k, pm.TruthMsg, on_msg, stats)
    pub = zl.declare_publisher(a, k, block=True)
    bp = zl.BatchPublisher(pub, max_count=10)
    try:
        assert zl.wait_matching(pub, 5.0), "the subscriber never became visible"
        for s in range(1003):
            bp.put(pm.encode(_truth(s)))
        bp.flush()
        assert done.wait(10.0), f"received {len(got)} of 1003"
        assert got == list(range(1003)) and bp.samples_put == 101
        assert stats.seq.gaps == 0 and stats.decode_errors == 0
    finally:
        pub.undeclare()
        sub.undeclare()
