"""Typed zenoh messages and their one codec (hand-written little-endian ``struct``).

Every message is a frozen dataclass with numpy float64 arrays, a ``seq``
(sequence number, set by the publisher, uint64) and a ``version`` (the
layout version of its type). :func:`encode` turns any of them into bytes,
:func:`decode` turns bytes back into the right type.

Wire layout: a 12-byte header ``<2sBBQ`` = magic ``b"QD"``, type id, layout
version, seq; then the type's fixed body (float64 fields in declaration
order, small integers, flags); then the variable parts (``x_pred`` rows as
float64 row-major, UTF-8 strings with a length prefix). Lengths are checked
exactly, so a truncated or padded message is rejected.

Why ``struct`` and not msgspec: ``python -m bench.codec`` measures both,
encoding the same dataclasses and decoding back into them (2-core dev box,
Python 3.11, msgspec 0.23; encode + decode, us per message):

=================  ============  ===================  ==============
message            struct        msgspec, raw arrays  msgspec, lists
=================  ============  ===================  ==============
TruthMsg           4.8 (221 B)   4.1 (220 B)          4.7 (249 B)
ControlStatusMsg   9.6 (2520 B)  9.2 (2518 B)         24.3 (2857 B)
=================  ============  ===================  ==============

(x_pred 21 x 13.) The best msgspec variant is ~0.5 us faster and the same
size; that is 0.03 % of a core at 500 Hz, not worth a dependency. Packing by
hand keeps the layout explicit, checks shapes and exact lengths, and needs
nothing beyond the standard library. Most of the time on both sides is
numpy array and dataclass construction, not the codec.

Batches: a stream published at the inner rate (``truth``, ``control/status``)
may carry several messages in one zenoh sample (:func:`encode_batch`): the
header with type id :data:`BATCH_TYPE_ID` and the first message's seq, a
uint16 count, then each encoded message with a uint32 length prefix. At 500
samples a second and more (``--speed max``), one zenoh sample per message
cost ~20 us of the publisher's time each and woke zenoh's threads on both
ends every time; in lockstep on the 2-core machine that halved the pair's
speed (bench/sitl_pair.py). :func:`decode_all` reads either form.

Decoding never raises anything but :class:`DecodeError` (garbage, wrong
length, wrong magic, unknown type, wrong version, bad enum/flag values, bad
UTF-8, not bytes at all). Encoding an invalid message raises
:class:`EncodeError`. Float values are not range-checked: NaN is how a
controller says "I have no such field".
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

MAGIC = b"QD"
_HDR = struct.Struct("<2sBBQ")  # magic, type id, layout version, seq
HEADER_SIZE = _HDR.size  # 12

PAYLOAD_NONE = 0
PAYLOAD_FALLING = 1
PAYLOAD_ATTACHED = 2
PAYLOAD_STATES = {"none": PAYLOAD_NONE, "falling": PAYLOAD_FALLING, "attached": PAYLOAD_ATTACHED}
PAYLOAD_STATE_NAMES = {v: k for k, v in PAYLOAD_STATES.items()}

X_PRED_COLS = 13  # NMPC state: p(3) q(4) v(3) omega(3)
MAX_X_PRED_ROWS = 1000


class DecodeError(ValueError):
    """Bytes that are not a valid message of this build (the only error decode raises)."""


class EncodeError(ValueError):
    """A message that cannot be encoded (wrong shapes, out-of-range integers...)."""


# --- message types ------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TruthMsg:
    """Simulator ground truth, one per physics sample published (``quad/<id>/truth``)."""

    TYPE_ID: ClassVar[int] = 1
    VERSION: ClassVar[int] = 1

    t: float  # sim time, s
    p_W: np.ndarray  # (3,) m
    q_WB: np.ndarray  # (4,) [w, x, y, z]
    v_W: np.ndarray  # (3,) m/s
    omega_B: np.ndarray  # (3,) rad/s
    f_rotor: np.ndarray  # (4,) actual rotor thrusts, N
    u_rotor: np.ndarray  # (4,) held rotor commands, N
    payload_state: int  # PAYLOAD_NONE / PAYLOAD_FALLING / PAYLOAD_ATTACHED
    payload_p_W: np.ndarray  # (3,) payload position, NaN when none
    mass_kg: float  # current total mass
    seq: int = 0
    version: int = 1

    @classmethod
    def from_record(cls, truth: Any, seq: int = 0) -> TruthMsg:
        """From a record with the same field names (``sitl.sim.Truth``; state as a name)."""
        state = truth.payload_state
        if isinstance(state, str):
            state = PAYLOAD_STATES[state]
        return cls(truth.t, truth.p_W, truth.q_WB, truth.v_W, truth.omega_B, truth.f_rotor,
                   truth.u_rotor, state, truth.payload_p_W, truth.mass_kg, seq)

    @property
    def payload_state_name(self) -> str:
        return PAYLOAD_STATE_NAMES[self.payload_state]


_CS_FIELDS = ("t", "u_rotor_N", "p_ref_W", "v_ref_W", "T_d_N", "omega_d_B", "T_a_N", "tau_a_B",
              "k_t", "gamma", "e_v_W", "e_omega_B", "saturated", "wrench_unallocated",
              "nmpc_ran", "nmpc_solve_s", "nmpc_status", "x_pred")


@dataclass(frozen=True, slots=True)
class ControlStatusMsg:
    """Controller internals, one per inner sample (``quad/<id>/control/status``).

    The fields of ``flightstack.control.base.ControlStatus``, plus the
    controller name. ``x_pred`` is ``None`` or an (N+1, 13) array; the wire
    carries its row count (0 for None).
    """

    TYPE_ID: ClassVar[int] = 2
    VERSION: ClassVar[int] = 1

    t: float
    u_rotor_N: np.ndarray  # (4,)
    p_ref_W: np.ndarray  # (3,)
    v_ref_W: np.ndarray  # (3,)
    T_d_N: float
    omega_d_B: np.ndarray  # (3,)
    T_a_N: float
    tau_a_B: np.ndarray  # (3,)
    k_t: float
    gamma: np.ndarray  # (8,)
    e_v_W: np.ndarray  # (3,)
    e_omega_B: np.ndarray  # (3,)
    saturated: np.ndarray  # (4,) bool
    wrench_unallocated: np.ndarray  # (4,)
    nmpc_ran: bool
    nmpc_solve_s: float
    nmpc_status: int  # int32
    x_pred: np.ndarray | None  # (N+1, 13) or None
    controller: str  # controller name (registry key), UTF-8, <= 255 bytes
    seq: int = 0
    version: int = 1

    @classmethod
    def from_record(cls, status: Any, controller: str, seq: int = 0) -> ControlStatusMsg:
        """From a ``ControlStatus`` (or any record with its field names)."""
        return cls(*(getattr(status, f) for f in _CS_FIELDS), controller, seq)

    @property
    def x_pred_rows(self) -> int:
        return 0 if self.x_pred is None else int(np.shape(self.x_pred)[0])


@dataclass(frozen=True, slots=True)
class PayloadRequest:
    """Drop a payload onto the vehicle (query on ``quad/<id>/sim/payload``)."""

    TYPE_ID: ClassVar[int] = 3
    VERSION: ClassVar[int] = 1

    mass_kg: float
    height_m: float  # drop height above the impact point
    point_B: np.ndarray  # (2,) impact point (x, y) in the body frame, m
    impact_time_s: float = math.nan  # sim time of impact; NaN = as soon as possible
    seq: int = 0
    version: int = 1


@dataclass(frozen=True, slots=True)
class PayloadReply:
    TYPE_ID: ClassVar[int] = 4
    VERSION: ClassVar[int] = 1

    ok: bool
    error: str  # empty when ok
    impact_time_s: float
    impact_speed_m_s: float
    impulse_Ns: float
    dv_W: np.ndarray  # (3,) velocity jump, m/s
    domega_B: np.ndarray  # (3,) body-rate jump, rad/s
    seq: int = 0
    version: int = 1


@dataclass(frozen=True, slots=True)
class ResetRequest:
    """Reset the simulation (query on ``quad/<id>/sim/reset``)."""

    TYPE_ID: ClassVar[int] = 5
    VERSION: ClassVar[int] = 1

    scenario: str = ""  # scenario name; "" = keep the current one
    seed: int = -1  # RNG seed; -1 = keep the current one (int64)
    seq: int = 0
    version: int = 1


@dataclass(frozen=True, slots=True)
class ResetReply:
    TYPE_ID: ClassVar[int] = 6
    VERSION: ClassVar[int] = 1

    ok: bool
    error: str
    t: float  # sim time after the reset, s
    seq: int = 0
    version: int = 1


Message = TruthMsg | ControlStatusMsg | PayloadRequest | PayloadReply | ResetRequest | ResetReply
MESSAGE_TYPES: tuple[type, ...] = (TruthMsg, ControlStatusMsg, PayloadRequest, PayloadReply,
                                   ResetRequest, ResetReply)

# --- helpers ------------------------------------------------------------------------------


def _vec(x, n: int, name: str) -> np.ndarray:
    """A vector field as an (n,) float array (the slow path of the encoders)."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EncodeError(f"{name}: not a float vector: {exc}") from None
    if a.shape != (n,):
        raise EncodeError(f"{name}: expected shape ({n},), got {a.shape}")
    return a


def _arrays(m, spec: tuple[tuple[str, int], ...], shapes: tuple) -> tuple:
    """The array fields of ``m`` named in ``spec``; fast when they already have their shapes."""
    arrs = tuple([getattr(m, name) for name, _ in spec])
    try:
        if tuple([a.shape for a in arrs]) == shapes:
            return arrs
    except AttributeError:
        pass
    return tuple(_vec(a, n, f"{type(m).__name__}.{name}")
                 for a, (name, n) in zip(arrs, spec, strict=True))


def _shapes(spec: tuple[tuple[str, int], ...]) -> tuple:
    return tuple((n,) for _, n in spec)


def _check_version(m) -> None:
    if m.version != m.VERSION:
        raise EncodeError(f"{type(m).__name__}: this build writes version {m.VERSION}, "
                          f"the message says {m.version}")


def _s(text: str, max_bytes: int, name: str) -> bytes:
    if not isinstance(text, str):
        raise EncodeError(f"{name}: expected a str, got {type(text).__name__}")
    b = text.encode("utf-8")
    if len(b) > max_bytes:
        raise EncodeError(f"{name}: {len(b)} bytes of UTF-8, at most {max_bytes}")
    return b


def _bool(b: int, name: str) -> bool:
    if b > 1:
        raise DecodeError(f"{name}: flag byte {b} is not 0 or 1")
    return b == 1


def _size(name: str, got: int, want: int) -> None:
    if got != want:
        raise DecodeError(f"{name}: expected {want} bytes, got {got}")


def _text(buf: bytes, name: str) -> str:
    try:
        return buf.decode("utf-8")
    except UnicodeDecodeError:
        raise DecodeError(f"{name}: not UTF-8") from None


def _packer(fmt: str) -> struct.Struct:
    """Header and body in one Struct: ``<2sBBQ`` + ``fmt``."""
    return struct.Struct("<2sBBQ" + fmt)


# --- TruthMsg -----------------------------------------------------------------------------

_TRUTH_ARRAYS = (("p_W", 3), ("q_WB", 4), ("v_W", 3), ("omega_B", 3), ("f_rotor", 4),
                 ("u_rotor", 4), ("payload_p_W", 3))
_TRUTH_SHAPES = _shapes(_TRUTH_ARRAYS)
_TRUTH = _packer("26dB")  # t, the arrays above, mass_kg; payload_state


def _enc_truth(m: TruthMsg) -> bytes:
    _check_version(m)
    if m.payload_state not in PAYLOAD_STATE_NAMES:
        raise EncodeError(f"TruthMsg.payload_state must be 0, 1 or 2, got {m.payload_state!r}")
    p, q, v, w, f, u, pp = m.p_W, m.q_WB, m.v_W, m.omega_B, m.f_rotor, m.u_rotor, m.payload_p_W
    try:  # fast path: arrays of the right shapes
        ok = (p.shape, q.shape, v.shape, w.shape, f.shape, u.shape, pp.shape) == _TRUTH_SHAPES
    except AttributeError:
        ok = False
    if not ok:
        p, q, v, w, f, u, pp = _arrays(m, _TRUTH_ARRAYS, _TRUTH_SHAPES)
    try:
        return _TRUTH.pack(
            MAGIC, m.TYPE_ID, m.VERSION, m.seq, m.t, *p.tolist(), *q.tolist(), *v.tolist(),
            *w.tolist(), *f.tolist(), *u.tolist(), *pp.tolist(), m.mass_kg, m.payload_state,
        )
    except struct.error as exc:
        raise EncodeError(f"TruthMsg: {exc}") from None


def encode_truth_state(seq: int, t: float, x17: list, u4: list, payload_state: int,
                       payload_p3: list, mass_kg: float) -> bytes:
    """The bytes of a TruthMsg from the simulator's state as floats: x17 = [p_W, q_WB,
    v_W, omega_B, f_rotor] (the physics state vector), u4 = u_rotor (the simulator's
    500 Hz path, without arrays or a message object)."""
    if payload_state not in PAYLOAD_STATE_NAMES:
        raise EncodeError(f"TruthMsg.payload_state must be 0, 1 or 2, got {payload_state!r}")
    if len(x17) != 17 or len(u4) != 4 or len(payload_p3) != 3:
        raise EncodeError("TruthMsg: expected 17 state, 4 command and 3 payload values")
    try:
        return _TRUTH.pack(MAGIC, TruthMsg.TYPE_ID, TruthMsg.VERSION, seq, t, *x17, *u4,
                           *payload_p3, mass_kg, payload_state)
    except struct.error as exc:
        raise EncodeError(f"TruthMsg: {exc}") from None


def _dec_truth(buf: bytes, seq: int, version: int) -> TruthMsg:
    _size("TruthMsg", len(buf), _TRUTH.size)
    a = np.frombuffer(buf, "<f8", 26, HEADER_SIZE).copy()
    state = buf[-1]
    if state > 2:
        raise DecodeError(f"TruthMsg.payload_state {state} is not 0, 1 or 2")
    return TruthMsg(float(a[0]), a[1:4], a[4:8], a[8:11], a[11:14], a[14:18], a[18:22], state,
                    a[22:25], float(a[25]), seq, version)


# --- ControlStatusMsg ---------------------------------------------------------------------

_CS_ARRAYS = (("u_rotor_N", 4), ("p_ref_W", 3), ("v_ref_W", 3), ("omega_d_B", 3),
              ("tau_a_B", 3), ("gamma", 8), ("e_v_W", 3), ("e_omega_B", 3),
              ("wrench_unallocated", 4))
_CS_SHAPES = _shapes(_CS_ARRAYS)
_CS_FLOATS = 39
# t u p_ref v_ref T_d omega_d T_a tau_a k_t gamma e_v e_omega wrench solve_s (39 doubles),
# saturated bitmask, nmpc_ran, nmpc_status, x_pred rows, controller name length
_CS = _packer(f"{_CS_FLOATS}dBBiHB")
_CS_FIXED = _CS.size
_SAT = tuple(np.array([k & 1, k & 2, k & 4, k & 8], dtype=bool) for k in range(16))


def _enc_cs(m: ControlStatusMsg) -> bytes:
    _check_version(m)
    return _pack_cs(m, m.controller, m.seq, m.x_pred)


def encode_status_record(record: Any, controller: str, seq: int = 0,
                         with_prediction: bool = True) -> bytes:
    """The bytes of ``ControlStatusMsg.from_record(record, controller, seq)`` (without
    x_pred unless ``with_prediction``), packed straight from the record: the flight
    stack's 500 Hz path, without building the message."""
    return _pack_cs(record, controller, seq, record.x_pred if with_prediction else None)


def encode_status_values(seq: int, controller: str, t: float, floats: list,
                         saturated_mask: int, nmpc_ran: bool, nmpc_status: int,
                         x_pred=None) -> bytes:
    """ControlStatusMsg bytes from its 38 float values after ``t``, in the wire order:
    u_rotor_N (4), p_ref_W (3), v_ref_W (3), T_d_N, omega_d_B (3), T_a_N, tau_a_B (3),
    k_t, gamma (8), e_v_W (3), e_omega_B (3), wrench_unallocated (4), nmpc_solve_s;
    the saturated flags as a bit mask (rotor i: bit i). The flight stack's 500 Hz
    path packs its floats with it, without the record or the message."""
    if len(floats) != _CS_FLOATS - 1:
        raise EncodeError(f"ControlStatusMsg: expected {_CS_FLOATS - 1} values, "
                          f"got {len(floats)}")
    if not 0 <= saturated_mask < 16:
        raise EncodeError(f"ControlStatusMsg.saturated: bad mask {saturated_mask!r}")
    return _pack_cs_values(seq, controller, t, floats, saturated_mask, nmpc_ran, nmpc_status,
                           x_pred)


def _pack_cs_values(seq, controller, t, floats, mask, nmpc_ran, nmpc_status, x) -> bytes:
    if x is None:
        rows, xp = 0, b""
    else:
        if type(x) is not np.ndarray or x.dtype != np.float64:
            x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != X_PRED_COLS or not 0 < x.shape[0] <= MAX_X_PRED_ROWS:
            raise EncodeError(f"ControlStatusMsg.x_pred: expected (N+1, {X_PRED_COLS}) with "
                              f"1..{MAX_X_PRED_ROWS} rows, got {x.shape}")
        rows, xp = x.shape[0], x.tobytes()  # C order, native little-endian float64
    name = _s(controller, 255, "ControlStatusMsg.controller")
    try:
        fixed = _CS.pack(MAGIC, ControlStatusMsg.TYPE_ID, ControlStatusMsg.VERSION, seq, t,
                         *floats, mask, 1 if nmpc_ran else 0, nmpc_status, rows, len(name))
    except struct.error as exc:
        raise EncodeError(f"ControlStatusMsg: {exc}") from None
    return b"".join((fixed, xp, name))


def _pack_cs(m: Any, controller: str, seq: int, x) -> bytes:
    s = m.saturated
    try:
        if len(s) != 4:
            raise TypeError
        mask = (1 if s[0] else 0) | (2 if s[1] else 0) | (4 if s[2] else 0) | (8 if s[3] else 0)
    except TypeError:
        raise EncodeError(f"ControlStatusMsg.saturated: expected 4 flags, got {s!r}") from None
    u, pr, vr, wd, ta = m.u_rotor_N, m.p_ref_W, m.v_ref_W, m.omega_d_B, m.tau_a_B
    g, ev, ew, wu = m.gamma, m.e_v_W, m.e_omega_B, m.wrench_unallocated
    try:  # fast path: arrays of the right shapes
        ok = (u.shape, pr.shape, vr.shape, wd.shape, ta.shape, g.shape, ev.shape, ew.shape,
              wu.shape) == _CS_SHAPES
    except AttributeError:
        ok = False
    if not ok:
        u, pr, vr, wd, ta, g, ev, ew, wu = _arrays(m, _CS_ARRAYS, _CS_SHAPES)
    floats = [*u.tolist(), *pr.tolist(), *vr.tolist(), m.T_d_N, *wd.tolist(), m.T_a_N,
              *ta.tolist(), m.k_t, *g.tolist(), *ev.tolist(), *ew.tolist(), *wu.tolist(),
              m.nmpc_solve_s]
    return _pack_cs_values(seq, controller, m.t, floats, mask, m.nmpc_ran, m.nmpc_status, x)


def _dec_cs(buf: bytes, seq: int, version: int) -> ControlStatusMsg:
    if len(buf) < _CS_FIXED:
        raise DecodeError(f"ControlStatusMsg: {len(buf)} bytes, the fixed part needs {_CS_FIXED}")
    mask, ran, status, rows, nlen = _CS.unpack_from(buf)[4 + _CS_FLOATS:]
    if rows > MAX_X_PRED_ROWS:
        raise DecodeError(f"ControlStatusMsg: {rows} x_pred rows (at most {MAX_X_PRED_ROWS})")
    if mask > 15:
        raise DecodeError(f"ControlStatusMsg: saturation mask {mask} has more than 4 bits")
    nx = rows * X_PRED_COLS
    _size("ControlStatusMsg", len(buf), _CS_FIXED + 8 * nx + nlen)
    a = np.frombuffer(buf, "<f8", _CS_FLOATS, HEADER_SIZE).copy()
    x_pred = None
    if rows:
        x_pred = np.frombuffer(buf, "<f8", nx, _CS_FIXED).reshape(rows, X_PRED_COLS).copy()
    name = _text(buf[_CS_FIXED + 8 * nx:], "ControlStatusMsg.controller")
    return ControlStatusMsg(
        float(a[0]), a[1:5], a[5:8], a[8:11], float(a[11]), a[12:15], float(a[15]), a[16:19],
        float(a[19]), a[20:28], a[28:31], a[31:34], _SAT[mask].copy(), a[34:38],
        _bool(ran, "nmpc_ran"), float(a[38]), status, x_pred, name, seq, version,
    )


# --- PayloadRequest / PayloadReply --------------------------------------------------------

_PREQ = _packer("5d")
_PREP = _packer("B9dH")


def _enc_preq(m: PayloadRequest) -> bytes:
    _check_version(m)
    (pt,) = _arrays(m, (("point_B", 2),), ((2,),))
    try:
        return _PREQ.pack(MAGIC, m.TYPE_ID, m.VERSION, m.seq, m.mass_kg, m.height_m, *pt.tolist(),
                          m.impact_time_s)
    except struct.error as exc:
        raise EncodeError(f"PayloadRequest: {exc}") from None


def _dec_preq(buf: bytes, seq: int, version: int) -> PayloadRequest:
    _size("PayloadRequest", len(buf), _PREQ.size)
    a = _PREQ.unpack(buf)[4:]
    return PayloadRequest(a[0], a[1], np.array(a[2:4]), a[4], seq, version)


def _enc_prep(m: PayloadReply) -> bytes:
    _check_version(m)
    err = _s(m.error, 65535, "PayloadReply.error")
    dv, dw = _arrays(m, (("dv_W", 3), ("domega_B", 3)), ((3,), (3,)))
    try:
        return _PREP.pack(MAGIC, m.TYPE_ID, m.VERSION, m.seq, 1 if m.ok else 0, m.impact_time_s,
                          m.impact_speed_m_s, m.impulse_Ns, *dv.tolist(), *dw.tolist(),
                          len(err)) + err
    except struct.error as exc:
        raise EncodeError(f"PayloadReply: {exc}") from None


def _dec_prep(buf: bytes, seq: int, version: int) -> PayloadReply:
    if len(buf) < _PREP.size:
        raise DecodeError(f"PayloadReply: {len(buf)} bytes is too short")
    a = _PREP.unpack_from(buf)[4:]
    _size("PayloadReply", len(buf), _PREP.size + a[10])
    return PayloadReply(_bool(a[0], "ok"), _text(buf[_PREP.size:], "PayloadReply.error"),
                        a[1], a[2], a[3], np.array(a[4:7]), np.array(a[7:10]), seq, version)


# --- ResetRequest / ResetReply ------------------------------------------------------------

_RREQ = _packer("qB")
_RREP = _packer("BdH")


def _enc_rreq(m: ResetRequest) -> bytes:
    _check_version(m)
    name = _s(m.scenario, 255, "ResetRequest.scenario")
    try:
        return _RREQ.pack(MAGIC, m.TYPE_ID, m.VERSION, m.seq, m.seed, len(name)) + name
    except struct.error as exc:
        raise EncodeError(f"ResetRequest: {exc}") from None


def _dec_rreq(buf: bytes, seq: int, version: int) -> ResetRequest:
    if len(buf) < _RREQ.size:
        raise DecodeError(f"ResetRequest: {len(buf)} bytes is too short")
    seed, n = _RREQ.unpack_from(buf)[4:]
    _size("ResetRequest", len(buf), _RREQ.size + n)
    return ResetRequest(_text(buf[_RREQ.size:], "ResetRequest.scenario"), seed, seq, version)


def _enc_rrep(m: ResetReply) -> bytes:
    _check_version(m)
    err = _s(m.error, 65535, "ResetReply.error")
    try:
        return _RREP.pack(MAGIC, m.TYPE_ID, m.VERSION, m.seq, 1 if m.ok else 0, m.t, len(err)) + err
    except struct.error as exc:
        raise EncodeError(f"ResetReply: {exc}") from None


def _dec_rrep(buf: bytes, seq: int, version: int) -> ResetReply:
    if len(buf) < _RREP.size:
        raise DecodeError(f"ResetReply: {len(buf)} bytes is too short")
    ok, t, n = _RREP.unpack_from(buf)[4:]
    _size("ResetReply", len(buf), _RREP.size + n)
    return ResetReply(_bool(ok, "ok"), _text(buf[_RREP.size:], "ResetReply.error"), t, seq,
                      version)


# --- dispatch -----------------------------------------------------------------------------

_ENCODERS = {TruthMsg: _enc_truth, ControlStatusMsg: _enc_cs, PayloadRequest: _enc_preq,
             PayloadReply: _enc_prep, ResetRequest: _enc_rreq, ResetReply: _enc_rrep}
_DECODERS = {cls.TYPE_ID: (cls, dec) for cls, dec in (
    (TruthMsg, _dec_truth), (ControlStatusMsg, _dec_cs), (PayloadRequest, _dec_preq),
    (PayloadReply, _dec_prep), (ResetRequest, _dec_rreq), (ResetReply, _dec_rrep))}


def encode(msg: Message) -> bytes:
    """Bytes of ``msg`` (raises :class:`EncodeError` for an invalid message)."""
    enc = _ENCODERS.get(type(msg))
    if enc is None:
        raise EncodeError(f"not a protocols message: {type(msg).__name__}")
    return enc(msg)


def _as_bytes(data) -> bytes:
    if isinstance(data, bytes):
        return data
    if isinstance(data, (bytearray, memoryview)):
        return bytes(data)
    to_bytes = getattr(data, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None and not isinstance(data, int):
        out = to_bytes()
        if isinstance(out, bytes):
            return out
    raise DecodeError(f"expected bytes, got {type(data).__name__}")


BATCH_TYPE_ID = 100  # the batch envelope (not a message type itself)
BATCH_VERSION = 1
MAX_BATCH = 1000  # messages in one batch
_BATCH_COUNT = struct.Struct("<H")
_BATCH_LEN = struct.Struct("<I")


def encode_batch(items: list[bytes], first_seq: int = 0) -> bytes:
    """One payload carrying the encoded messages ``items`` (1..MAX_BATCH of them)."""
    if not 0 < len(items) <= MAX_BATCH:
        raise EncodeError(f"a batch holds 1..{MAX_BATCH} messages, got {len(items)}")
    parts = [_HDR.pack(MAGIC, BATCH_TYPE_ID, BATCH_VERSION, first_seq),
             _BATCH_COUNT.pack(len(items))]
    for b in items:
        parts.append(_BATCH_LEN.pack(len(b)))
        parts.append(b)
    return b"".join(parts)


def decode_all(data, expected: type | None = None) -> list[Message]:
    """The messages of a payload: one message, or every message of a batch
    (:func:`encode_batch`). :class:`DecodeError` if any part is invalid."""
    buf = _as_bytes(data)
    if len(buf) < HEADER_SIZE or buf[2] != BATCH_TYPE_ID or buf[:2] != MAGIC:
        return [decode(buf, expected)]
    if buf[3] != BATCH_VERSION:
        raise DecodeError(f"batch version {buf[3]} on the wire; this build reads "
                          f"version {BATCH_VERSION} only")
    pos = HEADER_SIZE + _BATCH_COUNT.size
    if len(buf) < pos:
        raise DecodeError("truncated batch header")
    (count,) = _BATCH_COUNT.unpack_from(buf, HEADER_SIZE)
    if not 0 < count <= MAX_BATCH:
        raise DecodeError(f"batch of {count} messages (1..{MAX_BATCH} allowed)")
    out = []
    for _ in range(count):
        if len(buf) < pos + _BATCH_LEN.size:
            raise DecodeError("truncated batch")
        (n,) = _BATCH_LEN.unpack_from(buf, pos)
        pos += _BATCH_LEN.size
        if len(buf) < pos + n:
            raise DecodeError("truncated batch")
        out.append(decode(buf[pos:pos + n], expected))
        pos += n
    if pos != len(buf):
        raise DecodeError(f"{len(buf) - pos} bytes after the batch's last message")
    return out


def decode(data, expected: type | None = None) -> Message:
    """Message from bytes (or a ``zenoh.ZBytes``); :class:`DecodeError` for anything invalid.

    With ``expected``, a message of another type is a DecodeError too.
    """
    try:
        buf = _as_bytes(data)
        if len(buf) < HEADER_SIZE:
            raise DecodeError(f"truncated: {len(buf)} bytes, the header alone is {HEADER_SIZE}")
        magic, tid, version, seq = _HDR.unpack_from(buf)
        if magic != MAGIC:
            raise DecodeError(f"not a protocols message (magic {magic!r}, want {MAGIC!r})")
        entry = _DECODERS.get(tid)
        if entry is None:
            raise DecodeError(f"unknown message type id {tid}")
        cls, dec = entry
        if expected is not None and cls is not expected:
            raise DecodeError(f"expected {expected.__name__}, got {cls.__name__}")
        if version != cls.VERSION:
            raise DecodeError(f"{cls.__name__} version {version} on the wire; this build "
                              f"reads version {cls.VERSION} only")
        return dec(buf, seq, version)
    except DecodeError:
        raise
    except Exception as exc:  # noqa: BLE001 - the contract: DecodeError and nothing else
        raise DecodeError(f"undecodable message: {type(exc).__name__}: {exc}") from exc
