"""The fast wire layouts of protocols.mavlink: the bytes and values pymavlink gives."""

import math

import numpy as np
import pytest

from protocols import mavlink as mav

M = mav.mavlink


def _random_messages(rng, n):
    """HIL messages with random values (zeros included, to exercise payload truncation)."""
    out = []
    for i in range(n):
        t = int(rng.integers(0, 2**40))
        v = rng.standard_normal(3) * (0.0 if i % 7 == 0 else 1.0)
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        kind = i % 4
        if kind == 0:
            out.append(mav.hil_sensor(t, v + [0, 0, 9.8], v, q if i % 3 else None,
                                      None if i % 5 == 0 else float(rng.uniform(-5, 50))))
        elif kind == 1:
            out.append(mav.odometry(t, v * 10, q, v, -v, velocity_frame=("body", "local")[i % 2],
                                    pos_var_m2=None if i % 2 else 1e-4))
        elif kind == 2:
            out.append(mav.hil_state_quaternion(t, v * 100, q, v * 3, v, -v))
        else:
            out.append(mav.hil_actuator_controls(t, rng.uniform(0, 1, 4), bool(i % 3),
                                                 lockstep=bool(i % 2)))
    out.append(mav.hil_actuator_controls(0, [0, 0, 0, 0], False, lockstep=False))  # all zero
    return out


def test_fast_encoding_is_pymavlinks_bytes():
    rng = np.random.default_rng(4)
    slow = mav.Link(7, 3)
    fast = mav.Link(7, 3, fast_ids=mav.FAST_IDS_HIL)
    for _ in range(300):  # sequence numbers wrap at 256
        slow.encode(mav.hil_actuator_controls(1, [0.5] * 4, True))
        fast.encode(mav.hil_actuator_controls(1, [0.5] * 4, True))
    msgs = _random_messages(rng, 400)
    a = [slow.encode(m) for m in msgs]
    for m in msgs:  # the fast encoder must not fall back on pymavlink's packer
        m.pack = None
    b = [fast.encode(m) for m in msgs]
    assert a == b
    assert slow.bytes_out == fast.bytes_out and slow.mav.seq == fast.mav.seq
    assert min(len(x) for x in a) < 12 + M.MAVLink_hil_actuator_controls_message.unpacker.size


def _values(m):
    """A FastMessage's fields as pymavlink's to_dict gives them (arrays as lists)."""
    return {f: (list(v) if isinstance(v, tuple) else v) for f, v in m._asdict().items()}


def test_fast_parsing_gives_pymavlinks_values_in_any_chunking():
    rng = np.random.default_rng(5)
    msgs = _random_messages(rng, 200)
    data = b"".join(mav.Link(1, 1).encode(m) for m in msgs)
    slow = mav.Link(2, 1)
    fast = mav.Link(2, 1, fast_ids=mav.FAST_IDS_HIL)
    got_slow, got_fast, i = slow.feed(data), [], 0
    while i < len(data):
        k = int(rng.integers(1, 90))
        got_fast += fast.feed(data[i:i + k])
        i += k
    assert len(got_fast) == len(got_slow) == len(msgs)
    for s, f in zip(got_slow, got_fast, strict=True):
        assert isinstance(f, mav.FastMessage)
        assert f.get_msgId() == s.get_msgId() and f.get_type() == s.get_type()
        vs = {k: v for k, v in s.to_dict().items() if k != "mavpackettype"}
        vf = _values(f)
        assert vs.keys() == vf.keys()
        for k in vs:
            a, b = vs[k], vf[k]
            assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)) \
                or (isinstance(a, list) and np.array_equal(a, b, equal_nan=True)), k
    # and the decoders read both alike
    for s, f in zip(got_slow, got_fast, strict=True):
        if s.get_msgId() == M.MAVLINK_MSG_ID_ODOMETRY:
            a, b = mav.decode_odometry(s), mav.decode_odometry(f)
            assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
        elif s.get_msgId() == M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            a, b = mav.decode_actuators(s), mav.decode_actuators(f)
            assert a[0] == b[0] and np.array_equal(a[1], b[1]) and a[2] == b[2]


def test_fast_parser_rejects_what_the_slow_one_rejects():
    rng = np.random.default_rng(6)
    msgs = _random_messages(rng, 60)
    frames = [mav.Link(1, 1).encode(m) for m in msgs]
    for trial in range(300):
        f = bytearray(frames[trial % len(frames)])
        j = int(rng.integers(1, len(f)))
        f[j] ^= 1 << int(rng.integers(0, 8))  # one flipped bit anywhere but the marker
        tail = mav.Link(1, 1).encode(mav.hil_actuator_controls(9, [0.1] * 4, True))
        slow, fast = mav.Link(2, 1), mav.Link(2, 1, fast_ids=mav.FAST_IDS_HIL)
        a = slow.feed(bytes(f) + tail)
        b = fast.feed(bytes(f) + tail)
        assert [m.get_msgId() for m in a] == [m.get_msgId() for m in b]
        assert (slow.bad_frames, slow.bad_bytes, slow.frames_ok) == \
            (fast.bad_frames, fast.bad_bytes, fast.frames_ok)
        assert b and b[-1].time_usec == 9  # the valid frame after the damage is found


def test_signed_links_take_the_pymavlink_path():
    from protocols import signing

    key = signing.key_from_passphrase("fast")
    tx = mav.Link(1, 1, signer=signing.Signer(key, link_id=0), fast_ids=mav.FAST_IDS_HIL)
    frame = tx.encode(mav.hil_actuator_controls(5, [0.5] * 4, True))
    assert frame[2] & M.MAVLINK_IFLAG_SIGNED  # signed: not the fast encoder's output
    rx = mav.Link(2, 1, fast_ids=mav.FAST_IDS_HIL)
    (m,) = rx.feed(frame)
    assert not isinstance(m, mav.FastMessage) and m.time_usec == 5


def test_char_fields_have_no_fast_layout():
    with pytest.raises(ValueError, match="char"):
        mav.Link(1, 1, fast_ids=frozenset({M.MAVLINK_MSG_ID_STATUSTEXT}))


def test_bad_values_give_value_error():
    link = mav.Link(1, 1, fast_ids=mav.FAST_IDS_HIL)
    m = mav.hil_actuator_controls(1, [0.5] * 4, True)
    m.mode = 300  # does not fit uint8
    with pytest.raises(ValueError, match="cannot pack"):
        link.encode(m)


def test_odometry_straight_path_is_the_checked_decoder():
    rng = np.random.default_rng(8)
    tx = mav.Link(1, 1)
    fast, slow = mav.Link(2, 1, fast_ids=mav.FAST_IDS_HIL), mav.Link(2, 1)
    for i in range(3000):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        scale = (1.0, 1e3, 1e5)[i % 3]  # some beyond the plausible limits
        m = mav.odometry(i, rng.standard_normal(3) * scale, q * (1 + 0.02 * rng.uniform(-1, 1)),
                         rng.standard_normal(3) * scale / 100, rng.standard_normal(3) * scale / 100,
                         velocity_frame=("body", "local")[i % 2])
        m.q = list(m.q)
        if i % 7 == 0:
            m.child_frame_id = M.MAV_FRAME_LOCAL_ENU  # unsupported
        b = tx.encode(m)
        for rx in (fast, slow):
            (msg,) = rx.feed(b)
            try:
                want = mav._decode_odometry_checked(msg)
            except mav.HilDecodeError as exc:
                with pytest.raises(mav.HilDecodeError) as got:
                    mav.decode_odometry(msg)
                assert str(got.value) == str(exc)
                continue
            got = mav.decode_odometry(msg)
            assert got.time_usec == want.time_usec
            for a, b_ in zip(got[1:], want[1:], strict=True):
                assert np.array_equal(a, b_)  # bit for bit


def test_encode_args_is_encode_of_the_message():
    rng = np.random.default_rng(9)
    a, b = mav.Link(3, 1, fast_ids=mav.FAST_IDS_HIL), mav.Link(3, 1, fast_ids=mav.FAST_IDS_HIL)
    slow = mav.Link(3, 1)  # no fast layouts: encode_args builds the message
    for i in range(200):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        args = mav.odometry_args(i, list(rng.standard_normal(3)), list(q),
                                 list(rng.standard_normal(3)), list(rng.standard_normal(3)))
        want = a.encode(M.MAVLink_odometry_message(*args))
        assert b.encode_args(M.MAVLink_odometry_message, args) == want
        assert slow.encode_args(M.MAVLink_odometry_message, args) == want
    with pytest.raises(ValueError, match="cannot pack"):
        b.encode_args(M.MAVLink_odometry_message, args[:5])
