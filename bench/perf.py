"""Controller speed on the closed-loop static scenario (0.5 kg from 0.8 m).

python -m bench.perf [--controller dca] [--repeats R] --json PATH

Reports the NMPC step (``nmpc_step_ms``) and one inner-loop step, both MRACs
plus allocation plus the reference lookup (``inner_step_us``), as median and
p99 over every step of R runs. Targets (issue 3): NMPC median <= 0.5 ms and
p99 <= 1.5 ms at 20 nodes; inner step median <= 100 us.
"""

from __future__ import annotations

import numpy as np

from flightstack.control.registry import CONTROLLERS
from flightstack.params import load_params
from protocols.cli import Parser

from .closed_loop import run
from .common import machine, print_table, stats_ms, write_json


def main(argv=None) -> int:
    ap = Parser(prog="bench.perf", description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="dca", choices=CONTROLLERS)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    solve, inner, walls = [], [], []
    for seed in range(a.repeats):
        r = run(a.controller, "static", 0.5, 0.8, seed=seed, timings=True)
        solve.append(r["nmpc_solve_s"])
        inner.append(r["inner_step_s"])
        walls.append(r["wall_s"])
    s = stats_ms(np.concatenate(solve))
    i = stats_ms(np.concatenate(inner))
    p = load_params().nmpc
    out = {
        "controller": a.controller,
        "nodes": p.nodes,
        "qp_solver": p.qp_solver,
        "codegen": p.codegen,
        "nmpc_step_ms": {"median": s["median"], "p99": s["p99"], "max": s["max"], "n": s["n"]},
        "inner_step_us": {"median": i["median"] * 1e3, "p99": i["p99"] * 1e3,
                          "max": i["max"] * 1e3, "n": i["n"]},
        "targets": {"nmpc_median_ms": 0.5, "nmpc_p99_ms": 1.5, "inner_median_us": 100.0},
        "closed_loop_wall_s": {"median": float(np.median(walls)), "sim_s": 10.0},
        "machine": machine(),
    }
    print_table(
        [("NMPC step", f"{s['median']:.3f} ms", f"{s['p99']:.3f} ms", "<= 0.5 / 1.5 ms"),
         ("inner step", f"{i['median'] * 1e3:.1f} us", f"{i['p99'] * 1e3:.1f} us",
          "<= 100 us median")],
        ("block", "median", "p99", "target"),
    )
    write_json(a.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
