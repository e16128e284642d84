"""Zenoh payload codecs: encode + decode time and size of TruthMsg and ControlStatusMsg.

python -m bench.codec [--number N] [--repeats R] --json PATH

Compares the codec ``protocols.messages`` uses (hand-written ``struct``
packing, arrays as float64) with two msgspec/msgpack alternatives, each
encoding the same frozen dataclass and decoding back into it with numpy
arrays (what a caller holds on both sides):

* ``msgspec-list``: ``msgspec.Struct(array_like=True)`` with list[float]
  fields (``x_pred`` as a list of row lists);
* ``msgspec-bin``: the same with every float array as one raw float64 blob.

ControlStatusMsg carries an x_pred of 21 x 13 (a 20-node horizon). Times are
the best of R repeats of N calls, in microseconds per call. msgspec is
optional: without it only the struct rows are printed. The table of the
choice (struct) is in the docstring of ``protocols/messages.py``.
"""

from __future__ import annotations

import timeit

import numpy as np

from protocols import messages as pm
from protocols.cli import Parser

from .common import machine, print_table, write_json

try:
    import msgspec
except ImportError:  # pragma: no cover - optional
    msgspec = None


def sample_truth() -> pm.TruthMsg:
    r = np.random.default_rng(0)
    q = r.standard_normal(4)
    return pm.TruthMsg(12.3456, r.standard_normal(3), q / np.linalg.norm(q), r.standard_normal(3),
                       r.standard_normal(3), r.uniform(0, 10, 4), r.uniform(0, 10, 4),
                       pm.PAYLOAD_ATTACHED, r.standard_normal(3), 2.1, seq=123456)


def sample_status(rows: int = 21) -> pm.ControlStatusMsg:
    r = np.random.default_rng(1)
    return pm.ControlStatusMsg(
        12.3456, r.uniform(0, 10, 4), r.standard_normal(3), r.standard_normal(3), 18.2,
        r.standard_normal(3), 18.5, r.standard_normal(3), 1.02, r.standard_normal(8),
        r.standard_normal(3), r.standard_normal(3), np.array([True, False, False, True]),
        r.standard_normal(4), True, 3.1e-4, 0, r.standard_normal((rows, 13)), "dca", seq=99,
    )


def _msgspec_codecs() -> dict:
    """(encode, decode) pairs per message for the two msgspec variants."""
    if msgspec is None:
        return {}

    class TruthL(msgspec.Struct, array_like=True):
        version: int
        seq: int
        t: float
        p_W: list[float]
        q_WB: list[float]
        v_W: list[float]
        omega_B: list[float]
        f_rotor: list[float]
        u_rotor: list[float]
        payload_state: int
        payload_p_W: list[float]
        mass_kg: float

    class StatusL(msgspec.Struct, array_like=True):
        version: int
        seq: int
        t: float
        u_rotor_N: list[float]
        p_ref_W: list[float]
        v_ref_W: list[float]
        T_d_N: float
        omega_d_B: list[float]
        T_a_N: float
        tau_a_B: list[float]
        k_t: float
        gamma: list[float]
        e_v_W: list[float]
        e_omega_B: list[float]
        saturated: list[bool]
        wrench_unallocated: list[float]
        nmpc_ran: bool
        nmpc_solve_s: float
        nmpc_status: int
        x_pred: list[list[float]] | None
        controller: str

    class TruthB(msgspec.Struct, array_like=True):
        version: int
        seq: int
        t: float
        payload_state: int
        mass_kg: float
        vec: bytes  # p q v omega f u payload_p (24 float64)

    class StatusB(msgspec.Struct, array_like=True):
        version: int
        seq: int
        t: float
        T_d_N: float
        T_a_N: float
        k_t: float
        nmpc_solve_s: float
        nmpc_status: int
        nmpc_ran: bool
        saturated: int
        vec: bytes  # u p_ref v_ref omega_d tau_a gamma e_v e_omega wrench (34 float64)
        x_rows: int
        x_pred: bytes
        controller: str

    enc = msgspec.msgpack.Encoder()
    d_tl, d_sl = msgspec.msgpack.Decoder(TruthL), msgspec.msgpack.Decoder(StatusL)
    d_tb, d_sb = msgspec.msgpack.Decoder(TruthB), msgspec.msgpack.Decoder(StatusB)
    arr = np.array

    def enc_tl(m):
        return enc.encode(TruthL(m.version, m.seq, m.t, m.p_W.tolist(), m.q_WB.tolist(),
                                 m.v_W.tolist(), m.omega_B.tolist(), m.f_rotor.tolist(),
                                 m.u_rotor.tolist(), m.payload_state, m.payload_p_W.tolist(),
                                 m.mass_kg))

    def dec_tl(b):
        s = d_tl.decode(b)
        return pm.TruthMsg(s.t, arr(s.p_W), arr(s.q_WB), arr(s.v_W), arr(s.omega_B),
                           arr(s.f_rotor), arr(s.u_rotor), s.payload_state, arr(s.payload_p_W),
                           s.mass_kg, s.seq, s.version)

    def enc_sl(m):
        return enc.encode(StatusL(
            m.version, m.seq, m.t, m.u_rotor_N.tolist(), m.p_ref_W.tolist(), m.v_ref_W.tolist(),
            m.T_d_N, m.omega_d_B.tolist(), m.T_a_N, m.tau_a_B.tolist(), m.k_t, m.gamma.tolist(),
            m.e_v_W.tolist(), m.e_omega_B.tolist(), m.saturated.tolist(),
            m.wrench_unallocated.tolist(), m.nmpc_ran, m.nmpc_solve_s, m.nmpc_status,
            None if m.x_pred is None else m.x_pred.tolist(), m.controller))

    def dec_sl(b):
        s = d_sl.decode(b)
        return pm.ControlStatusMsg(
            s.t, arr(s.u_rotor_N), arr(s.p_ref_W), arr(s.v_ref_W), s.T_d_N, arr(s.omega_d_B),
            s.T_a_N, arr(s.tau_a_B), s.k_t, arr(s.gamma), arr(s.e_v_W), arr(s.e_omega_B),
            arr(s.saturated, dtype=bool), arr(s.wrench_unallocated), s.nmpc_ran,
            s.nmpc_solve_s, s.nmpc_status, None if s.x_pred is None else arr(s.x_pred),
            s.controller, s.seq, s.version)

    def enc_tb(m):
        v = np.concatenate((m.p_W, m.q_WB, m.v_W, m.omega_B, m.f_rotor, m.u_rotor,
                            m.payload_p_W))
        return enc.encode(TruthB(m.version, m.seq, m.t, m.payload_state, m.mass_kg, v.tobytes()))

    def dec_tb(b):
        s = d_tb.decode(b)
        a = np.frombuffer(s.vec, "<f8").copy()
        return pm.TruthMsg(s.t, a[0:3], a[3:7], a[7:10], a[10:13], a[13:17], a[17:21],
                           s.payload_state, a[21:24], s.mass_kg, s.seq, s.version)

    def enc_sb(m):
        v = np.concatenate((m.u_rotor_N, m.p_ref_W, m.v_ref_W, m.omega_d_B, m.tau_a_B, m.gamma,
                            m.e_v_W, m.e_omega_B, m.wrench_unallocated))
        sat = int(np.packbits(m.saturated, bitorder="little")[0])
        x = m.x_pred
        return enc.encode(StatusB(
            m.version, m.seq, m.t, m.T_d_N, m.T_a_N, m.k_t, m.nmpc_solve_s, m.nmpc_status,
            m.nmpc_ran, sat, v.tobytes(), 0 if x is None else x.shape[0],
            b"" if x is None else x.tobytes(), m.controller))

    def dec_sb(b):
        s = d_sb.decode(b)
        a = np.frombuffer(s.vec, "<f8").copy()
        sat = np.unpackbits(np.array([s.saturated], np.uint8), count=4, bitorder="little")
        x = np.frombuffer(s.x_pred, "<f8").reshape(s.x_rows, 13).copy() if s.x_rows else None
        return pm.ControlStatusMsg(
            s.t, a[0:4], a[4:7], a[7:10], s.T_d_N, a[10:13], s.T_a_N, a[13:16], s.k_t,
            a[16:24], a[24:27], a[27:30], sat.astype(bool), a[30:34], s.nmpc_ran,
            s.nmpc_solve_s, s.nmpc_status, x, s.controller, s.seq, s.version)

    return {
        "msgspec-list": {"TruthMsg": (enc_tl, dec_tl), "ControlStatusMsg": (enc_sl, dec_sl)},
        "msgspec-bin": {"TruthMsg": (enc_tb, dec_tb), "ControlStatusMsg": (enc_sb, dec_sb)},
    }


def _same(a, b) -> bool:
    for f in a.__dataclass_fields__:
        x, y = getattr(a, f), getattr(b, f)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x), np.asarray(y)):
                return False
        elif x != y:
            return False
    return True


def _best_us(fn, arg, number: int, repeats: int) -> float:
    return min(timeit.repeat(lambda: fn(arg), number=number, repeat=repeats)) / number * 1e6


def measure(number: int = 20000, repeats: int = 5) -> list[dict]:
    msgs = {"TruthMsg": sample_truth(), "ControlStatusMsg": sample_status()}
    codecs = {"struct": {k: (pm.encode, pm.decode) for k in msgs}, **_msgspec_codecs()}
    rows = []
    for codec, per_msg in codecs.items():
        for name, msg in msgs.items():
            enc, dec = per_msg[name]
            buf = enc(msg)
            if not _same(dec(buf), msg):
                raise AssertionError(f"{codec} does not round-trip {name}")
            te = _best_us(enc, msg, number, repeats)
            td = _best_us(dec, buf, number, repeats)
            rows.append({"codec": codec, "message": name, "bytes": len(buf),
                         "encode_us": te, "decode_us": td, "total_us": te + td})
    return rows


def main(argv=None) -> int:
    ap = Parser(prog="bench.codec", description=__doc__.splitlines()[0])
    ap.add_argument("--number", type=int, default=20000, help="calls per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    rows = measure(a.number, a.repeats)
    print_table(
        [(r["message"], r["codec"], r["bytes"], f"{r['encode_us']:.2f}", f"{r['decode_us']:.2f}",
          f"{r['total_us']:.2f}") for r in rows],
        ("message", "codec", "bytes", "encode us", "decode us", "total us"),
    )
    write_json(a.json, {
        "chosen": "struct",
        "x_pred_shape": [21, 13],
        "rows": rows,
        "msgspec": None if msgspec is None else msgspec.__version__,
        "machine": machine(),
    })
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
