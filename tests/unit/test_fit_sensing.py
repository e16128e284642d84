"""bench.fit_sensing: the fit recovers a known noise scale, and failures are not fitted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench import fit_sensing as fs
from bench import tables

S_TRUE = 4.0
# a small subset of the grid, flown for real: 2 controllers x 2 cells
SUBSET = [(c, s, m, h) for c in ("dca", "l1")
          for (s, m, h) in (("static", 0.2, 0.2), ("dynamic", 0.5, 0.8))]
NODES = (1.0, S_TRUE, 16.0)  # the noise scales flown


@pytest.fixture(scope="module")
def real_tables():
    """{s: {cell: value}} from the REAL closed loop (bench.tables._run_cell, the grid's
    own worker) at the scales NODES, 4 s runs (impact at 3 s), seed 0: 12 runs, a few
    seconds."""
    from sitl.config import SensingProfile

    out = {}
    for s in NODES:
        tl = [t for t in tables.tasks(("dca", "l1"), 1, 4.0, sensing=f"x{s:g}",
                                      profile=SensingProfile(s, 500.0, 0.0))
              if (t["controller"], t["scenario"], t["mass_kg"], t["height_m"]) in SUBSET]
        assert len(tl) == len(SUBSET)
        out[s] = fs.cell_values([tables._run_cell(t) for t in tl])
    return out


def _surrogate(nodes: dict):
    """evaluate(s) for the fit: per cell, log value linear in log s between the real
    tables (extrapolated linearly past the end nodes). At a node it is the real table."""
    ss = sorted(nodes)
    xs = np.log(ss)

    def evaluate(s: float) -> dict:
        out = {}
        for cell in nodes[ss[0]]:
            ys = np.log([nodes[k][cell] for k in ss])
            x = math.log(s)
            i = int(np.clip(np.searchsorted(xs, x) - 1, 0, len(ss) - 2))
            slope = (ys[i + 1] - ys[i]) / (xs[i + 1] - xs[i])
            out[cell] = float(math.exp(ys[i] + slope * (x - xs[i])))
        return out
    return evaluate


def test_the_fit_recovers_a_known_s_from_real_tables_made_with_it(real_tables):
    # the noise matters in these cells: the tables differ from scale to scale
    for cell in SUBSET:
        assert real_tables[1.0][cell] != real_tables[16.0][cell]
    paper = dict(real_tables[S_TRUE])  # "the paper" is our own table at s = 4
    res = fs.fit(_surrogate(real_tables), paper, lo=1.0, hi=30.0, coarse=5, refine=8)
    assert res["scale"] == pytest.approx(S_TRUE, rel=0.10)
    assert res["log_rms_residual"] < 0.05
    assert res["n_fitted"] == len(SUBSET)
    assert len(res["evaluations"]) <= 5 + 8


def _model(cells, b_seed=0):
    """Synthetic tables value(s) = a_cell * s^b_cell + c_cell, a, b, c drawn from a fixed
    RNG: fitted to nothing, only a smooth, different rise with s for every cell (the
    probe of issue 17 rises 1.2-9x from x1 to x15)."""
    rng = np.random.default_rng(b_seed)
    abc = {c: (rng.uniform(0.3, 3.0), rng.uniform(0.2, 1.0), rng.uniform(0.5, 5.0))
           for c in cells}
    return lambda s: {c: a * s ** b + k for c, (a, b, k) in abc.items()}


def test_the_fit_recovers_s_over_the_whole_grid_with_the_papers_failures_left_out():
    model = _model(tables.grid(tables.DEFAULT_CONTROLLERS))
    paper = {c: v for c, v in model(S_TRUE).items()}
    real_paper = fs.paper_cells()
    failed_in_paper = [c for c, v in real_paper.items() if v == tables.FAILED]
    assert failed_in_paper == [("nmrac", "dynamic", 0.5, h) for h in (0.2, 0.5, 0.8)]
    for c in failed_in_paper:
        paper[c] = tables.FAILED
    res = fs.fit(model, paper)
    assert res["scale"] == pytest.approx(S_TRUE, rel=0.10)
    assert res["n_fitted"] == 33
    assert len(res["evaluations"]) <= 10
    out = {(c["controller"], c["scenario"], c["mass_kg"], c["height_m"]): c
           for c in res["cells"]}
    assert len(out) == 36
    assert res["by_controller"]["nmrac"]["n_fitted"] == 9
    assert abs(res["by_controller"]["dca"]["mean_log_residual"]) < 0.02
    for c in failed_in_paper:
        assert out[c]["paper"] == tables.FAILED and not out[c]["fitted"]
        assert out[c]["log_residual"] is None


def test_a_failed_run_of_ours_is_reported_and_not_fitted():
    cells = tables.grid(tables.DEFAULT_CONTROLLERS)
    model = _model(cells, 1)
    paper = model(S_TRUE)
    bad = ("l1", "static", 0.5, 0.8)

    def evaluate(s):
        out = model(s)
        out[bad] = tables.FAILED  # our run fails in this cell at every s
        return out

    res = fs.fit(evaluate, paper)
    assert res["scale"] == pytest.approx(S_TRUE, rel=0.10)
    assert res["n_fitted"] == 35
    row = next(c for c in res["cells"]
               if (c["controller"], c["scenario"], c["mass_kg"], c["height_m"]) == bad)
    assert row["ours"] == tables.FAILED and row["paper"] == paper[bad]
    assert not row["fitted"] and row["log_residual"] is None
    # nor does it count in the residual: the 35 others match exactly at s = 4
    assert res["log_rms_residual"] < 0.02


def test_the_objective_is_the_mean_squared_log_residual():
    paper = {("dca", "static", 0.2, 0.2): 2.0, ("l1", "static", 0.2, 0.2): 4.0,
             ("nmrac", "dynamic", 0.5, 0.2): tables.FAILED}
    ours = {("dca", "static", 0.2, 0.2): 2.0 * math.e, ("l1", "static", 0.2, 0.2): 4.0,
            ("nmrac", "dynamic", 0.5, 0.2): 3.0}
    j, n = fs.objective(ours, paper)
    assert (j, n) == (pytest.approx(0.5), 2)
    assert fs.objective({}, paper) == (math.inf, 0)


def test_cell_values_average_the_seeds_and_a_failed_seed_fails_the_cell():
    def row(seed, v, failed=False):
        return {"controller": "dca", "scenario": "static", "mass_kg": 0.2, "height_m": 0.2,
                "seed": seed, "mae_v_cm_s": v, "failed": failed}
    assert fs.cell_values([row(0, 1.0), row(1, 3.0)]) == {("dca", "static", 0.2, 0.2): 2.0}
    assert fs.cell_values([row(0, 1.0), row(1, None, True)]) == {
        ("dca", "static", 0.2, 0.2): "failed"}
    assert fs.cell_values([row(0, None, True)]) == {("dca", "static", 0.2, 0.2): "failed"}


def test_cli_refuses_a_bad_bracket(capsys):
    with pytest.raises(SystemExit) as e:
        fs.parse_args(["--lo", "5", "--hi", "2", "--json", "x.json"])
    assert e.value.code == 2
    assert "--lo" in capsys.readouterr().err


def test_an_s_where_more_runs_fail_never_wins():
    """Dropping a badly matched controller by making it fail must not look like a fit."""
    cells = tables.grid(tables.DEFAULT_CONTROLLERS)
    model = _model(cells, 2)
    paper = {c: (v * 3.0 if c[0] == "nmrac" else v) for c, v in model(S_TRUE).items()}

    def evaluate(s):  # nmrac matches badly everywhere and fails above s = 10
        out = model(s)
        if s > 10.0:
            out.update({c: tables.FAILED for c in out if c[0] == "nmrac"})
        return out

    res = fs.fit(evaluate, paper)
    assert res["n_fitted"] == 36 and res["scale"] <= 10.0
