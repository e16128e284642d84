"""Typed zenoh messages and their one codec (little-endian ``struct``).

Every message is a frozen dataclass with numpy float64 arrays, a ``seq``
(sequence number, set by the publisher, uint64) and a ``version`` (the
layout version of its type). :func:`encode` turns any of them into bytes,
:func:`decode` turns bytes back into the right type. The codecs are written
by hand, but ControlStatusMsg's: it and its codec are generated from the status
record's table, ``protocols.status.CONTROL_STATUS`` (:class:`RecordCodec`), which
is also where its layout is described.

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
from dataclasses import dataclass, make_dataclass
from typing import Any, ClassVar

import numpy as np

from protocols.status import STATUS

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


# ControlStatusMsg (type id 2): generated from protocols.status.CONTROL_STATUS with its
# codec, below (RecordCodec).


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


# --- ControlStatusMsg: a record table's message and codec, generated -----------------------


class RecordCodec:
    """The message and the codec of a record table (:class:`protocols.status.RecordSpec`).

    ``message``: a frozen dataclass with the table's fields in table order, then the
    text field (``controller``, UTF-8, at most 255 bytes), ``seq`` and ``version``.
    :meth:`pack` packs any object with the table's attribute names (the record, its
    view, the message; vectors as arrays, lists or tuples); :meth:`decode_body` reads
    the message back. Both are generated from the table at import as straight-line
    code (one ``struct`` call, no loop over the fields): the layout is the one
    protocols/status.py describes, and the checks are those of the hand-written
    codecs (shapes on encoding, lengths, flags and row counts on decoding).
    """

    def __init__(self, spec, type_id: int, name: str, text: str = "controller",
                 max_text: int = 255):
        self.spec = spec
        self.type_id = type_id
        self.version = spec.version
        self.name = name
        self.text = text
        fields = spec.fields
        self.floats = [f for f in fields if f.dtype == "f64" and not f.rows]
        self.small = [f for f in fields if f.dtype != "f64" and not f.rows]
        self.rows = [f for f in fields if f.rows]
        self.n_floats = sum(f.width for f in self.floats)
        small = "".join("i" if f.dtype == "i32" else "B" for f in self.small)
        self.struct = _packer(f"{self.n_floats}d{small}{'H' * len(self.rows)}B")
        self.fixed_size = self.struct.size
        self.message = self._make_message(max_text)
        ns = {"np": np, "struct": struct, "MAGIC": MAGIC, "HEADER_SIZE": HEADER_SIZE,
              "EncodeError": EncodeError, "DecodeError": DecodeError, "_vec": _vec, "_s": _s,
              "_bool": _bool, "_size": _size, "_text": _text, "_S": self.struct,
              "_Msg": self.message, "_rows": _rows, "_TID": type_id, "_VER": spec.version,
              "_FIXED": self.fixed_size}
        for f in self.small:
            if f.dtype == "bool" and f.shape:
                n = f.width
                ns[f"_FLAGS_{f.name}"] = tuple(
                    np.array([k >> i & 1 for i in range(n)], dtype=bool) for k in range(2**n))
        self.source = self._pack_source(max_text) + "\n" + self._decode_source()
        exec(self.source, ns)  # noqa: S102 - generated from the checked table alone
        self.pack = ns["pack"]
        self.decode_body = ns["decode_body"]

    def _make_message(self, max_text: int) -> type:
        spec, text = self.spec, self.text

        def from_record(cls, record: Any, controller: str, seq: int = 0):
            """From a record (or any object with the table's field names)."""
            return cls(*[getattr(record, n) for n in spec.names], controller, seq)

        ns: dict[str, Any] = {"TYPE_ID": self.type_id, "VERSION": spec.version,
                              "from_record": classmethod(from_record)}
        for f in self.rows:
            ns[f"{f.name}_rows"] = property(
                lambda self, n=f.name: 0 if getattr(self, n) is None
                else int(np.shape(getattr(self, n))[0]),
                doc=f"Rows of {f.name} (0 for None).")
        cls = make_dataclass(
            self.name, [(f.name, f.annotation) for f in spec.fields]
            + [(text, "str"), ("seq", "int", 0), ("version", "int", spec.version)],
            namespace=ns, frozen=True, slots=True)
        cls.__module__ = __name__
        cls.__doc__ = (f"The {spec.name} record on zenoh (type id {self.type_id}, layout "
                       f"version {spec.version}), then the {text} name (UTF-8, at most "
                       f"{max_text} bytes), seq and version.\n\n"
                       + "\n".join(f"- {f.describe()}" for f in spec.fields) + "\n")
        return cls

    def _pack_source(self, max_text: int) -> str:
        name = self.name
        L = ["def pack(m, text, seq, with_rows):"]
        args = []
        for f in self.floats:
            if not f.shape:
                args.append(f"m.{f.name}")
                continue
            v, n, label = f"v_{f.name}", f.width, f"{name}.{f.name}"
            L += [f"    {v} = m.{f.name}",
                  f"    if type({v}) is np.ndarray and {v}.shape == ({n},):",
                  f"        {v} = {v}.tolist()",
                  f"    elif (type({v}) is not list and type({v}) is not tuple) "
                  f"or len({v}) != {n}:",
                  f"        {v} = _vec({v}, {n}, {label!r}).tolist()"]
            args.append(f"*{v}")
        for f in self.small:
            if f.dtype == "bool" and f.shape:
                v, n = f"s_{f.name}", f.width
                bits = " | ".join(f"({1 << i} if {v}[{i}] else 0)" for i in range(n))
                L += [f"    {v} = m.{f.name}",
                      "    try:",
                      f"        if len({v}) != {n}:",
                      "            raise TypeError",
                      f"        b_{f.name} = {bits}",
                      "    except TypeError:",
                      f"        raise EncodeError(f{f'{name}.{f.name}: expected {n} flags, got '!r}"
                      f" f'{{{v}!r}}') from None"]
                args.append(f"b_{f.name}")
            elif f.dtype == "bool":
                args.append(f"1 if m.{f.name} else 0")
            else:
                args.append(f"m.{f.name}")
        tail = []
        for f in self.rows:
            L += [f"    x_{f.name} = m.{f.name} if with_rows else None",
                  f"    if x_{f.name} is None:",
                  f"        n_{f.name}, d_{f.name} = 0, b''",
                  "    else:",
                  f"        n_{f.name}, d_{f.name} = _rows(x_{f.name}, {f.width}, "
                  f"{name + '.' + f.name!r})"]
            args.append(f"n_{f.name}")
            tail.append(f"d_{f.name}")
        L += [f"    t_ = _s(text, {max_text}, {name + '.' + self.text!r})",
              "    try:",
              f"        fixed = _S.pack(MAGIC, _TID, _VER, seq, {', '.join(args)}, len(t_))",
              "    except struct.error as exc:",
              f"        raise EncodeError(f{name + ': '!r} f'{{exc}}') from None",
              f"    return b''.join((fixed, {''.join(t + ', ' for t in tail)}t_))"]
        return "\n".join(L) + "\n"

    def _decode_source(self) -> str:
        name = self.name
        small = [f"o_{f.name}" for f in self.small] + [f"r_{f.name}" for f in self.rows]
        L = ["def decode_body(buf, seq, version):",
             "    if len(buf) < _FIXED:",
             f"        raise DecodeError(f'{name}: {{len(buf)}} bytes, the fixed part needs "
             f"{{_FIXED}}')",
             f"    {''.join(s + ', ' for s in small)}tlen = "
             f"_S.unpack_from(buf)[4 + {self.n_floats}:]"]
        for f in self.rows:
            L += [f"    if r_{f.name} > {MAX_X_PRED_ROWS}:",
                  f"        raise DecodeError(f'{name}: {{r_{f.name}}} {f.name} rows "
                  f"(at most {MAX_X_PRED_ROWS})')"]
        for f in self.small:
            if f.dtype == "bool" and f.shape:
                L += [f"    if o_{f.name} > {2 ** f.width - 1}:",
                      f"        raise DecodeError(f'{name}.{f.name}: mask {{o_{f.name}}} has "
                      f"more than {f.width} bits')"]
        size = "_FIXED"
        for f in self.rows:
            L.append(f"    k_{f.name} = r_{f.name} * {f.width}")
            size += f" + 8 * k_{f.name}"
        L += [f"    _size({name!r}, len(buf), {size} + tlen)",
              f"    a = np.frombuffer(buf, '<f8', {self.n_floats}, HEADER_SIZE).copy()",
              "    pos = _FIXED"]
        for f in self.rows:
            L += [f"    x_{f.name} = None",
                  f"    if r_{f.name}:",
                  f"        x_{f.name} = np.frombuffer(buf, '<f8', k_{f.name}, pos)"
                  f".reshape(r_{f.name}, {f.width}).copy()",
                  f"    pos += 8 * k_{f.name}"]
        L.append(f"    text = _text(buf[pos:], {name + '.' + self.text!r})")
        vals, i = {}, 0
        for f in self.floats:
            vals[f.name] = f"float(a[{i}])" if not f.shape else f"a[{i}:{i + f.width}]"
            i += f.width
        for f in self.small:
            if f.dtype == "bool" and f.shape:
                vals[f.name] = f"_FLAGS_{f.name}[o_{f.name}].copy()"
            elif f.dtype == "bool":
                vals[f.name] = f"_bool(o_{f.name}, {f.name!r})"
            else:
                vals[f.name] = f"o_{f.name}"
        for f in self.rows:
            vals[f.name] = f"x_{f.name}"
        L.append(f"    return _Msg({', '.join(vals[n] for n in self.spec.names)}, text, seq, "
                 "version)")
        return "\n".join(L) + "\n"

    def encode(self, msg) -> bytes:
        """Bytes of a message of this codec (EncodeError if invalid)."""
        _check_version(msg)
        return self.pack(msg, getattr(msg, self.text), msg.seq, True)

    def decode(self, data):
        """A message of this codec from its bytes (DecodeError for anything else)."""
        buf = _as_bytes(data)
        if len(buf) < HEADER_SIZE:
            raise DecodeError(f"truncated: {len(buf)} bytes, the header alone is {HEADER_SIZE}")
        magic, tid, version, seq = _HDR.unpack_from(buf)
        if magic != MAGIC or tid != self.type_id:
            raise DecodeError(f"not a {self.name} (magic {magic!r}, type id {tid})")
        if version != self.version:
            raise DecodeError(f"{self.name} version {version} on the wire; this build reads "
                              f"version {self.version} only")
        return self.decode_body(buf, seq, version)


def _rows(x, cols: int, name: str) -> tuple[int, bytes]:
    """(row count, bytes) of a row-array field: float64, C order, native little-endian."""
    if type(x) is not np.ndarray or x.dtype != np.float64:
        x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != cols or not 0 < x.shape[0] <= MAX_X_PRED_ROWS:
        raise EncodeError(f"{name}: expected (N+1, {cols}) with 1..{MAX_X_PRED_ROWS} rows, "
                          f"got {x.shape}")
    return x.shape[0], x.tobytes()


_STATUS = RecordCodec(STATUS, 2, "ControlStatusMsg")
ControlStatusMsg = _STATUS.message
_CS = _STATUS.struct
_CS_FIXED = _STATUS.fixed_size


def _enc_cs(m: ControlStatusMsg) -> bytes:
    _check_version(m)
    return _STATUS.pack(m, m.controller, m.seq, True)


def encode_status_record(record: Any, controller: str, seq: int = 0,
                         with_prediction: bool = True) -> bytes:
    """The bytes of ``ControlStatusMsg.from_record(record, controller, seq)`` (without
    x_pred unless ``with_prediction``), packed straight from ``record``: a
    ``ControlStatus``, its ``StatusView`` (the flight stack's 500 Hz path, the
    controller's floats and lists as they are) or anything with the table's field
    names, without building the message."""
    return _STATUS.pack(record, controller, seq, with_prediction)


_dec_cs = _STATUS.decode_body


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

Message = TruthMsg | ControlStatusMsg | PayloadRequest | PayloadReply | ResetRequest | ResetReply
MESSAGE_TYPES: tuple[type, ...] = (TruthMsg, ControlStatusMsg, PayloadRequest, PayloadReply,
                                   ResetRequest, ResetReply)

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
