"""Fit the paper profile's noise scale s to the paper's Tables I and II.

python -m bench.fit_sensing [--seeds N] [--jobs J] [--lo 1] [--hi 30] --json PATH

One number is fitted: the factor s on the four state-noise sigmas of sitl/sim.toml
[sensors] (their ratios kept; the pose every sample, no latency, as the paper's
Sec. IV-A noise is). For a given s, the grid of bench.tables (dca, l1, nmrac x 12
cells, seeds 0..N-1) is flown with that profile, made in code by value. The
objective is the mean over the fitted cells of (log ours - log paper)^2, every
controller at once, so the fit favours none of them; ``log_rms_residual`` is its
square root. The paper's failed cells (NMRAC, dynamic, m_P = 0.5 kg) are not
fitted, and a cell where our run failed (any seed) is reported with
``ours`` "failed" and not fitted either (the mean over the cells fitted, not the
sum). An s is ranked first by how many cells it fits, then by the objective: an s
where more of our runs fail never beats one where fewer do, so the fit cannot win
by making a controller fail out of the comparison (a first run, --seeds 3, ranked
by the objective alone, picked s = 30 where every NMRAC run diverged). With
N > 1 seeds a cell's value is the mean over the seeds, "failed" if any seed failed.

The search is bounded and 1-D in log s on [lo, hi]: a coarse grid of ``coarse``
points evenly spaced in log s, then golden-section search between the best coarse
point's neighbours (``refine`` - 1 evaluations), then one at the vertex of the
parabola through the best point so far and its two neighbours (in log s); the
result is the best s evaluated. With N > 1 the fit is also made per seed (seed k alone, the coarse
points shared, the refinement its own), and the spread of those per-seed scales
is reported.

:func:`fit` is pure: it takes ``evaluate(s) -> {cell: value}`` and the paper's
``{cell: value}`` (cell = (controller, scenario, mass_kg, height_m); a value is a
float, or "failed" / None for a failure), so tests give it a synthetic table.
"""

from __future__ import annotations

import math
import shlex
import sys
import time
from collections.abc import Callable

import numpy as np

from protocols.cli import Parser, positive_float

from . import tables
from .common import machine, print_table, write_json

Cell = tuple[str, str, float, float]
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # 0.618...


def paper_cells(controllers=tables.DEFAULT_CONTROLLERS) -> dict[Cell, float | str]:
    """The paper's 36 values (bench.tables.PAPER), by cell; "failed" where it failed."""
    return {c: tables.paper_value(*c) for c in tables.grid(controllers)}


def _ok(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def residuals(ours: dict, paper: dict) -> dict[Cell, float]:
    """log(ours) - log(paper) for every cell where both are numbers (the fitted cells)."""
    return {c: math.log(ours[c]) - math.log(p) for c, p in paper.items()
            if _ok(p) and _ok(ours.get(c))}


def objective(ours: dict, paper: dict) -> tuple[float, int]:
    """Mean squared log residual over the fitted cells, and their count (inf, 0: none)."""
    r = residuals(ours, paper)
    if not r:
        return math.inf, 0
    return float(np.mean(np.square(list(r.values())))), len(r)


def fit(evaluate: Callable[[float], dict], paper: dict, lo: float = 1.0, hi: float = 30.0,
        coarse: int = 5, refine: int = 5) -> dict:
    """The s in [lo, hi] whose table ``evaluate(s)`` best matches ``paper`` (module
    docstring). Returns scale, log_rms_residual, n_fitted, cells (each with ours,
    paper, log_residual, fitted), and evaluations (s, log_rms_residual, n_fitted in
    the order evaluated). ``evaluate`` is called coarse + refine times at most."""
    if not 0 < lo < hi:
        raise ValueError(f"need 0 < lo < hi, got {lo}, {hi}")
    if coarse < 2:
        raise ValueError("coarse needs 2 points or more")
    seen: dict[float, tuple[float, int, dict]] = {}
    order: list[float] = []

    def f(x: float) -> tuple[int, float]:  # x = log s; rank: more cells fitted, then J
        s = float(math.exp(x))
        if s not in seen:
            ours = evaluate(s)
            j, n = objective(ours, paper)
            seen[s] = (j, n, ours)
            order.append(s)
        return (-seen[s][1], seen[s][0])

    xs = np.linspace(math.log(lo), math.log(hi), coarse)
    js = [f(x) for x in xs]
    i = min(range(coarse), key=lambda k: js[k])
    a, b = xs[max(i - 1, 0)], xs[min(i + 1, coarse - 1)]
    # golden section on [a, b]; the best coarse point is inside (or at an end)
    c, d = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
    fc, fd = None, None
    for _ in range(refine - 1):
        if fc is None:
            fc = f(c)
        elif fd is None:
            fd = f(d)
        else:
            if fc <= fd:
                b, d, fd = d, c, fc
                c, fc = b - GOLDEN * (b - a), None
            else:
                a, c, fc = c, d, fd
                d, fd = a + GOLDEN * (b - a), None
            if fc is None:
                fc = f(c)
            else:
                fd = f(d)
    if refine >= 1:  # last: the vertex of the parabola through the best and its neighbours
        nmax = max(seen[s][1] for s in seen)
        v = _vertex([(math.log(s), seen[s][0]) for s in seen if seen[s][1] == nmax])
        if v is not None:
            f(v)
    best = min(seen, key=lambda s: (-seen[s][1], seen[s][0], s))
    j, n, ours = seen[best]
    res = residuals(ours, paper)
    cells = []
    for cell, p in paper.items():
        o = ours.get(cell)
        ctrl, scen, m, h = cell
        cells.append({"controller": ctrl, "scenario": scen, "mass_kg": m, "height_m": h,
                      "ours": o if _ok(o) else tables.FAILED,
                      "paper": p if _ok(p) else tables.FAILED,
                      "log_residual": res.get(cell), "fitted": cell in res})
    by_ctrl = {}
    for ctrl in dict.fromkeys(c[0] for c in paper):
        r = [v for c, v in res.items() if c[0] == ctrl]
        by_ctrl[ctrl] = ({"n_fitted": len(r), "mean_log_residual": float(np.mean(r)),
                          "log_rms_residual": float(np.sqrt(np.mean(np.square(r))))}
                         if r else {"n_fitted": 0, "mean_log_residual": None,
                                    "log_rms_residual": None})
    return {"scale": best, "log_rms_residual": math.sqrt(j) if math.isfinite(j) else None,
            "n_fitted": n, "cells": cells, "by_controller": by_ctrl,
            "evaluations": [{"scale": s, "log_rms_residual": math.sqrt(seen[s][0])
                             if math.isfinite(seen[s][0]) else None, "n_fitted": seen[s][1]}
                            for s in order]}


def _vertex(points: list[tuple[float, float]]) -> float | None:
    """The minimum of the parabola through the best point and its two neighbours in x,
    when the best is inside and the parabola opens upwards; else None."""
    pts = sorted((x, y) for x, y in points if math.isfinite(y))
    if len(pts) < 3:
        return None
    i = min(range(len(pts)), key=lambda k: pts[k][1])
    if i in (0, len(pts) - 1):
        return None
    (x0, y0), (x1, y1), (x2, y2) = pts[i - 1], pts[i], pts[i + 1]
    den = (x1 - x0) * (y1 - y2) - (x1 - x2) * (y1 - y0)
    if den >= 0:  # not convex there
        return None
    x = x1 - 0.5 * ((x1 - x0) ** 2 * (y1 - y2) - (x1 - x2) ** 2 * (y1 - y0)) / den
    return x if x0 < x < x2 else None


# ------------------------------------------------------------- the real grid


def cell_values(rows: list[dict]) -> dict[Cell, float | str]:
    """{cell: mean of the table's metric over the seeds, or "failed" if any seed failed
    (a mean over the survivors would flatter the cell; the failures are listed)}."""
    by: dict[Cell, list] = {}
    for r in rows:
        c = (r["controller"], r["scenario"], r["mass_kg"], r["height_m"])
        by.setdefault(c, []).append(None if r["failed"] else r[tables.METRIC[r["scenario"]]])
    return {c: (float(np.mean(vs)) if all(v is not None for v in vs) else tables.FAILED)
            for c, vs in by.items()}


class GridEvaluator:
    """Flies the grid at a noise scale, every seed at once, and keeps the rows, so
    the pooled fit and the per-seed fits share the runs they have in common."""

    def __init__(self, seeds: int, jobs: int, controllers=tables.DEFAULT_CONTROLLERS,
                 duration_s: float | None = None, progress=None):
        from sitl.config import load_sim_params

        self.seeds, self.jobs, self.controllers = seeds, jobs, tuple(controllers)
        self.duration_s, self.progress = duration_s, progress
        self.rate = load_sim_params().physics.sample_rate_hz
        self.rows: dict[tuple[float, int], list[dict]] = {}  # (s, seed) -> rows
        self.grids = 0
        self.failures: list[str] = []

    def _fly(self, s: float, seeds: list[int]) -> None:
        from sitl.config import SensingProfile

        todo = [k for k in seeds if (s, k) not in self.rows]
        if not todo:
            return
        tl = []
        for k in todo:
            tl += tables.tasks(self.controllers, 1, self.duration_s, sensing=f"fit-x{s:.4g}",
                               profile=SensingProfile(s, self.rate, 0.0), seed0=k)
        t0 = time.perf_counter()
        rows = tables.run_grid(tl, self.jobs)
        self.grids += 1
        for k in todo:
            self.rows[(s, k)] = [r for r in rows if r["seed"] == k]
        self.failures += [f"s = {s:.4g}: {f}" for f in tables.failures(rows)]
        if self.progress:
            self.progress(s, todo, rows, time.perf_counter() - t0)

    def pooled(self, s: float) -> dict:
        self._fly(s, list(range(self.seeds)))
        return cell_values([r for k in range(self.seeds) for r in self.rows[(s, k)]])

    def one_seed(self, k: int) -> Callable[[float], dict]:
        def ev(s: float) -> dict:
            self._fly(s, [k])
            return cell_values(self.rows[(s, k)])
        return ev


def _progress(s: float, seeds, rows, wall: float) -> None:
    nf = sum(r["failed"] for r in rows)
    sys.stderr.write(f"fit_sensing: s = {s:.4g}, seed(s) {seeds}: {len(rows)} runs "
                     f"({nf} failed) in {wall:.1f} s\n")
    sys.stderr.flush()


def _fmt(v) -> str:
    return f"{v:.3f}" if _ok(v) else str(v)


def print_result(res: dict) -> None:
    head = ("controller", "scenario", "m_P", "h_P", "ours", "paper", "log(ours/paper)")
    body = [(c["controller"], c["scenario"], f"{c['mass_kg']:.1f}", f"{c['height_m']:.1f}",
             _fmt(c["ours"]), _fmt(c["paper"]),
             f"{c['log_residual']:+.3f}" if c["fitted"] else "not fitted")
            for c in res["cells"]]
    print(f"\nfitted noise scale s = {res['scale']:.4g}: log RMS residual "
          f"{res['log_rms_residual']:.4f} over {res['n_fitted']} cells")
    print_table(body, head)
    for ctrl, b in res["by_controller"].items():
        if b["n_fitted"]:
            print(f"  {ctrl}: mean log(ours/paper) {b['mean_log_residual']:+.3f}, "
                  f"RMS {b['log_rms_residual']:.3f} over {b['n_fitted']} cells")
    print("\nevaluations (s, log RMS residual, cells fitted):")
    for e in res["evaluations"]:
        print(f"  s = {e['scale']:8.4g}  {e['log_rms_residual']:.4f}  {e['n_fitted']}")
    for sf in res.get("seed_fits", []):
        print(f"  seed {sf['seed']} alone: s = {sf['scale']:.4g}, log RMS residual "
              f"{sf['log_rms_residual']:.4f}")
    if "seed_spread" in res:
        sp = res["seed_spread"]
        print(f"  per-seed scales: min {sp['min']:.4g}, max {sp['max']:.4g}, "
              f"std {sp['std']:.3g}")


def parse_args(argv=None):
    ap = Parser(prog="bench.fit_sensing", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=tables._positive_int, default=1, help="seeds 0..N-1")
    ap.add_argument("--jobs", type=tables._positive_int, default=2, help="worker processes")
    ap.add_argument("--lo", type=positive_float, default=1.0, help="smallest s searched")
    ap.add_argument("--hi", type=positive_float, default=30.0, help="largest s searched")
    ap.add_argument("--coarse", type=tables._positive_int, default=5,
                    help="coarse grid points (log-spaced)")
    ap.add_argument("--refine", type=tables._positive_int, default=5,
                    help="golden-section evaluations after the coarse grid")
    ap.add_argument("--duration", type=positive_float, default=None,
                    help="run length, s (default: the scenario's, 10 s)")
    ap.add_argument("--json", required=True)
    a = ap.parse_args(argv)
    if a.lo >= a.hi:
        ap.error(f"--lo {a.lo:g} must be below --hi {a.hi:g}")
    if a.coarse < 2:
        ap.error("--coarse needs 2 points or more")
    return a


def main(argv=None) -> int:
    a = parse_args(argv)
    paper = paper_cells()
    ev = GridEvaluator(a.seeds, a.jobs, duration_s=a.duration, progress=_progress)
    t0 = time.perf_counter()
    kw = {"lo": a.lo, "hi": a.hi, "coarse": a.coarse, "refine": a.refine}
    res = fit(ev.pooled, paper, **kw)
    if a.seeds > 1:
        res["seed_fits"] = []
        for k in range(a.seeds):
            r = fit(ev.one_seed(k), paper, **kw)
            res["seed_fits"].append({"seed": k, "scale": r["scale"],
                                     "log_rms_residual": r["log_rms_residual"],
                                     "n_fitted": r["n_fitted"]})
        sc = np.array([f["scale"] for f in res["seed_fits"]])
        res["seed_spread"] = {"min": float(sc.min()), "max": float(sc.max()),
                              "std": float(sc.std(ddof=1)),
                              "log_std": float(np.log(sc).std(ddof=1))}
    wall = time.perf_counter() - t0
    args = sys.argv[1:] if argv is None else list(argv)
    res.update({"seeds": a.seeds, "search": kw, "grids_flown": ev.grids,
                "our_failures": ev.failures, "wall_s": wall,
                "command": "python -m bench.fit_sensing " + shlex.join(args),
                "machine": machine(),
                "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())})
    print_result(res)
    print(f"\nwall time {wall:.1f} s on {a.jobs} job(s), {ev.grids} grid(s) flown")
    write_json(a.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
