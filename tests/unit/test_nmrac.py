"""Euler-angle NMRAC baseline (control/nmrac.py): its pieces, and the sitl closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.control.base import Controller
from flightstack.control.nmrac import (
    STATUS_NONFINITE,
    STATUS_OK,
    STATUS_SINGULAR,
    Nmrac,
    euler_rates,
    euler_W,
    euler_W_dot,
    euler_zyx,
    regressor,
)
from flightstack.control.types import Measurement
from flightstack.params import load_params
from flightstack.trajectory import Hover
from protocols.rotation import quat_to_rot, tilt_angle
from sitl.airframe import load_airframe
from sitl.config import load_sim_params
from sitl.payload import attached
from sitl.scenario import PayloadDrop, Scenario
from sitl.sim import Simulation

P = load_params()
V = P.vehicle
AF = load_airframe()
SP = load_sim_params()
G0 = V.g_m_s2
P0 = np.array([0.0, 0.0, SP.scenario.altitude_m])


def _rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def _ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _euler_R(eta):
    return _rz(eta[2]) @ _ry(eta[1]) @ _rx(eta[0])


# -- pieces --------------------------------------------------------------------------


def test_euler_angles_and_the_kinematics_matrix():
    rng = np.random.default_rng(0)
    for _ in range(20):
        eta = rng.uniform([-3, -1.4, -3], [3, 1.4, 3])
        assert euler_zyx(_euler_R(eta)) == pytest.approx(eta, abs=1e-12)
        omega = rng.normal(size=3)
        eta_dot = euler_rates(eta, omega)
        assert euler_W(eta) @ eta_dot == pytest.approx(omega, abs=1e-12)
        # omega_B from the attitude's derivative: skew(omega) = R^T R'
        h = 1e-6
        Rp, Rm = _euler_R(eta + h * eta_dot), _euler_R(eta - h * eta_dot)
        S = _euler_R(eta).T @ (Rp - Rm) / (2 * h)
        assert [S[2, 1], S[0, 2], S[1, 0]] == pytest.approx(omega, abs=1e-6)
        Wd = (euler_W(eta + h * eta_dot) - euler_W(eta - h * eta_dot)) / (2 * h)
        assert euler_W_dot(eta, eta_dot) == pytest.approx(Wd, abs=1e-6)
    # the documented singularity: det W = cos(theta)
    eta = np.array([0.3, 0.2, -1.0])
    assert np.linalg.det(euler_W(eta)) == pytest.approx(math.cos(0.2))


def test_regressor_reproduces_the_rigid_body_torque():
    """Y theta = J alpha + omega x J omega - c x g_B (tau_CoM of sitl's eq. 33 is c x g_B)."""
    rng = np.random.default_rng(1)
    mp = attached(V.mass_kg, V.J_B, 0.5, np.array([0.2, 0.2, 0.0]))
    J = mp.J_S_B
    c = mp.mass_kg * mp.r_BM_B  # = m_P r_BP
    theta = np.array([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[1, 2], J[0, 2], c[0], c[1]])
    for _ in range(10):
        alpha, omega = rng.normal(size=3), rng.normal(size=3)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        g_B = quat_to_rot(q).T @ np.array([0, 0, -G0])
        expect = J @ alpha + np.cross(omega, J @ omega) - mp.tau_com_B(q, G0)
        assert regressor(alpha, omega, g_B) @ theta == pytest.approx(expect, abs=1e-12)


def test_reference_model_is_the_exact_discretisation():
    """(N-5) stepped by the precomputed matrix exponential vs. a fine RK4."""
    c = Nmrac(P, Hover(P0))
    kp, kd = P.nmrac.K_p_att[0], P.nmrac.K_d_att[0]
    x = np.array([0.0, 0.0])
    h = c.inner_dt / 100
    for _ in range(100):
        def f(y):
            return np.array([y[1], -kd * y[1] - kp * (y[0] - 1.0)])
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = c._Ad[0] @ np.zeros(2) + c._Bd[0] * 1.0  # noqa: SLF001
    assert step == pytest.approx(x, rel=1e-9, abs=1e-12)


# -- sitl closed loop ----------------------------------------------------------------


def _fly(ctrl, seconds, payload=None, kind="static", seed=0, stop_on_failure=True):
    sc = Scenario.from_defaults(kind, SP.scenario, payload=payload, seed=seed)
    sim = Simulation(AF, SP, sc)
    e_p, tilt, codes = [], [], []
    for _ in range(round(seconds * SP.physics.sample_rate_hz)):
        s = sim.sample()
        u, st = ctrl.step(Measurement(s.t, s.p_W, s.q_WB, s.v_W, s.omega_B))
        assert u.shape == (4,) and np.isfinite(u).all()
        assert (u >= V.f_min_N - 1e-9).all() and (u <= V.f_max_N + 1e-9).all()
        tr = sim.truth()
        e_p.append(tr.p_W - st.p_ref_W)
        tilt.append(tilt_angle(tr.q_WB))
        codes.append(st.nmpc_status)
        failed = sim.diverged or tilt[-1] > np.pi / 2 or np.linalg.norm(e_p[-1]) > 5.0
        if failed and stop_on_failure:
            break  # the closed loop marks the run failed
        sim.advance(u)
    return np.array(e_p), np.array(tilt), np.array(codes), st, sim


def test_hover_holds_within_2_cm():
    ctrl = Nmrac(P, Hover(P0))
    assert isinstance(ctrl, Controller) and ctrl.name == "nmrac"
    e_p, _, codes, st, _ = _fly(ctrl, 3.0)
    assert np.linalg.norm(e_p, axis=1).max() < 0.02
    assert (codes == STATUS_OK).all()
    assert st.k_t == pytest.approx(1.0, abs=0.02)
    assert st.gamma.shape == (8,) and np.isfinite(st.gamma).all()


def test_step_of_half_a_metre_is_tracked():
    ctrl = Nmrac(P, Hover(P0 + np.array([0.5, 0.0, 0.5])))  # 0.5 m forward and up
    e_p, tilt, _, _, _ = _fly(ctrl, 3.0)
    err = np.linalg.norm(e_p, axis=1)
    assert err[0] == pytest.approx(np.sqrt(0.5), abs=0.01)
    t_settle = np.argmax(err < 0.05) / 500.0
    assert 0.3 < t_settle < 1.5  # reaches within 5 cm in about a second
    assert err[round(2.0 * 500):].max() < 0.01
    assert e_p[:, 0].max() < 0.1 and e_p[:, 2].max() < 0.1  # overshoot (p past p_ref) < 20 %
    assert tilt.max() < P.nmrac.tilt_max_rad + 0.05


def test_payload_capture_is_survived_and_identified():
    """0.5 kg from 0.8 m at (0.2, 0.2) m: bounded, m_hat -> m + m_P, tau_CoM estimated."""
    drop = PayloadDrop(0.5, 0.8, 1.0, (0.2, 0.2))
    ctrl = Nmrac(P, Hover(P0))
    e_p, tilt, codes, st, sim = _fly(ctrl, 5.0, payload=drop)
    assert sim.t == pytest.approx(5.0)  # not failed: ran to the end
    err = np.linalg.norm(e_p, axis=1)
    assert err.max() < 0.6 and err[-500:].max() < 0.03
    assert tilt.max() < np.radians(45)
    assert st.k_t == pytest.approx((V.mass_kg + 0.5) / V.mass_kg, rel=0.02)
    tau_com = 0.5 * G0 * np.array([-0.2, 0.2])  # m_P g [-r_2, r_1]
    assert st.gamma[6:] == pytest.approx(tau_com, rel=0.1)


def test_heavy_payload_reports_failure_without_exceptions():
    """An impact the airframe cannot take (2 kg from 2 m at the rotor): it flips. Stepping on
    through the tumble (pitch crosses +-90 deg, Euler rates blow up) never raises and every
    command stays finite and in the rotor range (_fly checks each one); the closed loop's own
    tilt criterion is what marks the run failed."""
    drop = PayloadDrop(2.0, 2.0, 0.5, (0.2, 0.2))
    ctrl = Nmrac(P, Hover(P0))
    e_p, tilt, codes, st, sim = _fly(ctrl, 2.0, payload=drop, stop_on_failure=False)
    assert tilt.max() > np.pi / 2  # failed, seen by the loop
    assert len(tilt) == 1000  # and nothing stopped the controller
    assert set(np.unique(codes)) <= {STATUS_OK, STATUS_SINGULAR, STATUS_NONFINITE}


def test_nan_measurement_gives_finite_commands_and_recovers():
    ctrl = Nmrac(P, Hover(P0))
    ok = Measurement(0.0, P0.copy(), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    u0, _ = ctrl.step(ok)
    theta0, m0 = ctrl.theta.copy(), ctrl.m_hat
    bad = Measurement(0.002, np.array([np.nan, 0, 2.0]), np.array([1.0, 0, 0, 0]),
                      np.zeros(3), np.array([np.inf, 0, 0]))
    u, st = ctrl.step(bad)
    assert np.isfinite(u).all() and st.nmpc_status == STATUS_NONFINITE
    assert u.sum() == pytest.approx(V.mass_kg * G0, rel=1e-6)  # hover-ish
    assert ctrl.theta == pytest.approx(theta0) and ctrl.m_hat == m0  # state untouched
    u2, st2 = ctrl.step(Measurement(0.004, P0.copy(), np.array([1.0, 0, 0, 0]),
                                    np.zeros(3), np.zeros(3)))
    assert st2.nmpc_status == STATUS_OK and u2 == pytest.approx(u0, abs=1e-6)


def test_singular_pitch_gives_hover_commands_not_an_exception():
    """theta = 90 deg: W(eta) is singular (the baseline's weakness); the step must not raise."""
    ctrl = Nmrac(P, Hover(P0))
    ctrl.step(Measurement(0.0, P0.copy(), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3)))
    q = np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])  # pitch +90 deg
    u, st = ctrl.step(Measurement(0.002, P0.copy(), q, np.zeros(3), np.array([0.0, 1.0, 0.0])))
    assert st.nmpc_status == STATUS_SINGULAR
    assert np.isfinite(u).all() and (u >= V.f_min_N).all() and (u <= V.f_max_N).all()
    # near (not at) the singularity the law runs, and its commands stay bounded
    q = np.array([math.cos(0.78), 0.0, math.sin(0.78), 0.0])  # pitch 89.4 deg
    u, st = ctrl.step(Measurement(0.004, P0.copy(), q, np.zeros(3), np.array([0.0, 1.0, 0.0])))
    assert np.isfinite(u).all() and (u >= V.f_min_N).all() and (u <= V.f_max_N).all()
