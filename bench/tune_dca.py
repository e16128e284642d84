"""The DCA-NMPC gain sweep behind the [thrust_mrac] / [rate_mrac] values.

python -m bench.tune_dca [--seed N] [--jobs J] --json PATH

A grid over L_omega, Gamma_t, L_t and Gamma_tau (the two gravity-torque
rates of Gamma_omega); every point flies the paper's whole grid (static
MAE_v and dynamic MAE_p for m_P in {0.2, 0.5} kg, h_P in {0.2, 0.5, 0.8} m)
and is scored by the sum of its 0.5 kg cells (the paper's headline) and of
all twelve cells, each divided by the same cell flown with the prototype
gains (so both scenarios weigh alike). The baselines were tuned the same way
(their TOML comments give their sweeps).
"""

from __future__ import annotations

import dataclasses
import itertools
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

from flightstack.params import FlightParams, load_params
from protocols.cli import Parser

from .closed_loop import run
from .common import print_table, write_json

PROTOTYPE = (30.0, 1.0, 10.0, 5.0)  # control-pitfalls.md
GRID = {
    "L_omega": (30.0, 60.0),
    "Gamma_t": (0.5, 1.0),
    "L_t": (10.0, 20.0),
    "Gamma_tau": (3.0, 5.0),
}
CELLS = [(sc, m, h) for sc in ("static", "dynamic") for m in (0.2, 0.5) for h in (0.2, 0.5, 0.8)]


def with_gains(P: FlightParams, L_omega, Gamma_t, L_t, Gamma_tau) -> FlightParams:
    G = list(P.rate_mrac.Gamma_omega)
    G[6] = G[7] = Gamma_tau
    return dataclasses.replace(
        P,
        rate_mrac=dataclasses.replace(P.rate_mrac, L_omega=(L_omega,) * 3, Gamma_omega=tuple(G)),
        thrust_mrac=dataclasses.replace(P.thrust_mrac, Gamma_t=Gamma_t, L_t=(L_t,) * 3),
    )


def _cell(job: tuple) -> tuple:
    point, (sc, m, h), seed = job
    r = run("dca", sc, m, h, seed=seed, params=with_gains(load_params(), *point))
    err = r["mae_v_cm_s"] if sc == "static" else r["mae_p_cm"]
    return point, (sc, m, h), err, r["failed"]


def main(argv=None) -> int:
    ap = Parser(prog="bench.tune_dca", description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.jobs < 1:
        ap.error("--jobs must be at least 1")
    points = list(dict.fromkeys([PROTOTYPE, *itertools.product(*GRID.values())]))
    jobs = [(p, c, a.seed) for p in points for c in CELLS]
    with ProcessPoolExecutor(a.jobs, mp_context=get_context("spawn")) as ex:
        res = list(ex.map(_cell, jobs))
    err = {(p, c): e for p, c, e, _ in res}
    failed = {p for p, _, _, f in res if f}
    base = {c: err[(PROTOTYPE, c)] for c in CELLS}
    rows = []
    for p in points:
        rel = {c: err[(p, c)] / base[c] for c in CELLS}
        rows.append({**dict(zip(GRID, p, strict=True)),
                     "score_0p5kg": sum(v for c, v in rel.items() if c[1] == 0.5) / 6,
                     "score_all": sum(rel.values()) / 12, "failed": p in failed,
                     "cells": {f"{c[0]} {c[1]}/{c[2]}": err[(p, c)] for c in CELLS}})
    rows.sort(key=lambda r: r["score_0p5kg"])
    print_table(
        [(r["L_omega"], r["Gamma_t"], r["L_t"], r["Gamma_tau"], f"{r['score_0p5kg']:.3f}",
          f"{r['score_all']:.3f}", f"{r['cells']['static 0.5/0.8']:.2f}",
          f"{r['cells']['dynamic 0.5/0.8']:.2f}", "FAILED" if r["failed"] else "")
         for r in rows],
        ("L_omega", "Gamma_t", "L_t", "Gamma_tau", "0.5 kg score", "all score",
         "static 0.5/0.8", "circle 0.5/0.8", ""),
    )
    write_json(a.json, {"seed": a.seed, "prototype": PROTOTYPE, "grid": GRID, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
