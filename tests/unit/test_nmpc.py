"""NMPC of Sec. III-A (flightstack/control/nmpc.py), closed on its own model."""

import dataclasses
import shutil

import numpy as np
import pytest

from flightstack.control.nmpc import (
    STATUS_BAD_INPUT,
    STATUS_OK,
    STATUS_QP_FAILED,
    Nmpc,
    NmpcOutput,
    model_rhs,
)
from flightstack.control.types import ReferenceWindow
from flightstack.params import load_params

FP = load_params()
V = FP.vehicle
P = FP.nmpc
M, G = V.mass_kg, V.g_m_s2
HOVER_P = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def nmpc():
    """The shipped configuration (compiled when gcc is present)."""
    return Nmpc(P, V)


@pytest.fixture(scope="module")
def nmpc_vm():
    return Nmpc(dataclasses.replace(P, codegen=False), V)


def hover_ref(nm: Nmpc, t0: float = 0.0, p=HOVER_P) -> ReferenceWindow:
    x = np.zeros((nm.N + 1, 13))
    x[:, 0:3] = p
    x[:, 3] = 1.0
    u = np.zeros((nm.N, 4))
    u[:, 0] = M * G
    return ReferenceWindow(t0=t0, dt=nm.dt, x_ref=x, u_ref=u)


def hover_state(p=HOVER_P) -> np.ndarray:
    x = np.zeros(13)
    x[0:3] = p
    x[3] = 1.0
    return x


def perturbed_state() -> np.ndarray:
    """0.5 m offset, 20 deg tilt about x_B, 1 rad/s roll rate."""
    x = hover_state()
    x[0] += 0.5
    a = np.deg2rad(20.0)
    x[3:7] = [np.cos(a / 2), np.sin(a / 2), 0.0, 0.0]
    x[10] = 1.0
    return x


def simulate(x, c, T, h=1e-3):
    """The NMPC's own model (eqs. 1-3, 12), RK4 at a fine step h, input held for T."""
    for _ in range(round(T / h)):
        k1 = np.array(model_rhs(x, c, M, G, P.sigma_rate_s))
        k2 = np.array(model_rhs(x + h / 2 * k1, c, M, G, P.sigma_rate_s))
        k3 = np.array(model_rhs(x + h / 2 * k2, c, M, G, P.sigma_rate_s))
        k4 = np.array(model_rhs(x + h * k3, c, M, G, P.sigma_rate_s))
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x[3:7] /= np.linalg.norm(x[3:7])
    return x


def tilt_deg(x) -> float:
    return float(np.degrees(np.arccos(np.clip(1 - 2 * (x[4] ** 2 + x[5] ** 2), -1, 1))))


def closed_loop(nm: Nmpc, x, steps: int, period: float = 0.01):
    nm.reset()
    outs = []
    for k in range(steps):
        out = nm.step(x, hover_ref(nm, t0=k * period))
        outs.append(out)
        x = simulate(x, np.concatenate([[out.T_d], out.omega_c_B]), period)
    return x, outs


def test_api_shape(nmpc):
    assert nmpc.N == P.nodes
    assert nmpc.dt == pytest.approx(P.horizon_s / P.nodes)
    nmpc.reset()
    out = nmpc.step(hover_state(), hover_ref(nmpc))
    assert isinstance(out, NmpcOutput)
    assert out.x_pred.shape == (nmpc.N + 1, 13) and out.u_pred.shape == (nmpc.N, 4)
    assert out.omega_d_B.shape == (3,) and out.omega_c_B.shape == (3,)
    assert isinstance(out.T_d, float) and isinstance(out.status, int)
    # known, or 0: the compiled HPIPM step found the unconstrained optimum (one Riccati)
    assert out.qp_iterations > 0 or (out.qp_iterations == 0 and nmpc.qp_unconstrained)


def test_recovers_perturbed_hover_on_its_own_model(nmpc):
    x, outs = closed_loop(nmpc, perturbed_state(), 300)  # 3 s, commands held 10 ms
    assert np.isfinite(x).all()
    assert all(o.status == STATUS_OK for o in outs)
    assert np.linalg.norm(x[0:3] - HOVER_P) < 0.05
    assert tilt_deg(x) < 1.0 and np.linalg.norm(x[7:13]) < 0.05
    assert outs[0].kkt_residual < 1e-5  # the cold start iterated to convergence
    T = np.array([o.T_d for o in outs])
    assert np.isfinite(T).all() and (T >= P.T_min_N).all() and (T <= P.T_max_N).all()
    # smooth with the shipped weights: no thrust bang-bang
    assert T.min() > 0.5 * M * G and T.max() < 1.5 * M * G


def test_zero_error_at_hover_gives_hover_input(nmpc):
    nmpc.reset()
    out = nmpc.step(hover_state(), hover_ref(nmpc))
    assert out.status == STATUS_OK
    assert out.T_d == pytest.approx(M * G, rel=1e-6)
    assert np.abs(out.omega_d_B).max() < 1e-6 and np.abs(out.omega_c_B).max() < 1e-6
    assert np.abs(out.x_pred - hover_state()).max() < 1e-6
    out2 = nmpc.step(hover_state(), hover_ref(nmpc, t0=nmpc.dt))  # warm, one-node shift
    assert out2.T_d == pytest.approx(M * G, rel=1e-6)


def test_input_bounds_hold_far_from_the_reference(nmpc):
    lo = np.array([P.T_min_N, *(-np.asarray(P.omega_c_max))])
    hi = np.array([P.T_max_N, *P.omega_c_max])
    for x0 in (hover_state(HOVER_P - [0.0, 0.0, 5.0]), hover_state(HOVER_P + [0.0, 0.0, 5.0])):
        nmpc.reset()
        out = nmpc.step(x0, hover_ref(nmpc))
        assert out.status == STATUS_OK
        assert (out.u_pred >= lo - 1e-6).all() and (out.u_pred <= hi + 1e-6).all()
    # 5 m below: climb at the thrust limit
    nmpc.reset()
    out = nmpc.step(hover_state(HOVER_P - [0.0, 0.0, 5.0]), hover_ref(nmpc))
    assert out.T_d <= P.T_max_N + 1e-6 and out.T_d > P.T_max_N - 1.0
    assert not nmpc.qp_unconstrained and out.qp_iterations != 0  # bounds active: the IPM
    # 4 m to the side: the tilt-rate commands saturate, within their bounds
    nmpc.reset()
    out = nmpc.step(hover_state(HOVER_P + [4.0, 0.0, 0.0]), hover_ref(nmpc))
    assert out.status == STATUS_OK
    assert np.abs(out.u_pred[:, 1:]).max() <= max(P.omega_c_max) + 1e-6
    assert np.abs(out.u_pred[:, 2]).max() > 0.99 * P.omega_c_max[1]


def test_warm_start_second_step_on_the_same_state_converges(nmpc):
    x0 = perturbed_state()
    nmpc.reset()
    first = nmpc.step(x0, hover_ref(nmpc))
    second = nmpc.step(x0, hover_ref(nmpc))  # same t0: no shift, one RTI step
    assert second.status == STATUS_OK
    assert np.abs(second.u_pred - first.u_pred).max() < 1e-4
    assert np.abs(second.x_pred - first.x_pred).max() < 1e-4
    assert second.kkt_residual < 1e-5
    # a one-node shift (called every dt) keeps the warm start close as well
    third = nmpc.step(first.x_pred[1], hover_ref(nmpc, t0=nmpc.dt))
    assert third.status == STATUS_OK
    assert np.abs(third.u_pred[:-1] - first.u_pred[1:]).max() < 0.05 * M * G


def test_quaternion_sign_does_not_matter(nmpc):
    x0 = perturbed_state()
    nmpc.reset()
    a = nmpc.step(x0, hover_ref(nmpc))
    x1 = x0.copy()
    x1[3:7] *= -1.0
    nmpc.reset()
    b = nmpc.step(x1, hover_ref(nmpc))
    assert b.status == STATUS_OK
    assert b.T_d == pytest.approx(a.T_d, abs=1e-8)
    assert np.abs(b.omega_d_B - a.omega_d_B).max() < 1e-8
    # flipping the measurement's sign between warm steps changes nothing either
    c = nmpc.step(x0, hover_ref(nmpc, t0=0.01))
    nmpc.reset()
    nmpc.step(x0, hover_ref(nmpc))
    d = nmpc.step(x1, hover_ref(nmpc, t0=0.01))
    assert np.abs(c.u_pred - d.u_pred).max() < 1e-8


def test_bad_input_returns_the_previous_input(nmpc):
    nmpc.reset()
    bad = hover_state()
    bad[2] = np.nan
    out = nmpc.step(bad, hover_ref(nmpc))  # no previous solution: hover
    assert out.status == STATUS_BAD_INPUT
    assert out.T_d == pytest.approx(M * G) and np.isfinite(out.x_pred).all()
    good = nmpc.step(perturbed_state(), hover_ref(nmpc))
    out = nmpc.step(bad, hover_ref(nmpc))  # same t0: the previous input itself
    assert out.status == STATUS_BAD_INPUT
    assert out.T_d == good.T_d and np.array_equal(out.omega_c_B, good.omega_c_B)
    assert np.array_equal(out.omega_d_B, good.omega_d_B)
    out = nmpc.step(bad, hover_ref(nmpc, t0=nmpc.dt))  # one node later: shifted
    assert out.T_d == pytest.approx(good.u_pred[1, 0])
    ref = hover_ref(nmpc)
    ref.x_ref[3, 8] = np.inf
    assert nmpc.step(perturbed_state(), ref).status == STATUS_BAD_INPUT
    assert nmpc.step(perturbed_state()[:12], hover_ref(nmpc)).status == STATUS_BAD_INPUT
    wrong_dt = dataclasses.replace(hover_ref(nmpc), dt=0.01)
    assert nmpc.step(perturbed_state(), wrong_dt).status == STATUS_BAD_INPUT
    # and the block still works afterwards
    assert nmpc.step(perturbed_state(), hover_ref(nmpc)).status == STATUS_OK


def test_qp_failure_returns_the_shifted_previous_solution(nmpc, monkeypatch):
    nmpc.reset()
    good = nmpc.step(perturbed_state(), hover_ref(nmpc))

    def broken():
        nmpc._Xo[:] = np.nan
        nmpc._Uo[:] = np.nan

    monkeypatch.setattr(nmpc, "_call", broken)
    out = nmpc.step(good.x_pred[1], hover_ref(nmpc, t0=nmpc.dt))
    assert out.status == STATUS_QP_FAILED
    assert out.T_d == pytest.approx(good.u_pred[1, 0])
    assert np.allclose(out.omega_c_B, good.u_pred[1, 1:])
    assert np.isfinite(out.x_pred).all() and np.isfinite(out.u_pred).all()


def test_codegen_and_uncompiled_paths_agree(nmpc_vm):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not found: no compiled path to compare")
    gcc = Nmpc(dataclasses.replace(P, codegen=True), V)  # from the cache after the first run
    assert gcc.compiled and not nmpc_vm.compiled
    for nm in (gcc, nmpc_vm):
        nm.reset()
    x = perturbed_state()
    for k in range(15):
        ref = hover_ref(gcc, t0=0.01 * k)
        a, b = gcc.step(x, ref), nmpc_vm.step(x, ref)
        assert a.status == b.status == STATUS_OK
        assert np.abs(a.u_pred - b.u_pred).max() < 1e-6
        assert np.abs(a.x_pred - b.x_pred).max() < 1e-6
        # The compiled path hands HPIPM the blocks directly (nmpc_hpipm), the other one
        # through casadi's conic (rows scaled, sparse projections): the same QP up to
        # rounding, which can move an IPM exit test by one iteration on a cold start.
        # (The compiled path reports 0 when the unconstrained optimum was the answer.)
        assert (a.qp_iterations == 0 if gcc.qp_unconstrained
                else abs(a.qp_iterations - b.qp_iterations) <= 1)
        x = simulate(x, np.concatenate([[a.T_d], a.omega_c_B]), 0.01)


def test_unconstrained_solve_is_the_bounded_optimum(nmpc):
    """The compiled HPIPM step's fast path (nmpc_hpipm): where the QP's minimiser
    without the input bounds lies within them, it is returned instead of the IPM's.
    The same closed loop with the fast path off gives the same steps, to the IPM's
    tolerance, and the fast path is taken where no bound is active."""
    if nmpc._direct is None:
        pytest.skip("no compiled HPIPM step")
    fast = nmpc._direct.fast_path
    runs = {}
    try:
        for on in (1, 0):
            fast.value = on
            nmpc.reset()
            x, outs, flags = perturbed_state(), [], []
            for k in range(40):
                outs.append(nmpc.step(x, hover_ref(nmpc, t0=0.01 * k)))
                flags.append(nmpc.qp_unconstrained)
                x = simulate(x, np.concatenate([[outs[-1].T_d], outs[-1].omega_c_B]), 0.01)
            runs[on] = (outs, flags)
    finally:
        fast.value = 1
    (fo, ff), (io, iflags) = runs[1], runs[0]
    assert not any(iflags) and all(o.qp_iterations > 0 for o in io)
    assert sum(ff) >= 30  # the perturbed start may saturate; the recovery does not
    for a, b, unc in zip(fo, io, ff, strict=True):
        assert a.status == b.status == STATUS_OK
        assert (a.qp_iterations == 0) == unc
        assert np.abs(a.u_pred - b.u_pred).max() < 1e-5
        assert np.abs(a.x_pred - b.x_pred).max() < 1e-5


def test_codegen_falls_back_without_a_compiler(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # empty cache: would have to compile
    monkeypatch.setattr(shutil, "which", lambda name: None)
    nm = Nmpc(dataclasses.replace(P, codegen=True), V)
    assert not nm.compiled and nm.so_path is None
    assert not any(tmp_path.rglob("*.so"))
    out = nm.step(hover_state(), hover_ref(nm))
    assert out.status == STATUS_OK and out.T_d == pytest.approx(M * G, rel=1e-6)
