"""The status record is declared once (protocols.status.CONTROL_STATUS): the record, the
view, the message and its codec follow from the table, and a field added to a table is
carried end to end with no other edit."""

import dataclasses
import hashlib
import math

import numpy as np
import pytest

from protocols import messages as pm
from protocols import status as ps
from protocols.status import BOOL, CONTROL_STATUS, F64, I32, Field, RecordSpec

NAMES = tuple(f.name for f in CONTROL_STATUS)


def test_record_view_and_message_follow_the_table():
    assert tuple(f.name for f in dataclasses.fields(ps.ControlStatus)) == NAMES
    assert ps.StatusView.__slots__ == NAMES
    msg_fields = tuple(f.name for f in dataclasses.fields(pm.ControlStatusMsg))
    assert msg_fields == NAMES + ("controller", "seq", "version")
    assert pm.ControlStatusMsg.VERSION == ps.STATUS_VERSION
    assert pm._CS.format == "<2sBBQ39dBBiHB"  # the layout the module docstrings describe
    for f in CONTROL_STATUS:  # units and meanings are written, and reach the docs
        assert f.doc and f.name in ps.ControlStatus.__doc__
        assert f.name in pm.ControlStatusMsg.__doc__


def _sample(rows: int) -> pm.ControlStatusMsg:
    a = np.arange(1.0, 40.0) / 8.0
    return pm.ControlStatusMsg(
        a[0], a[1:5], a[5:8], a[8:11], a[11], a[12:15], a[15], a[16:19], a[19], a[20:28],
        a[28:31], a[31:34], np.array([True, False, True, True]), a[34:38], True, a[38], -7,
        None if rows == 0 else np.arange(rows * 13.0).reshape(rows, 13) / 4.0, "dca",
        seq=12345)


@pytest.mark.parametrize(("rows", "size", "digest"), [
    (0, 336, "7d8942ea3f954d7c972b3f830781c5ff66cb5533747b5da2cdbe487fd52ab806"),
    (21, 2520, "7e1170963eb00c69d7bc0dcf5c4bed80782890b019b2d05b9aeaede16c3093f1"),
])
def test_the_generated_codec_writes_the_hand_written_codecs_bytes(rows, size, digest):
    # digests of the hand-written codec's bytes (commit 89dc0ce), before the table
    buf = pm.encode(_sample(rows))
    assert len(buf) == size and hashlib.sha256(buf).hexdigest() == digest


def test_defaults_are_the_no_such_field_values():
    rec = ps.ControlStatus(t=1.0)
    assert math.isnan(rec.k_t) and np.isnan(rec.gamma).all() and rec.gamma.shape == (8,)
    assert rec.saturated.dtype == bool and not rec.saturated.any()
    assert rec.nmpc_ran is False and rec.nmpc_status == 0 and rec.x_pred is None
    assert ps.ControlStatus(t=2.0).gamma is not rec.gamma  # one array per record
    back = pm.decode(pm.encode_status_record(ps.StatusView(t=1.0), "x", 3))
    assert back.t == 1.0 and np.isnan(back.u_rotor_N).all() and back.x_pred is None
    with pytest.raises(TypeError):
        ps.ControlStatus(1.0)  # by name only: no order to keep in step
    with pytest.raises(TypeError):
        ps.StatusView(no_such_field=1.0)


def test_bad_tables_are_refused():
    ok = Field("a", F64, (), "", "")
    for bad in (Field("a", "f32", (), "", ""), Field("a", F64, (0,), "", ""),
                Field("a", BOOL, (9,), "", ""), Field("a", I32, (3,), "", ""),
                Field("a", BOOL, (None, 3), "", ""), Field("seq", F64, (), "", ""),
                Field("class", F64, (), "", "")):
        with pytest.raises(ValueError):
            RecordSpec("R", (bad,), 1)
    with pytest.raises(ValueError, match="duplicate"):
        RecordSpec("R", (ok, ok), 1)


# --- a field added: record -> encode -> decode -> view ------------------------------------

EXTRA = (
    Field("m_hat_kg", F64, (), "kg", "Estimated mass."),  # between k_t and gamma
    Field("sigma_hat", F64, (6,), "N, N m", "L1 disturbance estimate."),  # at the end
    Field("rotor_failed", BOOL, (3,), "", "Rotors detected failed."),
    Field("estimator_status", I32, (), "", "0 ok."),
    Field("x_est", F64, (None, 4), "", "A second row array."),
)
K_T = NAMES.index("k_t")
WIDER = RecordSpec("ControlStatus",
                   CONTROL_STATUS[:K_T + 1] + EXTRA[:1] + CONTROL_STATUS[K_T + 1:] + EXTRA[1:],
                   version=2)
CODEC = pm.RecordCodec(WIDER, pm.ControlStatusMsg.TYPE_ID, "ControlStatusMsg")


def _values(as_lists: bool) -> dict:
    r = np.random.default_rng(5)
    out = {}
    for f in WIDER.fields:
        if f.rows:
            v = r.standard_normal((3, f.width))
        elif f.dtype == BOOL:
            v = r.integers(0, 2, f.width).astype(bool) if f.shape else True
        elif f.dtype == I32:
            v = -int(r.integers(1, 100))
        else:
            v = r.standard_normal(f.width) if f.shape else float(r.standard_normal())
        out[f.name] = v.tolist() if as_lists and isinstance(v, np.ndarray) and not f.rows \
            else v
    return out


def _assert_same(a, b, names):
    for n in names:
        x, y = getattr(a, n), getattr(b, n)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=n)
            assert np.asarray(x).dtype == np.asarray(y).dtype, n
        else:
            assert x == y, n


def test_a_field_added_to_the_table_goes_end_to_end():
    vals = _values(as_lists=False)
    rec = WIDER.record(**vals)  # the record has the new fields, as arrays
    assert rec.sigma_hat.shape == (6,) and rec.m_hat_kg == vals["m_hat_kg"]
    buf = CODEC.pack(rec, "dca", 7, True)  # encode
    extra = 8 * (1 + 6) + 1 + 4 + 2 + 8 * 3 * 4
    assert len(buf) == pm._CS_FIXED + 8 * 3 * 13 + extra + 3
    msg = CODEC.decode(buf)  # decode: every field back, the new ones included
    assert type(msg) is CODEC.message and (msg.controller, msg.seq, msg.version) == ("dca", 7, 2)
    _assert_same(msg, rec, WIDER.names)
    assert CODEC.encode(msg) == buf
    # the view: the controller's own floats and lists pack to the same bytes...
    view = WIDER.view(**_values(as_lists=True))
    assert CODEC.pack(view, "dca", 7, True) == buf
    # ...and make the same record
    _assert_same(view.record(), rec, WIDER.names)
    _assert_same(CODEC.message.from_record(view, "dca", 7), msg, WIDER.names)
    # without the row arrays (a sample without a new prediction)
    short = CODEC.decode(CODEC.pack(view, "dca", 8, False))
    assert short.x_pred is None and short.x_est is None and short.x_pred_rows == 0
    # a controller that does not have the new fields leaves them at "none"
    old = WIDER.view(**{n: v for n, v in _values(True).items()
                        if n not in {f.name for f in EXTRA}})
    got = CODEC.decode(CODEC.pack(old, "dca", 9, True))
    assert math.isnan(got.m_hat_kg) and np.isnan(got.sigma_hat).all()
    assert not got.rotor_failed.any() and got.estimator_status == 0 and got.x_est is None


def test_the_new_layout_is_a_new_version_on_the_wire():
    buf = CODEC.pack(WIDER.view(**_values(True)), "dca", 1, True)
    with pytest.raises(pm.DecodeError, match="ControlStatusMsg version 2 .* reads version 1"):
        pm.decode(buf)  # this build's table is version 1
    with pytest.raises(pm.DecodeError, match="version 1 on the wire"):
        CODEC.decode(pm.encode(_sample(21)))


def test_the_generated_checks_of_a_wider_table():
    view = WIDER.view(**_values(True))
    view.sigma_hat = [1.0] * 5
    with pytest.raises(pm.EncodeError, match="sigma_hat: expected shape"):
        CODEC.pack(view, "dca", 1, True)
    view = WIDER.view(**_values(True))
    view.rotor_failed = [True]
    with pytest.raises(pm.EncodeError, match="rotor_failed: expected 3 flags"):
        CODEC.pack(view, "dca", 1, True)
    view = WIDER.view(**_values(True))
    view.x_est = np.zeros((2, 5))
    with pytest.raises(pm.EncodeError, match="x_est"):
        CODEC.pack(view, "dca", 1, True)
    buf = CODEC.pack(WIDER.view(**_values(True)), "dca", 1, True)
    for n in range(len(buf)):
        with pytest.raises(pm.DecodeError):
            CODEC.decode(buf[:n])
    with pytest.raises(pm.DecodeError):
        CODEC.decode(buf + b"\0")
    bad = bytearray(buf)
    # rotor_failed's byte: the fixed part ends ... rotor_failed (B), estimator_status (i),
    # two row counts (H), the name's length (B)
    bad[CODEC.fixed_size - 10] = 8  # a fourth bit of a 3-flag mask
    with pytest.raises(pm.DecodeError, match="rotor_failed: mask 8 has more than 3 bits"):
        CODEC.decode(bytes(bad))
