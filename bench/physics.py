"""Physics speed: RK4 steps per second of the default airframe, payload attached.

python -m bench.physics [--seconds S] [--repeats R] --json PATH

Target (issue 2): >= 40,000 steps/s on a 2-core machine (20x real time at 2 kHz).
Measures the bare integrator step and the full Simulation loop (commands held
per 2 ms sample, payload bookkeeping, a sensor sample every 4 steps).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sitl.airframe import load_airframe
from sitl.config import load_sim_params
from sitl.scenario import PayloadDrop, Scenario
from sitl.sim import Simulation

from .common import machine, print_table, write_json


def _attached_sim(model: str) -> Simulation:
    af = load_airframe()
    sp = load_sim_params()
    sc = Scenario.from_defaults("static", sp.scenario, payload=PayloadDrop(0.5, 0.8, 0.01,
                                                                           (0.2, 0.2)))
    import dataclasses

    sp = dataclasses.replace(sp, physics=dataclasses.replace(sp.physics, model=model))
    sim = Simulation(af, sp, sc)
    sim.advance(n_steps=40)
    assert sim.payload_state == "attached"
    return sim


def measure(model: str, seconds: float, repeats: int) -> dict:
    sim = _attached_sim(model)
    u = np.full(4, sim.mass.mass_kg * 9.80665 / 4)
    bare, loop = [], []
    for _ in range(repeats):
        n = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for _ in range(1000):
                sim.stepper.step()
            n += 1000
        bare.append(n / (time.perf_counter() - t0))
        n = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for _ in range(250):
                sim.advance(u)
                sim.sample()
            n += 250 * sim.steps_per_sample
        loop.append(n / (time.perf_counter() - t0))
    return {"model": model, "bare_steps_per_s": float(np.median(bare)),
            "sim_steps_per_s": float(np.median(loop))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    res = [measure(m, a.seconds, a.repeats) for m in ("paper", "rigid")]
    rows = [(r["model"], f"{r['bare_steps_per_s']:,.0f}", f"{r['sim_steps_per_s']:,.0f}",
             f"{r['sim_steps_per_s'] / 2000:.0f}x") for r in res]
    print_table(rows, ("model", "RK4 steps/s", "sim loop steps/s", "x real time"))
    out = {"steps_per_s": res[0]["sim_steps_per_s"], "target_steps_per_s": 40000,
           "models": res, "machine": machine()}
    write_json(a.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
