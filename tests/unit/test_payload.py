"""Impact (eqs. 8-9, 28-32) and attached mass properties (eqs. 33-34)."""

import numpy as np
import pytest

from protocols.rotation import quat_exp, quat_to_rot
from sitl.airframe import load_airframe
from sitl.payload import attached, impact

AF = load_airframe()
G0 = 9.80665


def _cases(n=200, seed=3):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        m_P = rng.uniform(0.05, 2.0)
        rad = AF.cylinder_radius_m * np.sqrt(rng.uniform())
        ang = rng.uniform(0, 2 * np.pi)
        r = np.array([rad * np.cos(ang), rad * np.sin(ang), 0.0])
        q = quat_exp(rng.normal(0, 0.4, 3))
        v = rng.normal(0, 1.5, 3)
        w = rng.normal(0, 2.0, 3)
        v_P = np.array([0, 0, -rng.uniform(0.5, 6.0)]) + rng.normal(0, 0.3, 3)
        yield m_P, r, q, v, w, v_P


def _apply(m_P, r, q, v, w, v_P):
    res = impact(AF.mass_kg, AF.J_B, m_P, r, q, v, w, v_P)
    return res, v + res.dv_W, w + res.domega_B, res.v_P_after_W


def test_normal_momentum_is_conserved():
    for m_P, r, q, v, w, v_P in _cases():
        res, v1, w1, vP1 = _apply(m_P, r, q, v, w, v_P)
        n_W = quat_to_rot(q) @ res.n_B
        before = AF.mass_kg * v @ n_W + m_P * v_P @ n_W
        after = AF.mass_kg * v1 @ n_W + m_P * vP1 @ n_W
        assert after == pytest.approx(before, abs=1e-12)
        # Total linear momentum too (the impulse is internal to the pair).
        assert AF.mass_kg * v1 + m_P * vP1 == pytest.approx(AF.mass_kg * v + m_P * v_P)


def test_contact_point_normal_velocities_match_after_impact():
    hits = 0
    for m_P, r, q, v, w, v_P in _cases():
        res, v1, w1, vP1 = _apply(m_P, r, q, v, w, v_P)
        if res.impulse_Ns == 0.0:
            continue  # separating already: no impact
        hits += 1
        R = quat_to_rot(q)
        n_W = R @ res.n_B
        v_contact = v1 + R @ np.cross(w1, r)
        assert v_contact @ n_W == pytest.approx(vP1 @ n_W, abs=1e-10)
    assert hits > 150


def test_kinetic_energy_does_not_increase():
    for m_P, r, q, v, w, v_P in _cases():
        _, v1, w1, vP1 = _apply(m_P, r, q, v, w, v_P)
        J = AF.J_B
        ke0 = 0.5 * AF.mass_kg * v @ v + 0.5 * w @ J @ w + 0.5 * m_P * v_P @ v_P
        ke1 = 0.5 * AF.mass_kg * v1 @ v1 + 0.5 * w1 @ J @ w1 + 0.5 * m_P * vP1 @ vP1
        assert ke1 <= ke0 + 1e-12


def test_angular_momentum_about_the_contact_point_is_conserved():
    # The only impulse acts at P: the vehicle's angular momentum about P is unchanged.
    for m_P, r, q, v, w, v_P in _cases(50):
        _, v1, w1, _ = _apply(m_P, r, q, v, w, v_P)
        R = quat_to_rot(q)
        r_W = R @ r

        def L_P(v_, w_, R=R, r_W=r_W):
            return R @ (AF.J_B @ w_) + AF.mass_kg * np.cross(-r_W, v_)

        assert L_P(v1, w1) == pytest.approx(L_P(v, w), abs=1e-12)


def test_paper_drop_figures():
    # 0.5 kg from 0.8 m onto the hovering X650 at (0.2, 0.2) m.
    r = np.array([0.2, 0.2, 0.0])
    v_P = np.array([0, 0, -np.sqrt(2 * G0 * 0.8)])
    res = impact(AF.mass_kg, AF.J_B, 0.5, r, np.array([1.0, 0, 0, 0]), np.zeros(3),
                 np.zeros(3), v_P)
    assert res.impulse_Ns > 0
    assert res.dv_W[2] < 0 and abs(res.dv_W[0]) < 1e-15
    # Payload at +x, +y pushes +x side down (roll right: -x rate... ) and +y side down.
    assert res.domega_B[0] < 0 and res.domega_B[1] > 0
    assert 3.0 < np.linalg.norm(res.domega_B) < 13.0


def test_attached_inertia_is_spd_and_follows_the_parallel_axis_theorem():
    m, J = AF.mass_kg, AF.J_B
    for m_P, r, *_ in _cases(100):
        mp = attached(m, J, m_P, r)
        J_S = mp.J_S_B
        assert np.allclose(J_S, J_S.T)
        assert np.linalg.eigvalsh(J_S).min() > 0
        M, c = mp.mass_kg, mp.r_BM_B
        # Centre of mass by its definition: (m * 0 + m_P r) / (m + m_P).
        assert c == pytest.approx(m_P * r / (m + m_P))

        def shift(mass, d):
            return mass * (d @ d * np.eye(3) - np.outer(d, d))

        # Inertia about the composite CoM, built body by body ...
        J_C = J + shift(m, -c) + shift(m_P, r - c)
        # ... and moved back to B with the parallel-axis theorem gives J_S.
        assert J_C + shift(M, c) == pytest.approx(J_S)


def test_gravity_torque_level_form():
    mp = attached(AF.mass_kg, AF.J_B, 0.5, np.array([0.2, 0.2, 0.0]))
    tau = mp.tau_com_B(np.array([1.0, 0, 0, 0]), G0)
    M = mp.mass_kg
    # Eq. 33 at level attitude: [-r_BM2, r_BM1, 0] (m + m_P) g.
    c = mp.r_BM_B
    assert tau == pytest.approx(np.array([-c[1], c[0], 0.0]) * M * G0)
    assert np.linalg.norm(tau) == pytest.approx(0.5 * G0 * np.hypot(0.2, 0.2))
