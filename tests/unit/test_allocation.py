"""QP control allocation (eq. 25)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from flightstack.control import allocation as al
from flightstack.params import load_params


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def alloc(params):
    return al.Allocator(params.allocation, params.vehicle)


@pytest.fixture(scope="module")
def alloc_osqp(params):
    return al.Allocator(params.allocation, params.vehicle, fast_path=False)


def _brute_force(alloc: al.Allocator, w: np.ndarray) -> np.ndarray:
    """The QP optimum by enumerating all 3^4 active sets (each bound free / lower / upper)."""
    G, f_min, f_max = alloc.G, alloc.f_min, alloc.f_max
    Q_f = np.diag(load_params().allocation.Q_f)
    R_f = load_params().allocation.R_f
    H, b = G.T @ Q_f @ G + R_f * np.eye(4), G.T @ Q_f @ w
    best, best_u = np.inf, None
    for combo in itertools.product((0, 1, 2), repeat=4):
        c = np.array(combo)
        free = c == 0
        u = np.where(c == 1, f_min, np.where(c == 2, f_max, 0.0))
        if free.any():
            rhs = b[free] - H[np.ix_(free, ~free)] @ u[~free]
            u[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        if np.all(u >= f_min - 1e-12) and np.all(u <= f_max + 1e-12):
            J = u @ H @ u - 2 * b @ u
            if J < best:
                best, best_u = J, u
    return best_u


def _feasible_wrenches(params, n: int, seed: int = 0) -> np.ndarray:
    v = params.vehicle
    rng = np.random.default_rng(seed)
    u = rng.uniform(v.f_min_N + 0.2, v.f_max_N - 0.2, size=(n, 4))
    return u @ v.G.T


def test_feasible_wrench_met_exactly(params, alloc, alloc_osqp):
    """Random feasible wrenches: met to 1e-5 N (the R_f bias, predicted, on yaw), both paths."""
    v, R_f, Q_f = params.vehicle, params.allocation.R_f, np.asarray(params.allocation.Q_f)
    gg = np.array([4.0, 4 * v.d_y_m**2, 4 * v.d_x_m**2, 4 * v.c_tau_m**2])  # diag(G G^T)
    for w in _feasible_wrenches(params, 300):
        for a in (alloc, alloc_osqp):
            out = a.allocate(w[0], w[1:])
            assert out.status == al.STATUS_OK
            assert not out.saturated.any()
            np.testing.assert_allclose(out.wrench_achieved, v.G @ out.u, atol=1e-12)
            np.testing.assert_allclose(out.wrench_unallocated, w - out.wrench_achieved, atol=1e-12)
            # exact up to the bias of the R_f regulariser, R_f |w_i| / (4 Q_i g_i^2):
            # 2.5e-7 T on thrust (< 2e-5 N up to 4 f_max), 1e-4 tau_z on yaw
            assert abs(out.wrench_unallocated[0]) < 2e-5
            assert np.abs(out.wrench_unallocated[1:3]).max() < 1e-6
            bias = R_f * np.abs(w) / (Q_f * gg)
            assert np.all(np.abs(out.wrench_unallocated) <= 1.01 * bias + 1e-8)
        # OSQP (tight tolerances + polish) and the closed-form fast path agree
        np.testing.assert_allclose(
            alloc.allocate(w[0], w[1:]).u, alloc_osqp.allocate(w[0], w[1:]).u, atol=1e-7
        )


def test_infeasible_wrench_is_the_qp_optimum_in_bounds(params, alloc, alloc_osqp):
    """Out-of-reach wrenches: in bounds, the exact QP optimum, saturation and the rest reported."""
    v = params.vehicle
    rng = np.random.default_rng(1)
    W = rng.uniform([0.0, -3.0, -3.0, -0.5], [70.0, 3.0, 3.0, 0.5], size=(300, 4))
    n_sat = 0
    for w in W:
        u_opt = _brute_force(alloc, w)
        for a in (alloc, alloc_osqp):
            out = a.allocate(w[0], w[1:])
            assert out.status == al.STATUS_OK
            assert np.all(out.u >= v.f_min_N) and np.all(out.u <= v.f_max_N)
            np.testing.assert_allclose(out.u, u_opt, atol=1e-6)
            at_bound = np.isclose(u_opt, v.f_min_N, atol=1e-6) | np.isclose(
                u_opt, v.f_max_N, atol=1e-6
            )
            np.testing.assert_array_equal(out.saturated, at_bound)
            np.testing.assert_allclose(out.wrench_unallocated, w - v.G @ out.u, atol=1e-12)
        n_sat += bool(at_bound.any())
    assert n_sat > 150  # the sample really does saturate


def test_saturation_after_capture_reports_unallocated_wrench(params, alloc):
    """Hover with a large roll torque: a rotor at 0 N, the missing torque reported."""
    v = params.vehicle
    T = (v.mass_kg + 0.5) * v.g_m_s2
    out = alloc.allocate(T, np.array([6.0, 0.0, 0.0]))
    np.testing.assert_array_equal(out.saturated, [True, True, False, False])  # rotors 1, 2 at 0 N
    np.testing.assert_allclose(out.u[:2], v.f_min_N)
    assert out.wrench_unallocated[1] > 0.05  # roll torque short
    np.testing.assert_allclose(out.wrench_unallocated[2:], 0.0, atol=1e-9)  # pitch, yaw met
    # Q_f weighs roll (100) above thrust (1): the QP trades extra thrust for roll torque
    assert out.wrench_unallocated[0] < -1.0


@pytest.mark.parametrize(
    "T, tau",
    [
        (np.nan, [0.0, 0.0, 0.0]),
        (20.0, [np.nan, 0.0, 0.0]),
        (np.inf, [0.0, -np.inf, 0.0]),
        (np.nan, [np.nan, np.nan, np.nan]),
    ],
)
def test_bad_input_never_raises(params, alloc, T, tau):
    v = params.vehicle
    out = alloc.allocate(T, np.array(tau))
    assert out.status == al.STATUS_BAD_INPUT
    assert np.all(np.isfinite(out.u))
    assert np.all(out.u >= v.f_min_N) and np.all(out.u <= v.f_max_N)
    if np.isnan(T):  # hover fill for the thrust
        assert out.wrench_achieved[0] == pytest.approx(v.mass_kg * v.g_m_s2)


def test_solver_failure_falls_back_to_clipped_least_squares(params):
    v = params.vehicle
    a = al.Allocator(params.allocation, v, fast_path=False)

    def broken(**_kwargs):
        raise RuntimeError("solver down")

    a._solver.solve = broken
    w = np.array([80.0, 2.0, -1.0, 0.3])
    out = a.allocate(w[0], w[1:])
    assert out.status == al.STATUS_SOLVER_FAILED
    np.testing.assert_allclose(out.u, np.clip(np.linalg.pinv(v.G) @ w, v.f_min_N, v.f_max_N))

    class NanResult:
        x = np.full(4, np.nan)
        y = np.full(4, np.nan)
        info = type("Info", (), {"status_val": 1})()

    a._solver.solve = lambda **_kwargs: NanResult()
    out = a.allocate(20.0, np.zeros(3))
    assert out.status == al.STATUS_SOLVER_FAILED
    assert np.all(np.isfinite(out.u))


def test_summary_is_the_outputs_allocation_fields(params, alloc):
    """summary(solved), the status record's allocation fields as float lists, equals the
    AllocationOutput of the same solve bit for bit (float path, rotors at a bound, OSQP
    and bad input), as the cascade's status view and its record rely on."""
    v = params.vehicle
    rng = np.random.default_rng(3)
    wrenches = list(_feasible_wrenches(params, 200, seed=3))
    wrenches += [np.array([v.mass_kg * v.g_m_s2, *rng.normal(0.0, 3.0, 3)]) for _ in range(200)]
    wrenches += [np.array([0.0, 0.0, 0.0, 0.0]), np.array([4.0 * v.f_max_N, 0.0, 0.0, 0.0]),
                 np.array([np.nan, 0.0, 0.0, 0.0])]
    paths = set()
    for w in wrenches:
        solved = alloc.solve(w[0], w[1:])
        out = alloc.output(solved)
        u, unallocated, saturated = alloc.summary(solved)
        paths.add(type(u) is list)
        np.testing.assert_array_equal(np.asarray(u, dtype=float), out.u)
        np.testing.assert_array_equal(np.asarray(unallocated, dtype=float),
                                      out.wrench_unallocated)
        np.testing.assert_array_equal(np.asarray(saturated, dtype=bool), out.saturated)
        if type(u) is list:
            assert all(type(x) is float for x in unallocated)
            assert all(type(x) is bool for x in saturated)
    assert paths == {True, False}
