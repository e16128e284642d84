"""MAVLink 2 message signing: keys, the signing clock, signing and verification.

The vehicle (``flightstack start --signing-key FILE``) and the ground station
(``groundstation ... --signing-key FILE``) share one 32-byte secret key. A
key file holds it as 64 hex characters (surrounding whitespace ignored);
``--signing-passphrase TEXT`` derives it as MAVProxy does,
``sha256(passphrase.encode()).digest()``. The key never appears in an error,
a log line, ``repr`` or a statistics dict: :class:`SigningKey` hides it.

Wire format (MAVLink 2 signing spec): incompat flag 0x01 set, and 13 bytes
after the CRC: ``link_id`` (1), ``timestamp`` (6, little-endian, 10 us units
since 2015-01-01 00:00 GMT) and ``signature`` = the first 6 bytes of
``sha256(key + header + payload + crc + link_id + timestamp)``.

Timestamps. The signing clock (:class:`SigningClock`) is the wall clock in
those units, never behind the newest authenticated timestamp received (the
spec: a system updates its clock from signed frames it accepts). Every
frame sent gets ``max(last sent + 1, clock)``: unique per stream and
following real time, so a receiver that starts later than a minute after us
still accepts our frames (pymavlink only adds 1 per frame to its start time,
and :class:`Signer` does not rely on that).

Verification (:class:`Verifier`), in this order:

1. no signature: accepted only when the message id is in the verifier's
   ``accept_unsigned`` set, else ``rejected_unsigned``;
2. the signature is checked first (constant-time compare); a mismatch is
   ``rejected_bad_signature`` and changes no state (pymavlink records the
   timestamp of a forged frame before checking it, so a forgery with a far
   future timestamp would block the real stream; not here);
3. replay: the last timestamp of each stream (sender system id, component id,
   link id) is kept; a timestamp not greater than it is ``rejected_replay``.
   A stream not seen before (first frame since start, or evicted from the
   table of :data:`MAX_STREAMS`) must not be more than :data:`MAX_AGE_S`
   (1 minute) older than the local signing clock, else ``rejected_old``
   (a capture replayed after a restart). Known streams are judged by their
   own last timestamp only, as the spec and PX4 do: a sender whose clock
   lags (pymavlink's) keeps working on a long link.
4. accepted: ``accepted_signed``, the stream's timestamp and the local clock
   move forward; the message is marked ``msg._signed = True``
   (``msg.get_signed()``).

Link ids: a system uses one link id per channel it sends on, so each channel
is its own replay stream. The vehicle signs its GCS link with 0 and its API
link with 1; a ground-station process uses its process id mod 256, so two
ground-station processes running at once (a ``log`` and an ``arm``) do not
share a stream.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections import OrderedDict
from pathlib import Path

EPOCH_2015_UNIX_S = 1420070400  # 2015-01-01 00:00:00 GMT
UNITS_PER_S = 100_000  # 10 us
MAX_AGE_S = 60.0
MAX_AGE_UNITS = int(MAX_AGE_S * UNITS_PER_S)
MAX_STREAMS = 4096
KEY_LEN = 32
SIG_LEN = 13  # link id + timestamp + signature
IFLAG_SIGNED = 0x01
STX2 = 0xFD

#: verifier outcomes (the counters' names)
ACCEPTED_SIGNED = "accepted_signed"
ACCEPTED_UNSIGNED = "accepted_unsigned"
REJECTED_UNSIGNED = "rejected_unsigned"
REJECTED_BAD_SIGNATURE = "rejected_bad_signature"
REJECTED_REPLAY = "rejected_replay"
REJECTED_OLD = "rejected_old"
OUTCOMES = (ACCEPTED_SIGNED, ACCEPTED_UNSIGNED, REJECTED_UNSIGNED, REJECTED_BAD_SIGNATURE,
            REJECTED_REPLAY, REJECTED_OLD)
ACCEPTED = frozenset((ACCEPTED_SIGNED, ACCEPTED_UNSIGNED))

_TS = struct.Struct("<Q")


class SigningKeyError(ValueError):
    """A key file or passphrase that gives no key (the message never holds key material)."""


class SigningKey:
    """A 32-byte secret; ``repr``/``str`` never show it."""

    __slots__ = ("_key",)

    def __init__(self, key: bytes):
        key = bytes(key)
        if len(key) != KEY_LEN:
            raise SigningKeyError(f"a signing key is {KEY_LEN} bytes, got {len(key)}")
        self._key = key

    @property
    def secret(self) -> bytes:
        return self._key

    def __repr__(self) -> str:
        return "SigningKey(<secret>)"

    __str__ = __repr__

    def __eq__(self, other) -> bool:
        return isinstance(other, SigningKey) and hmac.compare_digest(self._key, other._key)

    def __hash__(self) -> int:
        return hash(SigningKey)


def key_from_passphrase(passphrase: str) -> SigningKey:
    """MAVProxy's ``signing setup PASSPHRASE``: the SHA-256 of the UTF-8 passphrase."""
    if not passphrase:
        raise SigningKeyError("the signing passphrase is empty")
    return SigningKey(hashlib.sha256(passphrase.encode()).digest())


def load_key_file(path) -> SigningKey:
    """The key in ``path``: 64 hex characters (a 32-byte key), whitespace around ignored."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"cannot read signing key file {str(p)!r}: "
                              f"{exc.strerror or exc}") from None
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(f"signing key file {str(p)!r}: not text (expected 64 hex "
                              f"characters)") from None
    if len(text) != 2 * KEY_LEN:
        raise SigningKeyError(f"signing key file {str(p)!r}: expected {2 * KEY_LEN} hex "
                              f"characters (a {KEY_LEN}-byte key), got {len(text)} characters")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise SigningKeyError(f"signing key file {str(p)!r}: not hexadecimal (expected "
                              f"{2 * KEY_LEN} hex characters)") from None
    return SigningKey(key)


def key_from_args(key_file, passphrase) -> SigningKey | None:
    """The key of ``--signing-key FILE`` / ``--signing-passphrase TEXT`` (None: no signing)."""
    if key_file is not None and passphrase is not None:
        raise SigningKeyError("give --signing-key or --signing-passphrase, not both")
    if key_file is not None:
        return load_key_file(key_file)
    if passphrase is not None:
        return key_from_passphrase(passphrase)
    return None


def add_cli_options(parser_or_group) -> None:
    """``--signing-key FILE`` and ``--signing-passphrase TEXT`` on an argparse parser/group."""
    parser_or_group.add_argument(
        "--signing-key", default=None, metavar="FILE",
        help="MAVLink 2 signing: the shared 32-byte key as 64 hex characters in FILE")
    parser_or_group.add_argument(
        "--signing-passphrase", default=None, metavar="TEXT",
        help="MAVLink 2 signing with the key sha256(TEXT) (MAVProxy's); visible in the "
             "process list, prefer --signing-key")


def unix_to_units(t_unix_s: float) -> int:
    return max(0, int((t_unix_s - EPOCH_2015_UNIX_S) * UNITS_PER_S))


class SigningClock:
    """The local signing time: the wall clock in 10 us units since 2015, never behind the
    newest authenticated timestamp seen (:meth:`observe`)."""

    def __init__(self, wall=time.time):
        self._wall = wall
        self.high = 0

    def now(self) -> int:
        t = unix_to_units(self._wall())
        return t if t > self.high else self.high

    def observe(self, timestamp: int) -> None:
        if timestamp > self.high:
            self.high = timestamp


class Signer:
    """Timestamps for one outgoing stream (one link id): ``max(last + 1, clock)``."""

    def __init__(self, key: SigningKey, link_id: int, clock: SigningClock | None = None):
        if not 0 <= link_id <= 255:
            raise ValueError(f"link id must be 0..255, got {link_id}")
        self.key = key
        self.link_id = link_id
        self.clock = clock or SigningClock()
        self.last = 0
        self.signed = 0

    def next_timestamp(self) -> int:
        t = self.clock.now()
        self.last = t if t > self.last else self.last + 1
        self.signed += 1
        return self.last

    def __repr__(self) -> str:
        return f"Signer(link_id={self.link_id}, signed={self.signed})"


def signature(key: SigningKey, signed_part) -> bytes:
    """The 6-byte signature of ``header + payload + crc + link_id + timestamp``."""
    return hashlib.sha256(key.secret + bytes(signed_part)).digest()[:6]


def sign_frame(frame: bytes, key: SigningKey, link_id: int, timestamp: int) -> bytes:
    """Append a signature block to a MAVLink 2 frame whose incompat flag 0x01 is already
    set (it is covered by the CRC: set it before the CRC is computed)."""
    if frame[0] != STX2 or not frame[2] & IFLAG_SIGNED:
        raise ValueError("sign_frame needs a MAVLink 2 frame with the signed flag set")
    head = bytes(frame) + bytes((link_id,)) + _TS.pack(timestamp)[:6]
    return head + signature(key, head)


def frame_is_signed(frame) -> bool:
    return len(frame) > 2 and frame[0] == STX2 and bool(frame[2] & IFLAG_SIGNED)


def frame_link_id_timestamp(frame) -> tuple[int, int]:
    """(link id, timestamp) of a signed frame."""
    blk = bytes(frame[-SIG_LEN:])
    return blk[0], int.from_bytes(blk[1:7], "little")


class Verifier:
    """Checks incoming frames (see the module doc); ``counters`` per outcome."""

    def __init__(self, key: SigningKey, accept_unsigned=frozenset(),
                 clock: SigningClock | None = None, max_streams: int = MAX_STREAMS):
        self.key = key
        self.accept_unsigned = frozenset(accept_unsigned)
        self.clock = clock or SigningClock()
        self.max_streams = max_streams
        self.streams: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        self.counters = dict.fromkeys(OUTCOMES, 0)
        self._h0 = hashlib.sha256(key.secret)

    def __repr__(self) -> str:
        return f"Verifier(streams={len(self.streams)}, counters={self.counters})"

    def check(self, frame, msg_id: int, src_system: int, src_component: int) -> str:
        """The outcome for one CRC-valid frame (bytes-like, the whole frame)."""
        out = self._check(frame, msg_id, src_system, src_component)
        self.counters[out] += 1
        return out

    def _check(self, frame, msg_id: int, src_system: int, src_component: int) -> str:
        if not frame_is_signed(frame):
            return ACCEPTED_UNSIGNED if msg_id in self.accept_unsigned else REJECTED_UNSIGNED
        if len(frame) < 12 + SIG_LEN:
            return REJECTED_BAD_SIGNATURE
        h = self._h0.copy()
        h.update(frame[:-6])
        if not hmac.compare_digest(h.digest()[:6], bytes(frame[-6:])):
            return REJECTED_BAD_SIGNATURE
        link_id, ts = frame_link_id_timestamp(frame)
        stream = (src_system, src_component, link_id)
        last = self.streams.get(stream)
        if last is None:
            if ts + MAX_AGE_UNITS < self.clock.now():
                return REJECTED_OLD
        elif ts <= last:
            return REJECTED_REPLAY
        self.streams[stream] = ts
        self.streams.move_to_end(stream)
        if len(self.streams) > self.max_streams:
            self.streams.popitem(last=False)
        self.clock.observe(ts)
        return ACCEPTED_SIGNED
