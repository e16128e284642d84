"""Angular-rate MRAC (eqs. 18-24) on the simplified model of Theorem 2."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flightstack.control.rate_mrac import RateMrac, gamma_of, varphi_T
from flightstack.params import load_params

DT = 0.002  # inner-loop step, s
TAU_COM = np.array([-0.98, 0.98, 0.0])  # m_P g r for 0.5 kg at (0.2, 0.2) m, N m


@pytest.fixture(scope="module")
def params():
    return load_params()


def _J_S(params) -> np.ndarray:
    """Inertia with the payload attached: differs from nominal on and off the diagonal."""
    return params.vehicle.J_B + np.array([[0.02, -0.01, 0.0], [-0.01, 0.02, 0.0], [0.0, 0.0, 0.04]])


def _omega_d(t: float) -> np.ndarray:
    return np.array(
        [
            1.0 * np.sin(2 * np.pi * 0.5 * t),
            0.8 * np.sin(2 * np.pi * 0.7 * t + 1.0),
            0.5 * np.sin(2 * np.pi * 0.3 * t),
        ]
    )


def _fly(params, seconds: float, rate_params=None, omega0=None, freeze=False):
    """Theorem 2's plant J_S omega' = tau_a + tau_CoM (tau_a held over each step)."""
    mrac = RateMrac(rate_params or params.rate_mrac, params.vehicle)
    J_inv = np.linalg.inv(_J_S(params))
    omega = np.zeros(3) if omega0 is None else np.asarray(omega0, dtype=float)
    K_omega = np.asarray(mrac.K_omega)
    omega_ideal = omega.copy()  # the rate loop the NMPC assumes: omega' = K_omega (omega_d - omega)
    e, gam, track = [], [], []
    for k in range(int(round(seconds / DT))):
        w_d = _omega_d(k * DT)
        out = mrac.step(w_d, omega, DT, freeze=freeze)
        omega = omega + DT * J_inv @ (out.tau_a_B + TAU_COM)
        omega_ideal = omega_ideal - np.expm1(-K_omega * DT) * (w_d - omega_ideal)
        e.append(np.linalg.norm(out.e_omega_B))
        gam.append(out.gamma)
        track.append(np.linalg.norm(omega - omega_ideal))
    return mrac, np.array(e), np.array(gam), np.array(track)


def test_varphi_reproduces_J_phi_plus_torque():
    """Eq. 21 as printed: varphi^T gamma = J phi + [tau1, tau2, 0] for a symmetric J."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        A = rng.normal(size=(3, 3))
        J = A @ A.T + np.eye(3)
        tau = rng.normal(size=3)
        tau[2] = 0.0
        phi = rng.normal(size=3)
        np.testing.assert_allclose(varphi_T(phi) @ gamma_of(J, tau), J @ phi + tau, atol=1e-12)


def test_zero_error_gives_zero_adaptation(params):
    """omega = omega_m = omega_d: phi = 0 and e = 0, so gamma stays gamma_0 (and omega_m still)."""
    mrac = RateMrac(params.rate_mrac, params.vehicle)
    w = np.array([0.3, -0.2, 0.1])
    for _ in range(500):
        out = mrac.step(w, w, DT)
    np.testing.assert_array_equal(out.gamma, mrac.gamma_0)
    np.testing.assert_array_equal(mrac.gamma, mrac.gamma_0)
    np.testing.assert_array_equal(out.omega_m_B, w)
    np.testing.assert_array_equal(out.tau_a_B, -varphi_T(np.zeros(3)) @ mrac.gamma_0)


def test_tracks_and_learns_gravity_torque(params):
    """Theorem 2 with J_S != nominal and tau_CoM: e_omega -> small, tau estimates -> truth."""
    mrac, e, gam, track = _fly(params, seconds=10.0)
    last = int(2.0 / DT)
    assert e[int(0.3 / DT)] > 0.1  # the unknown torque did make an error first
    assert e[-last:].max() < 0.05
    # omega follows the first-order rate model of the NMPC (eq. 12), 1 rad/s amplitudes
    assert track[-last:].max() < 0.1  # (frozen gamma: 1.3, test below)
    lo, hi = np.asarray(params.rate_mrac.gamma_min), np.asarray(params.rate_mrac.gamma_max)
    assert np.all(gam >= lo) and np.all(gam <= hi)
    tau_hat = gam[-int(1.0 / DT) :, 6:8].mean(axis=0)
    np.testing.assert_allclose(tau_hat, TAU_COM[:2], rtol=0.05)


def test_without_adaptation_the_offset_stays(params):
    """The same flight with gamma frozen: the torque offset is not learnt, the error stays."""
    _, e, gam, track = _fly(params, seconds=3.0, freeze=True)
    assert np.all(gam == gam[0])
    assert e[-int(1.0 / DT) :].mean() > 0.1
    assert track[-int(1.0 / DT) :].max() > 0.5


def test_gamma_bounded_under_impact(params):
    """A 10 rad/s rate jump with fast adaptation: every entry held in [gamma_min, gamma_max]."""
    fast = dataclasses.replace(params.rate_mrac, Gamma_omega=(0.5,) * 6 + (50.0, 50.0))
    _, _, gam, _ = _fly(params, seconds=1.0, rate_params=fast, omega0=[10.0, -8.0, 3.0])
    lo, hi = np.asarray(fast.gamma_min), np.asarray(fast.gamma_max)
    assert np.all(gam >= lo) and np.all(gam <= hi)
    assert np.any(np.isclose(gam, lo) | np.isclose(gam, hi))  # a bound was really hit


def test_e_modification_pulls_towards_nominal(params):
    """With no adaptive term, e-mod decays gamma to gamma_0, not to zero (deviation 1)."""
    no_adapt = dataclasses.replace(params.rate_mrac, Gamma_omega=(0.0,) * 8, mu=5.0)
    mrac = RateMrac(no_adapt, params.vehicle)
    mrac.delta_gamma = np.array([0.03, -0.01, 0.05, 0.01, -0.01, 0.005, 2.0, -1.0])
    mrac.step(np.zeros(3), np.zeros(3), DT)  # omega_m = 0
    for _ in range(5000):
        mrac.step(np.zeros(3), np.array([1.0, 0.0, 0.0]), DT)  # e_omega -> 0.4 rad/s
    np.testing.assert_allclose(mrac.gamma, mrac.gamma_0, atol=1e-4)
    assert mrac.gamma[0] > 0.04  # J11 near nominal 0.045, far from 0


def test_reference_model_starts_on_measurement_and_nan_is_skipped(params):
    mrac = RateMrac(params.rate_mrac, params.vehicle)
    w0 = np.array([2.0, -1.0, 0.5])
    out = mrac.step(np.zeros(3), w0, DT)
    np.testing.assert_array_equal(out.omega_m_B, w0)
    np.testing.assert_array_equal(out.e_omega_B, np.zeros(3))
    g_before, wm_before = mrac.gamma.copy(), mrac.omega_m_B.copy()
    mrac.step(np.zeros(3), np.array([np.nan, 0.0, 0.0]), DT)
    np.testing.assert_array_equal(mrac.gamma, g_before)
    np.testing.assert_array_equal(mrac.omega_m_B, wm_before)
    mrac.reset()
    np.testing.assert_array_equal(mrac.gamma, mrac.gamma_0)
