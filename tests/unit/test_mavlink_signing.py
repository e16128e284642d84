"""MAVLink 2 signing: key files, signatures, the replay window; GcsLinks with a key."""

import hashlib
import socket
import time

import pytest

from flightstack import mavlink as G
from flightstack.param_store import ParamStore
from flightstack.params import load_params
from protocols import mavlink as mav
from protocols import signing as S
from tests.unit.test_gcs import HOME, FakeCommander, Source

M = mav.mavlink
KEY = S.SigningKey(bytes(range(32)))
OTHER = S.SigningKey(b"\x55" * 32)


def _frame(key=KEY, link_id=3, ts=None, msg=None, sysid=255, signed=True):
    """A frame packed and signed by pymavlink itself (not by protocols.signing)."""
    m = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
    if signed:
        m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id = key.secret, True, link_id
        m.signing.timestamp = S.unix_to_units(time.time()) if ts is None else ts
    msg = msg or M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(m))


def _check(v, frame, msg_id=M.MAVLINK_MSG_ID_COMMAND_LONG, sysid=255):
    return v.check(frame, msg_id, sysid, 190)


# --- keys ---------------------------------------------------------------------------------


def test_key_file_and_passphrase(tmp_path):
    p = tmp_path / "k"
    p.write_text(KEY.secret.hex().upper() + "\n")
    assert S.load_key_file(p) == KEY
    assert S.key_from_passphrase("hunter2").secret == hashlib.sha256(b"hunter2").digest()
    assert S.key_from_args(None, None) is None
    assert "00010203" not in repr(KEY) and "00010203" not in str(KEY)


@pytest.mark.parametrize("content", ["ab" * 31 + "a", "zz" * 32, "ab" * 33, "", "\xff" * 64])
def test_bad_key_files_do_not_echo_the_content(tmp_path, content):
    p = tmp_path / "k"
    p.write_bytes(content.encode("latin-1"))
    with pytest.raises(S.SigningKeyError) as e:
        S.load_key_file(p)
    msg = str(e.value)
    assert "\n" not in msg and "64 hex" in msg
    assert not content or content[:8] not in msg


def test_missing_key_file_and_both_options(tmp_path):
    with pytest.raises(S.SigningKeyError, match="cannot read"):
        S.load_key_file(tmp_path / "nope")
    with pytest.raises(S.SigningKeyError, match="not both"):
        S.key_from_args(tmp_path / "nope", "x")
    with pytest.raises(S.SigningKeyError, match="empty"):
        S.key_from_passphrase("")


# --- signing and verification ---------------------------------------------------------------


def test_our_signature_is_pymavlinks():
    ts = S.unix_to_units(time.time())
    f = _frame(ts=ts)
    unsigned = bytearray(_frame(signed=False))
    assert S.frame_is_signed(f) and not S.frame_is_signed(unsigned)
    assert S.frame_link_id_timestamp(f) == (3, ts)
    # same header (signed flag set: a new CRC), then the same block
    link = mav.Link(255, 190, signer=S.Signer(KEY, 3, S.SigningClock(lambda: 0.0)))
    link.signer.last = ts - 1
    ours = link.encode(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert ours == f


def test_verifier_outcomes():
    v = S.Verifier(KEY, accept_unsigned={M.MAVLINK_MSG_ID_HEARTBEAT})
    now = S.unix_to_units(time.time())
    f = _frame(ts=now)
    assert _check(v, f) == S.ACCEPTED_SIGNED
    assert _check(v, f) == S.REJECTED_REPLAY  # the same bytes again
    assert _check(v, _frame(ts=now - 5)) == S.REJECTED_REPLAY  # older, same stream
    assert _check(v, _frame(ts=now + 1)) == S.ACCEPTED_SIGNED
    assert _check(v, _frame(ts=now + 1, link_id=4)) == S.ACCEPTED_SIGNED  # another stream
    assert _check(v, _frame(key=OTHER, ts=now + 10)) == S.REJECTED_BAD_SIGNATURE
    assert _check(v, _frame(signed=False)) == S.REJECTED_UNSIGNED
    hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    assert _check(v, _frame(signed=False, msg=hb), M.MAVLINK_MSG_ID_HEARTBEAT) == \
        S.ACCEPTED_UNSIGNED
    # a new stream more than a minute behind the local clock: a capture replayed later
    assert _check(v, _frame(ts=now - 61 * S.UNITS_PER_S, sysid=7), sysid=7) == S.REJECTED_OLD
    assert _check(v, _frame(ts=now - 50 * S.UNITS_PER_S, sysid=8), sysid=8) == S.ACCEPTED_SIGNED
    # a tampered byte (payload) breaks the signature
    bad = bytearray(_frame(ts=now + 20))
    bad[12] ^= 1
    assert _check(v, bytes(bad)) == S.REJECTED_BAD_SIGNATURE
    assert v.counters == {"accepted_signed": 4, "accepted_unsigned": 1, "rejected_unsigned": 1,
                          "rejected_bad_signature": 2, "rejected_replay": 2, "rejected_old": 1}


def test_a_forgery_does_not_move_the_stream():
    """pymavlink records a frame's timestamp before checking its signature; we do not."""
    v = S.Verifier(KEY)
    now = S.unix_to_units(time.time())
    assert _check(v, _frame(key=OTHER, ts=now + 10**9)) == S.REJECTED_BAD_SIGNATURE
    assert _check(v, _frame(ts=now)) == S.ACCEPTED_SIGNED


def test_clock_follows_wall_and_received():
    wall = [S.EPOCH_2015_UNIX_S + 100.0]
    clock = S.SigningClock(lambda: wall[0])
    sg = S.Signer(KEY, 0, clock)
    t1, t2 = sg.next_timestamp(), sg.next_timestamp()
    assert t1 == 100 * S.UNITS_PER_S and t2 == t1 + 1  # unique within one 10 us tick
    wall[0] += 1.0
    assert sg.next_timestamp() == 101 * S.UNITS_PER_S  # follows real time
    clock.observe(500 * S.UNITS_PER_S)
    assert sg.next_timestamp() == 500 * S.UNITS_PER_S


def test_stream_table_is_bounded():
    v = S.Verifier(KEY, max_streams=4)
    now = S.unix_to_units(time.time())
    for i in range(10):
        assert _check(v, _frame(ts=now, link_id=i)) == S.ACCEPTED_SIGNED
    assert len(v.streams) == 4


def test_link_drops_rejected_frames_and_marks_signed():
    rx = mav.Link(1, 1, verifier=S.Verifier(KEY, {M.MAVLINK_MSG_ID_HEARTBEAT}))
    hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    good = _frame()
    data = _frame(signed=False) + _frame(signed=False, msg=hb) + _frame(key=OTHER) + good + good
    out = rx.feed(data)
    assert [m.get_type() for m in out] == ["HEARTBEAT", "COMMAND_LONG"]
    assert [m.get_signed() for m in out] == [False, True]
    assert rx.rejected == 3 and rx.bad_frames == 0 and rx.bad_bytes == 0


def test_verify_cost_per_frame():
    """Measured: about 2 us per frame on this machine (SHA-256 of ~60 bytes)."""
    v = S.Verifier(KEY)
    base = S.unix_to_units(time.time())
    frames = [_frame(ts=base + i) for i in range(2000)]
    t0 = time.perf_counter()
    for f in frames:
        v.check(f, 76, 255, 190)
    us = (time.perf_counter() - t0) / len(frames) * 1e6
    print(f"verify: {us:.2f} us per frame")
    assert v.counters["accepted_signed"] == len(frames)
    assert us < 100.0


# --- GcsLinks with a key --------------------------------------------------------------------


class _Client:
    def __init__(self, port, key=None, link_id=9):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.addr = ("127.0.0.1", port)
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        if key is not None:
            s = self.mav.signing
            s.secret_key, s.sign_outgoing, s.link_id = key.secret, True, link_id
            s.timestamp = S.unix_to_units(time.time())
        self.rx = M.MAVLink(None)
        self.rx.robust_parsing = True

    def send(self, msg) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.addr)
        return buf

    def frames(self, seconds):
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            for m in self.rx.parse_buffer(data) or []:
                out.append(m)
        return out

    def close(self):
        self.sock.close()


def _arm():
    return M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def test_gcs_links_with_signing():
    cmdr = FakeCommander()
    links = G.GcsLinks(1, cmdr, ParamStore(load_params()), Source(),
                       gcs_remote=("127.0.0.1", 9), gcs_local_port=0,
                       api_remote=("127.0.0.1", 9), api_local_port=0, home=HOME,
                       signing_key=KEY).start()
    clients = [_Client(links.api_port), _Client(links.api_port, OTHER),
               _Client(links.api_port, KEY)]
    try:
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
        unsigned, wrong, good = clients
        unsigned.send(hb)  # accepted unsigned: the client gets telemetry ...
        unsigned.send(_arm())  # ... but its commands are dropped
        wrong.send(_arm())
        got = unsigned.frames(1.3) + wrong.frames(0.1)
        assert not [m for m in got if m.get_type() == "COMMAND_ACK"]
        assert any(m.get_type() == "HEARTBEAT" for m in got)
        assert links.gcs_heartbeat_age_s() is None  # an unsigned heartbeat does not count
        arm = good.send(_arm())
        acks = [m for m in good.frames(0.5) if m.get_type() == "COMMAND_ACK"]
        assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED]
        good.sock.sendto(arm, good.addr)  # replay
        assert not [m for m in good.frames(0.5) if m.get_type() == "COMMAND_ACK"]
        good.send(hb)
        time.sleep(0.2)
        assert links.gcs_heartbeat_age_s() is not None
        st = links.stats()["signing"]
        assert st["enabled"] and st["accepted_signed"] == 2 and st["accepted_unsigned"] == 1
        assert st["rejected_unsigned"] == 1 and st["rejected_bad_signature"] == 1
        assert st["rejected_replay"] == 1
        assert len([c for c in cmdr.calls if c[0] == "arm"]) == 1  # the signed one only
        # the vehicle's frames are signed with the key (checked independently)
        for m in good.frames(0.3):
            buf = m.get_msgbuf()
            assert buf[2] & 1
            assert hashlib.sha256(KEY.secret + bytes(buf[:-6])).digest()[:6] == bytes(buf[-6:])
        assert "signing" in links.stats() and KEY.secret.hex() not in repr(links.stats())
    finally:
        links.stop()
        for c in clients:
            c.close()


def test_gcs_links_unsigned_by_default():
    links = G.GcsLinks(1, FakeCommander(), ParamStore(load_params()), Source(),
                       gcs_remote=("127.0.0.1", 9), gcs_local_port=0,
                       api_remote=("127.0.0.1", 9), api_local_port=0, home=HOME).start()
    c = _Client(links.api_port)
    try:
        c.send(_arm())
        got = c.frames(0.5)
        assert [m.result for m in got if m.get_type() == "COMMAND_ACK"]
        assert not any(m.get_msgbuf()[2] & 1 for m in got)
        assert links.stats()["signing"] == {"enabled": False}
    finally:
        links.stop()
        c.close()


def test_defaults_bind_loopback():
    import inspect

    assert inspect.signature(G.GcsLinks).parameters["bind_host"].default == "127.0.0.1"
