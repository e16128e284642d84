"""NMPC step time per QP solver and code-generation variant (flightstack/control/nmpc.py).

python -m bench.nmpc_speed [--steps 2000] [--variants hpipm:gcc,osqp:vm,...]
    [--seed N] --json PATH

A realistic sequence: the paper's circle (r = 2 m, 1.5 m/s at 1 m height),
the NMPC at 100 Hz from the first point of the circle with a 0.3 m offset.
The state is advanced by the NMPC's own model (eqs. 1-3, 12; RK4 at 1 ms)
under the commanded T_d, omega_c, plus small random perturbations each
step (position 2 mm, velocity 2 cm/s, body rate 0.05 rad/s, 1 sigma) and a
velocity kick of 0.5 m/s every 5 s. The same sequence of random numbers is
used for every variant. The first (cold-start) step is excluded from the
step statistics and reported on its own. Timing is wall time of Nmpc.step
(Python overhead included) on whatever else the machine is running.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np

from flightstack.control.nmpc import CODEGEN_SOLVERS, QP_SOLVERS, Nmpc, model_rhs
from flightstack.params import load_params
from flightstack.trajectory import Circle, initial_state, window
from protocols.cli import Parser, fail

from .common import machine, print_table, stats_ms, write_json

# Other comparisons made while choosing the formulation (one-off measurements on
# the same machine, reported with the benchmark for the record).
FINDINGS = {
    "formulation": "multiple shooting, x_0 eliminated; QP vector [u_0, x_1, u_1, ..., x_N] "
                   "(HPIPM OCP structure nx = [0, 13, ...], nu = [4, ..., 0]); linearisation, "
                   "QP and update in one casadi Function called through Function.buffer()",
    "linearisation": "SX, 63k instructions: 0.19 ms in casadi's VM, 0.014 ms compiled",
    "hpipm_mode": "speed_abs returned inaccurate QP solutions (KKT residual up to 1e3) on "
                  "about a third of the steps of a hover recovery; speed and balance were "
                  "exact, speed the faster",
    "hpipm_inf": "with casadi's default inf = 1e8 for the unbounded states, HPIPM's "
                 "complementarity exit test is never met (runs to iter_max); inf = 1e4 "
                 "converges in 2-4 iterations",
    "hpipm_mu0": "mu0 1 instead of 10: 2 instead of 3 IPM iterations per step on the circle",
    "hpipm_codegen": "casadi 3.8's generated HPIPM call leaves part of the options struct "
                     "uninitialised (never converged, 4.5 ms per step) and returns -1 on a "
                     "non-converged QP; nmpc.py patches both",
    "compile_flags": "-O1, -O2, -O3 -march=native: the same step time (0.35 ms on a fixed "
                     "QP); -O1 compiles in 6.5 s instead of 12 s",
    "not_usable": "daqp (equality-constrained sparse QP: wrong solutions); piqp and proxqp "
                  "have no casadi code generation",
    "timing_noise": "wall-time p99 follows the machine's load: other jobs on the 2 cores "
                    "preempt the process for about 4 ms at a time; nmpc_step_cpu_ms is the "
                    "thread's CPU time",
}

DEFAULT_VARIANTS = ("hpipm:gcc", "hpipm:vm", "osqp:gcc", "osqp:vm", "qrqp:gcc", "qrqp:vm",
                    "piqp:vm", "proxqp:vm")


def _simulate(x, c, T, mass, g, sigma, h=1e-3):
    for _ in range(round(T / h)):
        k1 = np.array(model_rhs(x, c, mass, g, sigma))
        k2 = np.array(model_rhs(x + h / 2 * k1, c, mass, g, sigma))
        k3 = np.array(model_rhs(x + h / 2 * k2, c, mass, g, sigma))
        k4 = np.array(model_rhs(x + h * k3, c, mass, g, sigma))
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x[3:7] /= np.linalg.norm(x[3:7])
    return x


def run_variant(solver: str, codegen: bool, steps: int, seed: int = 0) -> dict:
    fp = load_params()
    veh = fp.vehicle
    p = dataclasses.replace(fp.nmpc, qp_solver=solver, codegen=codegen)
    t = time.perf_counter()
    nmpc = Nmpc(p, veh)
    build_s = time.perf_counter() - t
    m, g, sig = veh.mass_kg, veh.g_m_s2, p.sigma_rate_s
    traj = Circle(np.array([0.0, 0.0, 1.0]), 2.0, 1.5)
    rng = np.random.default_rng(seed)
    period = 0.01  # 100 Hz, as [cascade] nmpc_rate_hz
    x = initial_state(traj, m, g)
    x[0] += 0.3
    # time the casadi call inside step as well (the rest is Python overhead)
    call, call_times = nmpc._call, []

    def timed_call():
        t = time.perf_counter()
        call()
        call_times.append(time.perf_counter() - t)

    nmpc._call = timed_call
    times, cpu, status, iters, kkt, err, T_d = [], [], [], [], [], [], []
    t_cold = float("nan")
    for k in range(steps + 1):
        tk = k * period
        ref = window(traj, tk, nmpc.dt, nmpc.N, m, g)
        c0 = time.thread_time()
        t0 = time.perf_counter()
        out = nmpc.step(x, ref)
        dt_s = time.perf_counter() - t0
        dc_s = time.thread_time() - c0
        if k == 0:
            t_cold = dt_s
            call_times.clear()
        else:
            times.append(dt_s)
            cpu.append(dc_s)
        status.append(out.status)
        iters.append(out.qp_iterations)
        kkt.append(out.kkt_residual)
        T_d.append(out.T_d)
        err.append(float(np.linalg.norm(x[:3] - ref.x_ref[0, :3])))
        c = np.concatenate([[out.T_d], out.omega_c_B])
        x = _simulate(x, c, period, m, g, sig)
        noise = rng.normal(size=9)
        x[0:3] += 0.002 * noise[0:3]
        x[7:10] += 0.02 * noise[3:6]
        x[10:13] += 0.05 * noise[6:9]
        if k > 0 and k % 500 == 0:
            x[7:10] += 0.5 * np.array([1.0, -1.0, 0.5]) / np.linalg.norm([1.0, -1.0, 0.5])
    err = np.asarray(err)
    return {
        "qp_solver": solver,
        "codegen": codegen,
        "compiled": nmpc.compiled,
        "build_s": build_s,
        "cold_step_ms": t_cold * 1e3,
        "nmpc_step_ms": stats_ms(times),
        "nmpc_step_cpu_ms": stats_ms(cpu),
        "casadi_call_ms": stats_ms(call_times),
        "python_overhead_ms_median": float(np.median(np.subtract(times, call_times)) * 1e3),
        "failures": int(np.count_nonzero(np.asarray(status) != 0)),
        "qp_iterations_median": float(np.median(iters[1:])),
        "qp_iterations_max": int(np.max(iters[1:])),
        "kkt_median": float(np.nanmedian(kkt[1:])),
        "pos_err_rms_m": float(np.sqrt(np.mean(err[100:] ** 2))),
        "pos_err_max_after_1s_m": float(err[100:].max()),
        "T_d_trace_head": [float(v) for v in T_d[:50]],
    }


def _parse_variants(text: str) -> list[tuple[str, bool]]:
    out = []
    for item in text.split(","):
        solver, _, mode = item.strip().partition(":")
        if solver not in QP_SOLVERS or mode not in ("gcc", "vm"):
            raise ValueError(item)
        if mode == "gcc" and solver not in CODEGEN_SOLVERS:
            raise ValueError(f"{item} (casadi cannot generate code for {solver})")
        out.append((solver, mode == "gcc"))
    return out


def main(argv=None) -> int:
    ap = Parser(prog="bench.nmpc_speed", description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS),
                    help="comma-separated solver:gcc|vm")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.steps < 10:
        fail(ap.prog, "--steps must be at least 10")
    try:
        variants = _parse_variants(a.variants)
    except ValueError as exc:
        fail(ap.prog, f"bad variant {exc}")
    load0 = os.getloadavg()
    results = []
    for solver, codegen in variants:
        r = run_variant(solver, codegen, a.steps, a.seed)
        results.append(r)
        s = r["nmpc_step_ms"]
        print(f"{solver}:{'gcc' if codegen else 'vm'} median {s['median']:.3f} ms "
              f"p99 {s['p99']:.3f} ms", file=sys.stderr, flush=True)
    rows = []
    for r in results:
        s = r["nmpc_step_ms"]
        c = r["nmpc_step_cpu_ms"]
        rows.append((r["qp_solver"], "gcc" if r["compiled"] else "vm", f"{s['median']:.3f}",
                     f"{s['p99']:.3f}", f"{s['max']:.3f}", f"{c['median']:.3f}",
                     f"{c['p99']:.3f}", f"{r['python_overhead_ms_median'] * 1e3:.0f}",
                     f"{r['cold_step_ms']:.1f}", r["failures"],
                     f"{r['qp_iterations_median']:.0f}", f"{r['pos_err_rms_m'] * 100:.2f}"))
    print_table(rows, ("solver", "code", "median ms", "p99 ms", "max ms", "cpu med", "cpu p99",
                       "py us", "cold ms", "fails", "qp it", "rms cm"))
    ok = [r for r in results if r["failures"] == 0]
    best = min(ok, key=lambda r: r["nmpc_step_ms"]["median"]) if ok else None
    fp = load_params()
    data = {
        "benchmark": "nmpc_speed",
        "machine": machine() | {"loadavg_start": load0, "loadavg_end": os.getloadavg()},
        "casadi": __import__("casadi").__version__,
        "scenario": {"trajectory": "Circle(center [0,0,1] m, r 2 m, 1.5 m/s)", "rate_hz": 100,
                     "steps": a.steps, "seed": a.seed, "N": fp.nmpc.nodes,
                     "horizon_s": fp.nmpc.horizon_s},
        "params_default": {"qp_solver": fp.nmpc.qp_solver, "codegen": fp.nmpc.codegen},
        "fastest_without_failures": (
            None if best is None else {"qp_solver": best["qp_solver"],
                                       "compiled": best["compiled"]}),
        "targets_ms": {"median": 0.5, "p99": 1.5},
        "variants": results,
        "findings": FINDINGS,
    }
    write_json(a.json, data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
