import dataclasses
import math
import struct

import numpy as np
import pytest
import zenoh

from protocols import messages as pm

NAN3 = np.full(3, np.nan)


def _truth(seq=7, state=pm.PAYLOAD_FALLING):
    r = np.random.default_rng(seq)
    return pm.TruthMsg(1.25, r.standard_normal(3), np.array([0.5, 0.5, 0.5, 0.5]),
                       r.standard_normal(3), r.standard_normal(3), r.uniform(0, 9, 4),
                       r.uniform(0, 9, 4), state, NAN3 if state == 0 else r.standard_normal(3),
                       1.9, seq=seq)


def _status(rows=21, name="dca"):
    r = np.random.default_rng(rows)
    return pm.ControlStatusMsg(
        2.5, r.uniform(0, 9, 4), r.standard_normal(3), r.standard_normal(3), 18.0,
        r.standard_normal(3), math.nan, NAN3, 1.01, np.full(8, np.nan), r.standard_normal(3),
        r.standard_normal(3), np.array([False, True, True, False]), r.standard_normal(4),
        rows > 0, 2.5e-4, -3, r.standard_normal((rows, 13)) if rows else None, name,
        seq=2**64 - 1,
    )


SAMPLES = [
    _truth(),
    _truth(seq=0, state=pm.PAYLOAD_NONE),
    _status(),
    _status(rows=0, name=""),
    _status(rows=1, name="nmrac-ünïcode"),
    pm.PayloadRequest(0.5, 0.8, np.array([0.2, 0.2])),
    pm.PayloadRequest(0.5, 0.8, np.array([0.2, -0.1]), 3.5, seq=3),
    pm.PayloadReply(True, "", 3.5, 3.96, 1.98, np.array([0.0, 0.1, -0.9]),
                    np.array([1.0, -1.0, 0.0]), seq=3),
    pm.PayloadReply(False, "mass out of range: 9 kg", math.nan, math.nan, math.nan, NAN3, NAN3),
    pm.ResetRequest(),
    pm.ResetRequest("dynamic", 42, seq=1),
    pm.ResetReply(True, "", 0.0, seq=1),
    pm.ResetReply(False, "unknown scenario 'x'", math.nan),
]


def _equal(a, b):
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert isinstance(y, np.ndarray), f.name
            assert np.asarray(x).shape == y.shape, f.name
            np.testing.assert_array_equal(np.asarray(x), y, err_msg=f.name)
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), f.name
        else:
            assert x == y, f.name


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    buf = pm.encode(msg)
    assert isinstance(buf, bytes)
    back = pm.decode(buf)
    _equal(msg, back)
    _equal(msg, pm.decode(buf, type(msg)))
    _equal(msg, pm.decode(bytearray(buf)))
    _equal(msg, pm.decode(memoryview(buf)))
    _equal(msg, pm.decode(zenoh.ZBytes(buf)))


def test_sizes_are_fixed_where_they_can_be():
    assert len(pm.encode(_truth())) == 221
    assert len(pm.encode(_status(21, "dca"))) == pm._CS_FIXED + 21 * 13 * 8 + 3
    assert _status(21).x_pred_rows == 21 and _status(0).x_pred_rows == 0


def test_decoded_arrays_are_writable_float64_copies():
    m = pm.decode(pm.encode(_truth()))
    assert m.p_W.dtype == np.float64 and m.p_W.flags.writeable
    m.p_W[0] = 99.0  # does not touch the other fields
    assert m.q_WB.tolist() == [0.5, 0.5, 0.5, 0.5]
    s = pm.decode(pm.encode(_status()))
    assert s.saturated.dtype == bool and s.x_pred.shape == (21, 13)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_every_truncation_and_padding_is_a_decode_error(msg):
    buf = pm.encode(msg)
    for n in range(len(buf)):
        with pytest.raises(pm.DecodeError):
            pm.decode(buf[:n])
    with pytest.raises(pm.DecodeError):
        pm.decode(buf + b"\x00")


def test_garbage_only_ever_raises_decode_error():
    rng = np.random.default_rng(0)
    bufs = [pm.encode(m) for m in SAMPLES]
    for _ in range(3000):
        kind = rng.integers(3)
        if kind == 0:
            b = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        else:  # a valid message with random bytes flipped (header included)
            b = bytearray(bufs[int(rng.integers(len(bufs)))])
            for _ in range(int(rng.integers(1, 6))):
                b[int(rng.integers(len(b)))] = int(rng.integers(256))
            b = bytes(b)
        try:
            pm.decode(b)
        except pm.DecodeError:
            pass
    for junk in (None, 123, "text", [1, 2, 3], object(), b"", b"QD"):
        with pytest.raises(pm.DecodeError):
            pm.decode(junk)


def test_wrong_version_is_a_clear_decode_error():
    buf = bytearray(pm.encode(_truth()))
    buf[3] = 2
    with pytest.raises(pm.DecodeError, match="TruthMsg version 2 .* reads version 1"):
        pm.decode(bytes(buf))


def test_header_errors():
    buf = pm.encode(_truth())
    with pytest.raises(pm.DecodeError, match="magic"):
        pm.decode(b"XX" + buf[2:])
    with pytest.raises(pm.DecodeError, match="unknown message type"):
        pm.decode(buf[:2] + bytes([200]) + buf[3:])
    with pytest.raises(pm.DecodeError, match="expected ControlStatusMsg, got TruthMsg"):
        pm.decode(buf, pm.ControlStatusMsg)


def test_bad_field_values_are_decode_errors():
    buf = bytearray(pm.encode(_truth()))
    buf[-1] = 3  # payload_state
    with pytest.raises(pm.DecodeError, match="payload_state"):
        pm.decode(bytes(buf))
    buf = bytearray(pm.encode(pm.ResetReply(True, "", 0.0)))
    buf[pm.HEADER_SIZE] = 2  # ok flag
    with pytest.raises(pm.DecodeError, match="flag"):
        pm.decode(bytes(buf))
    buf = bytearray(pm.encode(pm.ResetRequest("ab")))
    buf[-1] = 0xFF  # invalid UTF-8
    with pytest.raises(pm.DecodeError, match="UTF-8"):
        pm.decode(bytes(buf))
    buf = bytearray(pm.encode(_status()))
    struct.pack_into("<H", buf, pm._CS_FIXED - 3, 9999)  # x_pred rows
    with pytest.raises(pm.DecodeError):
        pm.decode(bytes(buf))


def test_encode_errors():
    t = _truth()
    for bad in (dataclasses.replace(t, p_W=np.zeros(4)),
                dataclasses.replace(t, q_WB=[1.0, 0.0, 0.0]),
                dataclasses.replace(t, payload_state=5),
                dataclasses.replace(t, seq=-1),
                dataclasses.replace(t, version=2),
                dataclasses.replace(_status(), x_pred=np.zeros((3, 12))),
                dataclasses.replace(_status(), saturated=[True]),
                dataclasses.replace(_status(), controller="x" * 300),
                pm.PayloadRequest(1.0, 1.0, np.zeros(3))):
        with pytest.raises(pm.EncodeError):
            pm.encode(bad)
    with pytest.raises(pm.EncodeError):
        pm.encode(object())


def test_lists_encode_like_arrays():
    t = _truth()
    as_lists = dataclasses.replace(t, p_W=t.p_W.tolist(), f_rotor=tuple(t.f_rotor))
    assert pm.encode(as_lists) == pm.encode(t)


def test_control_status_carries_every_controlstatus_field():
    from flightstack.control.base import ControlStatus

    want = {f.name for f in dataclasses.fields(ControlStatus)}
    have = {f.name for f in dataclasses.fields(pm.ControlStatusMsg)}
    assert want <= have, want - have
    s = _status()
    rec = ControlStatus(**{n: getattr(s, n) for n in want})
    m = pm.ControlStatusMsg.from_record(rec, "dca", seq=5)
    _equal(dataclasses.replace(s, seq=5), pm.decode(pm.encode(m)))


def test_truth_carries_every_sim_truth_field():
    from sitl.sim import Truth

    want = {f.name for f in dataclasses.fields(Truth)}
    have = {f.name for f in dataclasses.fields(pm.TruthMsg)}
    assert want <= have, want - have
    t = _truth(state=pm.PAYLOAD_ATTACHED)
    rec = Truth(**{n: getattr(t, n) for n in want} | {"payload_state": "attached"})
    m = pm.TruthMsg.from_record(rec, seq=t.seq)
    _equal(t, m)
    assert m.payload_state_name == "attached"


# --- batches ------------------------------------------------------------------------------


def test_batch_round_trip_and_plain_messages_read_alike():
    items = [_truth(seq=s) for s in range(7)] + [_truth(seq=99, state=pm.PAYLOAD_NONE)]
    data = pm.encode_batch([pm.encode(m) for m in items], first_seq=0)
    got = pm.decode_all(data, pm.TruthMsg)
    assert len(got) == len(items)
    for a, b in zip(items, got, strict=True):
        _equal(a, b)
    (one,) = pm.decode_all(pm.encode(items[0]), pm.TruthMsg)  # a plain message
    _equal(items[0], one)
    mixed = pm.encode_batch([pm.encode(_truth()), pm.encode(_status())])
    assert [type(m) for m in pm.decode_all(mixed)] == [pm.TruthMsg, pm.ControlStatusMsg]
    with pytest.raises(pm.DecodeError, match="expected TruthMsg"):
        pm.decode_all(mixed, pm.TruthMsg)


def test_every_truncation_and_padding_of_a_batch_is_a_decode_error():
    data = pm.encode_batch([pm.encode(_truth(seq=s)) for s in range(3)])
    for n in range(len(data)):
        with pytest.raises(pm.DecodeError):
            pm.decode_all(data[:n], pm.TruthMsg)
    with pytest.raises(pm.DecodeError, match="after the batch"):
        pm.decode_all(data + b"\0", pm.TruthMsg)
    bad_count = bytearray(data)
    bad_count[12:14] = struct.pack("<H", 0)
    with pytest.raises(pm.DecodeError, match="batch of 0"):
        pm.decode_all(bytes(bad_count))
    bad_version = bytearray(data)
    bad_version[3] = 9
    with pytest.raises(pm.DecodeError, match="batch version 9"):
        pm.decode_all(bytes(bad_version))
    with pytest.raises(pm.EncodeError):
        pm.encode_batch([])


def test_a_status_record_packs_to_the_messages_bytes():
    m = _status()
    assert pm.encode_status_record(m, m.controller, m.seq) == pm.encode(m)
    bare = dataclasses.replace(m, x_pred=None)
    assert pm.encode_status_record(m, m.controller, m.seq, with_prediction=False) == \
        pm.encode(bare)


def test_truth_from_the_state_vector_packs_to_the_messages_bytes():
    from sitl.airframe import load_airframe
    from sitl.config import load_sim_params
    from sitl.scenario import Scenario
    from sitl.sim import Simulation

    sp = load_sim_params()
    sim = Simulation(load_airframe(), sp, Scenario.from_defaults("static", sp.scenario, seed=1))
    for _ in range(2000):  # through the fall and the impact: all three payload states
        sim.advance(sim.truth().u_rotor * 1.01)
        t, x, u, state, p_P, mass = sim.truth_lists()
        want = pm.encode(pm.TruthMsg.from_record(sim.truth(), 7))
        assert pm.encode_truth_state(7, t, x, u, pm.PAYLOAD_STATES[state], p_P, mass) == want
    assert sim.payload_state == "attached"
    with pytest.raises(pm.EncodeError):
        pm.encode_truth_state(0, t, x, u, 5, p_P, mass)
