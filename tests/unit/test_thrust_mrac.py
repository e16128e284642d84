"""Thrust MRAC (eqs. 15-17) on the simplified model of Theorem 1."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flightstack.control.thrust_mrac import ThrustMrac
from flightstack.params import load_params

DT = 0.002  # inner-loop step, s


@pytest.fixture(scope="module")
def params():
    return load_params()


def _z_B(t: float) -> np.ndarray:
    """A tilted thrust axis that precesses (exercises all three axes)."""
    tilt = 0.2 * np.sin(0.5 * t)
    return np.array([np.sin(tilt) * np.cos(t), np.sin(tilt) * np.sin(t), np.cos(tilt)])


def _fly(params, m_P: float, seconds: float, thrust_params=None):
    """Theorem 1's plant v' = k_t T_d z_B / (m + m_P) + g_W, hover law on the nominal mass."""
    veh = params.vehicle
    m, g_W = veh.mass_kg, np.array([0.0, 0.0, -veh.g_m_s2])
    mrac = ThrustMrac(thrust_params or params.thrust_mrac, veh)
    p, v = np.array([0.3, -0.2, 0.1]), np.array([0.2, 0.0, -0.3])
    k_t, e_v = [], []
    for k in range(int(round(seconds / DT))):
        z = _z_B(k * DT)
        a_des = -2.0 * v - 1.0 * p  # PD towards the origin, nominal model
        T_d = float(m * (a_des - g_W) @ z)
        out = mrac.step(T_d, z, v, DT)
        acc = out.T_a * z / (m + m_P) + g_W  # T_a = k_t T_d held over the step
        p, v = p + DT * v + 0.5 * DT**2 * acc, v + DT * acc
        k_t.append(out.k_t)
        e_v.append(np.linalg.norm(out.e_v_W))
    return np.array(k_t), np.array(e_v)


def test_zero_error_gives_zero_adaptation(params):
    """Nominal plant (m_P = 0, k_t = 1): v follows v_m exactly, so k_t never moves."""
    k_t, e_v = _fly(params, m_P=0.0, seconds=2.0)
    assert np.all(k_t == params.thrust_mrac.k_t_init)
    assert e_v.max() < 1e-9


def test_first_sample_starts_on_measured_velocity(params):
    mrac = ThrustMrac(params.thrust_mrac, params.vehicle)
    v0 = np.array([1.0, -2.0, 0.5])
    out = mrac.step(20.0, np.array([0.0, 0.0, 1.0]), v0, DT)
    np.testing.assert_array_equal(out.v_m_W, v0)
    np.testing.assert_array_equal(out.e_v_W, np.zeros(3))
    assert out.T_a == pytest.approx(params.thrust_mrac.k_t_init * 20.0)


def test_unknown_payload_k_t_converges(params):
    """Theorem 1: e_v -> 0 and k_t -> (m + m_P)/m (within 5 %) for m_P = 0.5 kg."""
    m = params.vehicle.mass_kg
    k_star = (m + 0.5) / m
    k_t, e_v = _fly(params, m_P=0.5, seconds=10.0)
    assert k_t[0] == params.thrust_mrac.k_t_init
    assert abs(k_t[-1] / k_star - 1.0) < 0.05
    last_s = int(1.0 / DT)
    assert np.all(np.abs(k_t[-last_s:] / k_star - 1.0) < 0.05)
    assert e_v[-last_s:].max() < 1e-3
    assert e_v.max() > 1e-2  # the payload did make an error first
    # sign of eq. 17: a heavier vehicle must raise k_t, not lower it
    assert k_t[int(0.05 / DT)] > params.thrust_mrac.k_t_init


def test_projection_keeps_k_t_in_bounds(params):
    """A payload needing k_t* = 4 > k_t_max: k_t stops at the bound, never beyond."""
    m = params.vehicle.mass_kg
    k_t, _ = _fly(params, m_P=3.0 * m, seconds=3.0)
    assert k_t.max() <= params.thrust_mrac.k_t_max
    assert k_t[-1] == pytest.approx(params.thrust_mrac.k_t_max)
    # and from below: a lighter vehicle than k_t_min allows
    low = dataclasses.replace(params.thrust_mrac, k_t_min=0.9)
    k_t, _ = _fly(params, m_P=-0.5 * m, seconds=3.0, thrust_params=low)
    assert k_t.min() >= 0.9
    assert k_t[-1] == pytest.approx(0.9)


def test_nan_input_does_not_poison_state(params):
    mrac = ThrustMrac(params.thrust_mrac, params.vehicle)
    z = np.array([0.0, 0.0, 1.0])
    mrac.step(18.0, z, np.zeros(3), DT)
    mrac.step(18.0, z, np.array([0.0, 0.0, -0.5]), DT)
    k_before, vm_before = mrac.k_t, mrac.v_m_W.copy()
    out = mrac.step(18.0, z, np.array([np.nan, 0.0, 0.0]), DT)
    assert np.isfinite(out.T_a)
    assert mrac.k_t == k_before
    np.testing.assert_array_equal(mrac.v_m_W, vm_before)
    mrac.reset()
    assert mrac.k_t == params.thrust_mrac.k_t_init
