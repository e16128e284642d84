"""The controller status record, declared once: :data:`CONTROL_STATUS`.

One record per inner sample holds every controller internal worth logging. Its
fields, their shapes, units and order are written in the table below and nowhere
else; the rest follows from it at import:

- :class:`ControlStatus`, the record a controller returns (a frozen dataclass);
- :class:`StatusView`, the same fields as the controller has them on its 500 Hz
  path (floats, lists or arrays, nothing converted), which the codec packs as it
  packs the record and which :meth:`StatusView.record` turns into the record;
- ``protocols.messages.ControlStatusMsg`` (the fields, then the controller name,
  ``seq`` and ``version``) and its codec, the wire layout below.

Adding a logged field is one line here (and bumping :data:`STATUS_VERSION`: the
wire layout changes) plus the controller that has the value; a controller without
it leaves the field at its "none" value. :class:`RecordSpec` builds all of it from
any table (tests/unit/test_status_record.py adds a field and follows it end to end).

A field is a float64 (``"f64"``), a flag (``"bool"``) or an int32 (``"i32"``); its
shape is ``()`` (a scalar), ``(n,)`` (a vector: a numpy array in the record) or
``(None, n)`` (an array of rows of n float64, any number of them, or None: the
NMPC's prediction). A controller that does not have a field sets it to its
:attr:`Field.none` value: NaN, an array of NaN, False, 0 or None; the record's
constructor takes every field by name and defaults each one to it.

Wire layout of the message body (``protocols.messages``; little-endian, after the
12-byte header): the float64 fields of fixed shape in table order (a vector as
its n values); then the other fixed fields in table order (a bool vector of at
most 8 as a uint8 bit mask, entry i is bit i; a bool as a uint8 0 or 1; an int32);
then a uint16 row count per row-array field; then the controller name's length
(uint8); then the rows of each row-array field (float64, row-major, in table
order); then the name (UTF-8). For the table below that is ``<39dBBiHB``, then
x_pred, then the name.

This module has no wire code (the controllers import it; the codec is
``protocols.messages``).
"""

from __future__ import annotations

import keyword
import math
from dataclasses import dataclass, field, make_dataclass
from typing import Any

import numpy as np

F64, BOOL, I32 = "f64", "bool", "i32"
_TYPES = {F64: "float", BOOL: "bool", I32: "int"}
MAX_FLAGS = 8  # entries of a bool vector (one byte on the wire)
#: Names a field cannot have: the view's own attributes, the message's extra fields.
RESERVED = frozenset({"record", "names", "controller", "seq", "version"})


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a record: its name, element type, shape, unit and meaning."""

    name: str
    dtype: str  # F64, BOOL or I32
    shape: tuple  # () scalar, (n,) vector, (None, n) rows of n float64 (or None)
    unit: str  # SI unit ("" for none, "1" for a ratio)
    doc: str

    @property
    def rows(self) -> bool:
        """A row array of any length (or None): the variable part of the wire."""
        return len(self.shape) == 2

    @property
    def width(self) -> int:
        """Entries of a scalar (1) or vector (n); columns of a row array."""
        return self.shape[-1] if self.shape else 1

    @property
    def none(self) -> Any:
        """The value of a field the controller does not have."""
        if self.rows:
            return None
        if self.dtype == F64:
            return math.nan if not self.shape else np.full(self.width, np.nan)
        if self.dtype == BOOL:
            return False if not self.shape else np.zeros(self.width, dtype=bool)
        return 0

    @property
    def annotation(self) -> str:
        """The field's type as the record declares it."""
        if self.rows:
            return "np.ndarray | None"
        return "np.ndarray" if self.shape else _TYPES[self.dtype]

    def describe(self) -> str:
        shape = "" if not self.shape else \
            f" ({'N' if self.rows else self.width}{f', {self.width}' if self.rows else ''})"
        unit = f", {self.unit}" if self.unit else ""
        return f"{self.name}: {_TYPES[self.dtype]}{shape}{unit}. {self.doc}"


#: The controller status record: the fields, their units and their order (which is
#: the wire order, see the module docstring). Bump STATUS_VERSION with any change.
CONTROL_STATUS: tuple[Field, ...] = (
    Field("t", F64, (), "s", "Sample time (the simulator clock)."),
    Field("u_rotor_N", F64, (4,), "N", "Rotor thrust commands sent."),
    Field("p_ref_W", F64, (3,), "m", "Reference position at t."),
    Field("v_ref_W", F64, (3,), "m/s", "Reference velocity at t."),
    Field("T_d_N", F64, (), "N", "Collective thrust from the outer loop."),
    Field("omega_d_B", F64, (3,), "rad/s", "Desired body rate from the outer loop."),
    Field("T_a_N", F64, (), "N", "Collective thrust after adaptation."),
    Field("tau_a_B", F64, (3,), "N m", "Torque command after adaptation."),
    Field("k_t", F64, (), "1", "Thrust MRAC gain (eq. 15)."),
    Field("gamma", F64, (8,), "kg m^2 (6), N m (2)",
          "Rate MRAC estimate [J11, J22, J33, J12, J23, J13, tau1, tau2] (eq. 19-20)."),
    Field("e_v_W", F64, (3,), "m/s", "Thrust MRAC error v - v_m."),
    Field("e_omega_B", F64, (3,), "rad/s", "Rate MRAC error omega - omega_m."),
    Field("saturated", BOOL, (4,), "", "Rotor at a bound (within allocation.SAT_TOL_N)."),
    Field("wrench_unallocated", F64, (4,), "N, N m", "[T, tau_B] requested minus achieved."),
    Field("nmpc_ran", BOOL, (), "", "Did the outer loop run at this sample."),
    Field("nmpc_solve_s", F64, (), "s",
          "Wall time of the last outer-loop solve (instrumentation only)."),
    Field("nmpc_status", I32, (), "", "0 ok; the controller's own failure codes otherwise."),
    Field("x_pred", F64, (None, 13), "SI",
          "Last NMPC prediction [p_W, q_WB, v_W, omega_B] at its N+1 nodes, or None."),
)
STATUS_VERSION = 1  # the wire layout version of CONTROL_STATUS


def _check(fields: tuple[Field, ...]) -> None:
    names = [f.name for f in fields]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate field names in {names}")
    for f in fields:
        if (not f.name.isidentifier() or keyword.iskeyword(f.name) or f.name.startswith("_")
                or f.name in RESERVED):
            raise ValueError(f"{f.name!r}: not a field name")
        if f.dtype not in _TYPES:
            raise ValueError(f"{f.name}: dtype {f.dtype!r}, not one of {sorted(_TYPES)}")
        s = f.shape
        ok = (s == () or (len(s) == 1 and isinstance(s[0], int) and s[0] > 0)
              or (len(s) == 2 and s[0] is None and isinstance(s[1], int) and s[1] > 0))
        if not ok:
            raise ValueError(f"{f.name}: shape {s!r}, not (), (n,) or (None, n)")
        if f.rows and f.dtype != F64:
            raise ValueError(f"{f.name}: a row array is float64")
        if f.dtype == I32 and s:
            raise ValueError(f"{f.name}: an int32 is a scalar")
        if f.dtype == BOOL and f.width > MAX_FLAGS:
            raise ValueError(f"{f.name}: at most {MAX_FLAGS} flags (one byte)")


def _none_factory(f: Field):
    v = f.none
    if isinstance(v, np.ndarray):
        return field(default_factory=v.copy)
    return field(default=v)


def _doc(title: str, fields: tuple[Field, ...]) -> str:
    return title + "\n\n" + "\n".join(f"- {f.describe()}" for f in fields) + "\n"


class RecordSpec:
    """A record's table and what follows from it: the record and its view.

    ``record``: a frozen, slotted dataclass whose constructor takes the fields by
    name, each defaulting to its :attr:`Field.none`. ``view``: a slotted class with
    the same attributes and constructor, which stores what it is given as it is (no
    arrays made, no copies: the controller's floats and lists) and whose
    ``record()`` makes the record (vectors as new float64 / bool arrays).
    """

    def __init__(self, name: str, fields: tuple[Field, ...], version: int,
                 doc: str = "", module: str = __name__):
        fields = tuple(fields)
        _check(fields)
        self.name = name
        self.fields = fields
        self.version = version
        self.names = tuple(f.name for f in fields)
        self.record = self._make_record(doc or f"The {name} record.", module)
        self.view = self._make_view(module)

    def _make_record(self, doc: str, module: str) -> type:
        cls = make_dataclass(
            self.name, [(f.name, f.annotation, _none_factory(f)) for f in self.fields],
            frozen=True, slots=True, kw_only=True)
        cls.__module__ = module
        cls.__doc__ = _doc(doc, self.fields)
        return cls

    def _make_view(self, module: str) -> type:
        # Generated source, as dataclasses do: plain attribute stores, no per-field loop.
        ns: dict[str, Any] = {"np": np}
        params, body, conv = [], [], []
        for f in self.fields:
            dflt = f"_none_{f.name}"
            v = f.none
            ns[dflt] = tuple(v.tolist()) if isinstance(v, np.ndarray) else v  # immutable
            params.append(f"{f.name}={dflt}")
            body.append(f"    self.{f.name} = {f.name}")
            if f.rows:
                conv.append(f"{f.name}=None if self.{f.name} is None else "
                            f"np.array(self.{f.name}, dtype=float)")
            elif f.shape:
                dt = "bool" if f.dtype == BOOL else "float"
                conv.append(f"{f.name}=np.array(self.{f.name}, dtype={dt})")
            else:
                conv.append(f"{f.name}=self.{f.name}")
        src = (f"def __init__(self, *, {', '.join(params)}):\n" + "\n".join(body) + "\n"
               f"def record(self):\n    return _Record({', '.join(conv)})\n")
        ns["_Record"] = self.record
        exec(src, ns)  # noqa: S102 - source built above from checked identifiers only

        def __repr__(self) -> str:
            values = ", ".join(f"{n}={getattr(self, n)!r}" for n in self.names)
            return f"{type(self).__name__}({values})"

        record_fn = ns["record"]
        record_fn.__doc__ = f"The {self.name} of these values (vectors as new arrays)."
        cls = type(f"{self.name}View", (), {
            "__slots__": self.names, "__init__": ns["__init__"], "record": record_fn,
            "__repr__": __repr__, "names": self.names,
            "__doc__": _doc(f"A {self.name} as the controller has its values (no copies).",
                            self.fields),
        })
        cls.__module__ = module
        return cls


STATUS = RecordSpec("ControlStatus", CONTROL_STATUS, STATUS_VERSION, doc=(
    "Every controller internal worth logging, one record per inner sample.\n\n"
    "Fields a controller does not have are NaN (arrays of NaN), False, 0 or None."))
ControlStatus = STATUS.record
StatusView = STATUS.view
