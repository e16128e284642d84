"""Rigid body, rotor lag and the integrator (eqs. 1-7)."""

import numpy as np
import pytest

from sitl import dynamics as dyn
from sitl.airframe import load_airframe
from sitl.config import load_sim_params
from sitl.payload import attached, unloaded
from sitl.scenario import Scenario, circle_state
from sitl.sim import Simulation

G0 = 9.80665
AF = load_airframe()
SP = load_sim_params()


def _stepper(model="paper", h=0.0005, mass=None):
    s = dyn.Stepper(model, h)
    m = mass or unloaded(AF.mass_kg, AF.J_B)
    dyn.pack_params(m.mass_kg, m.J_S_B, m.r_BM_B, AF.d_x_m, AF.d_y_m, AF.c_tau_m,
                    AF.sigma_a_s, G0, model, out=s.P)
    return s


_DEFAULT = object()


def _sim(kind="static", payload=_DEFAULT, **kw):
    if payload is not _DEFAULT:
        kw["payload"] = payload
    sc = Scenario.from_defaults(kind, SP.scenario, **kw)
    return Simulation(AF, SP, sc)


def test_hover_equilibrium_holds_for_10_s():
    sim = _sim(payload=None)
    p0 = sim.truth().p_W
    u = np.full(4, AF.mass_kg * G0 / 4)
    for _ in range(5000):
        sim.advance(u)
    tr = sim.truth()
    assert tr.t == pytest.approx(10.0)
    assert np.linalg.norm(tr.p_W - p0) < 1e-9
    assert np.linalg.norm(tr.v_W) < 1e-9 and np.linalg.norm(tr.omega_B) < 1e-9


def test_free_fall_matches_closed_form():
    s = _stepper()
    s.x[dyn.Q_WB] = [1, 0, 0, 0]
    s.x[dyn.P_W] = [0, 0, 100.0]
    s.x[dyn.V_W] = [1.0, -2.0, 3.0]
    n = 4000  # 2 s, rotors off
    for _ in range(n):
        s.step()
    t = n * 0.0005
    expect = np.array([1.0 * t, -2.0 * t, 100.0 + 3.0 * t - 0.5 * G0 * t * t])
    assert np.allclose(s.x[dyn.P_W], expect, atol=1e-9)


def test_payload_falls_as_the_closed_form_and_hits_at_t_impact():
    sim = _sim()  # default drop: 0.5 kg from 0.8 m at 3.0 s
    u = np.full(4, AF.mass_kg * G0 / 4)
    h = SP.scenario.drop_height_m
    t_rel = 3.0 - np.sqrt(2 * h / G0)
    z_contact = sim.truth().p_W[2]
    seen = 0
    while sim.t < 3.0 - 1e-9:
        sim.advance(u)
        tr = sim.truth()
        if tr.payload_state == "falling":
            tf = tr.t - t_rel
            assert tr.payload_p_W[2] == pytest.approx(z_contact + h - 0.5 * G0 * tf * tf, abs=1e-9)
            assert tr.payload_p_W[:2] == pytest.approx([0.2, 0.2], abs=1e-9)
            seen += 1
    assert seen > 100
    ev = sim.impact_event
    assert ev is not None and ev.t == pytest.approx(3.0)
    assert sim.truth().payload_state == "attached"
    # Speed just before contact: sqrt(2 g h).
    v_before = ev.result.v_P_after_W[2] - ev.result.impulse_Ns / 0.5  # undo eq. 29
    assert -v_before == pytest.approx(np.sqrt(2 * G0 * h), rel=1e-9)


@pytest.mark.parametrize("model", dyn.MODELS)
def test_quaternion_norm_stays_one_while_tumbling(model):
    rng = np.random.default_rng(1)
    s = _stepper(model, mass=attached(AF.mass_kg, AF.J_B, 0.5, np.array([0.2, 0.2, 0])))
    s.x[dyn.Q_WB] = [1, 0, 0, 0]
    for k in range(20000):  # 10 s with random commands changed every 2 ms
        if k % 4 == 0:
            s.u[:] = rng.uniform(0, AF.f_max_N, 4)
        s.step()
    q = s.x[dyn.Q_WB]
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    assert np.linalg.norm(s.x[dyn.OMEGA_B]) > 1.0  # it really tumbled


@pytest.mark.parametrize("model", dyn.MODELS)
def test_rk4_error_falls_16x_when_the_step_halves(model):
    mass = attached(AF.mass_kg, AF.J_B, 0.5, np.array([0.2, 0.2, 0]))

    def run(h, T=0.4):
        s = _stepper(model, h, mass)
        s.x[dyn.Q_WB] = [np.cos(0.2), np.sin(0.2), 0, 0]
        s.x[dyn.OMEGA_B] = [2.0, -1.0, 0.5]
        s.x[dyn.F_ROT] = [3.0, 6.0, 9.0, 5.0]
        s.u[:] = [8.0, 4.0, 6.0, 7.0]
        for _ in range(round(T / h)):
            s.step()
        return s.x.copy()

    ref = run(0.004 / 32)
    e1 = np.linalg.norm(run(0.004) - ref)
    e2 = np.linalg.norm(run(0.002) - ref)
    assert 12.0 < e1 / e2 < 20.0, (e1, e2)


def test_rotor_step_reaches_63_percent_at_sigma_a():
    s = _stepper()
    s.x[dyn.Q_WB] = [1, 0, 0, 0]
    s.u[:] = 10.0
    for _ in range(round(AF.sigma_a_s / 0.0005)):
        s.step()
    assert s.x[dyn.F_ROT] == pytest.approx(10.0 * (1 - np.exp(-1)), rel=1e-6)


def test_commands_are_held_clipped_and_nan_safe():
    sim = _sim(payload=None)
    sim.set_command([np.nan, -5.0, 1e6, 3.0])
    assert sim.truth().u_rotor.tolist() == [AF.f_min_N, AF.f_min_N, AF.f_max_N, 3.0]


def test_dynamic_scenario_starts_on_the_circle():
    sim = _sim("dynamic", payload=None)
    tr = sim.truth()
    r, s = SP.scenario.circle_radius_m, SP.scenario.circle_speed_m_s
    c = np.array([0.0, 0.0, SP.scenario.altitude_m])
    assert np.linalg.norm(tr.p_W - c) == pytest.approx(r)
    assert np.linalg.norm(tr.v_W) == pytest.approx(s)
    a = sim.stepper.derivative()[dyn.V_W]
    assert a == pytest.approx(-(s * s / r) * (tr.p_W - c) / r, abs=1e-9)
    # Flatness body rate: attitude kinematics along the circle.
    p1, q1, *_ = circle_state(c, r, s, 1e-3, AF.mass_kg, G0)
    for _ in range(2):
        sim.advance(n_steps=1)
    assert np.allclose(sim.truth().q_WB, q1, atol=1e-6)


def _derivs(model, x, u, mass):
    s = _stepper(model, mass=mass)
    s.x[:] = x
    s.u[:] = u
    return s.derivative()


def test_paper_and_rigid_models_agree_near_hover_and_part_in_a_fast_circle():
    """Loaded vehicle (0.5 kg at (0.2, 0.2) m). Near hover the two models agree to
    within 1 % of the acceleration scale; on a 2 m circle at 4 m/s (1.6 g sideways)
    they part by tens of percent in angular acceleration: the coupling terms the
    paper drops (omega x (omega x c), alpha x c, c x T e3) are no longer small."""
    r_BP = np.array([0.2, 0.2, 0.0])
    mass = attached(AF.mass_kg, AF.J_B, 0.5, r_BP)
    M = mass.mass_kg
    # Near hover: level, small rate, thrust balancing gravity and its torque.
    Gi = np.linalg.pinv(AF.G)
    tau_com = mass.tau_com_B(np.array([1.0, 0, 0, 0]), G0)
    f_hover = Gi @ np.concatenate([[M * G0], -tau_com])
    x = np.zeros(dyn.NX)
    x[dyn.Q_WB] = [1, 0, 0, 0]
    x[dyn.OMEGA_B] = [0.05, -0.05, 0.02]
    x[dyn.F_ROT] = f_hover
    dp, dr = _derivs("paper", x, f_hover, mass), _derivs("rigid", x, f_hover, mass)
    assert np.linalg.norm(dp[dyn.V_W] - dr[dyn.V_W]) < 0.01 * G0
    assert np.linalg.norm(dp[dyn.OMEGA_B] - dr[dyn.OMEGA_B]) < 0.05  # rad/s^2
    # Fast circle: r = 2 m, 4 m/s.
    p, q, v, w, T = circle_state(np.zeros(3), 2.0, 4.0, 0.0, M, G0)
    x[dyn.P_W], x[dyn.Q_WB], x[dyn.V_W], x[dyn.OMEGA_B] = p, q, v, w
    g_B = np.linalg.inv(dyn_rot(q)) @ np.array([0, 0, -G0])
    f_c = Gi @ np.concatenate([[T], -np.cross(mass.r_BM_B, M * g_B)])
    x[dyn.F_ROT] = f_c
    dp, dr = _derivs("paper", x, f_c, mass), _derivs("rigid", x, f_c, mass)
    d_alpha = np.linalg.norm(dp[dyn.OMEGA_B] - dr[dyn.OMEGA_B])
    d_acc = np.linalg.norm(dp[dyn.V_W] - dr[dyn.V_W])
    print(f"fast circle: |d alpha| = {d_alpha:.3f} rad/s^2, |d a| = {d_acc:.3f} m/s^2")
    assert d_alpha > 1.0


def dyn_rot(q):
    from protocols.rotation import quat_to_rot

    return quat_to_rot(q)


def test_idle_vehicle_rests_on_the_ground_and_lifts_off_with_thrust():
    sim = _sim("idle", payload=None)
    for _ in range(500):
        sim.advance(np.zeros(4))
    tr = sim.truth()
    assert sim.on_ground and tr.p_W == pytest.approx(np.zeros(3))
    assert np.linalg.norm(tr.v_W) == 0.0
    for _ in range(250):  # 0.5 s at 1.3 x weight
        sim.advance(np.full(4, 1.3 * AF.mass_kg * G0 / 4))
    assert sim.truth().p_W[2] > 0.1
    for _ in range(1500):  # rotors off: falls back and rests
        sim.advance(np.zeros(4))
    assert sim.on_ground and sim.touchdowns and sim.touchdowns[-1][1] > 0.5
