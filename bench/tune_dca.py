"""The DCA-NMPC gain sweep behind the [thrust_mrac] / [rate_mrac] values.

python -m bench.tune_dca [--seed N] [--jobs J] --json PATH

A grid over L_omega, Gamma_t, Gamma_tau (the two gravity-torque rates of
Gamma_omega) and L_t, each point flown on the static 0.5 kg / 0.8 m cell
(MAE_v), the dynamic 0.5 kg / 0.8 m cell (MAE_p) and the static 0.2 kg /
0.2 m cell (MAE_v). The baselines were tuned the same way (their TOML
comments give their sweeps).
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

GRID = {
    "L_omega": (30.0, 60.0, 100.0, 150.0),
    "Gamma_t": (0.25, 0.5, 1.0),
    "Gamma_tau": (3.0, 5.0),
    "L_t": (10.0, 20.0),
}


def with_gains(P: FlightParams, L_omega, Gamma_t, Gamma_tau, L_t) -> FlightParams:
    G = list(P.rate_mrac.Gamma_omega)
    G[6] = G[7] = Gamma_tau
    return dataclasses.replace(
        P,
        rate_mrac=dataclasses.replace(P.rate_mrac, L_omega=(L_omega,) * 3, Gamma_omega=tuple(G)),
        thrust_mrac=dataclasses.replace(P.thrust_mrac, Gamma_t=Gamma_t, L_t=(L_t,) * 3),
    )


def evaluate(point: tuple, seed: int) -> dict:
    p = with_gains(load_params(), *point)
    s = run("dca", "static", 0.5, 0.8, seed=seed, params=p)
    d = run("dca", "dynamic", 0.5, 0.8, seed=seed, params=p)
    small = run("dca", "static", 0.2, 0.2, seed=seed, params=p)
    return {**dict(zip(GRID, point, strict=True)),
            "static_mae_v_cm_s": s["mae_v_cm_s"], "static_mae_p_cm": s["mae_p_cm"],
            "dynamic_mae_p_cm": d["mae_p_cm"], "small_static_mae_v_cm_s": small["mae_v_cm_s"],
            "k_t_final": s["k_t_final"], "failed": s["failed"] or d["failed"] or small["failed"]}


def main(argv=None) -> int:
    ap = Parser(prog="bench.tune_dca", description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.jobs < 1:
        ap.error("--jobs must be at least 1")
    points = list(itertools.product(*GRID.values()))
    with ProcessPoolExecutor(a.jobs, mp_context=get_context("spawn")) as ex:
        rows = list(ex.map(evaluate, points, [a.seed] * len(points)))
    print_table(
        [(r["L_omega"], r["Gamma_t"], r["Gamma_tau"], r["L_t"], f"{r['static_mae_v_cm_s']:.2f}",
          f"{r['dynamic_mae_p_cm']:.2f}", f"{r['small_static_mae_v_cm_s']:.2f}",
          "FAILED" if r["failed"] else "") for r in rows],
        ("L_omega", "Gamma_t", "Gamma_tau", "L_t", "static MAE_v", "circle MAE_p",
         "0.2/0.2 MAE_v", ""),
    )
    write_json(a.json, {"seed": a.seed, "grid": GRID, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
