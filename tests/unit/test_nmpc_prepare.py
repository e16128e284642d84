"""The RTI preparation between samples changes nothing but when the work is done."""

import numpy as np
import pytest

import flightstack.control.nmpc_hpipm as nh
from flightstack.control.registry import make_controller
from flightstack.control.types import Measurement
from flightstack.params import load_params
from flightstack.trajectory import Circle, Hover
from sitl.airframe import load_airframe
from sitl.config import load_sim_params
from sitl.scenario import Scenario
from sitl.sim import Simulation

AF, SP, P = load_airframe(None), load_sim_params(None), load_params()


def _fly(traj, prepare: bool, name="dca", samples=1200, change_at=None):
    sim = Simulation(AF, SP, Scenario.from_defaults("static", SP.scenario, seed=3))
    c = make_controller(name, P, traj)
    c.prepare(0.0)
    out = []
    for k in range(samples):
        s = sim.sample()
        t_usec = round(s.t * 1e6)
        if change_at is not None and k == change_at:  # a new trajectory after preparing
            c.set_trajectory(Hover(np.array([0.3, 0.0, 2.0])))
        u, st = c.step(Measurement(t_usec * 1e-6, s.p_W, s.q_WB, s.v_W, s.omega_B))
        out.append(np.r_[u, st.T_d_N, st.omega_d_B, st.nmpc_status])
        if prepare:
            c.prepare_next((t_usec + 2000) * 1e-6)
        sim.advance(u)
    return np.array(out)


@pytest.mark.parametrize("traj", [Hover(np.array([0.0, 0.0, 2.0])),
                                  Circle(np.array([0.0, 0.0, 2.0]), 2.0, 1.5)],
                         ids=["hover", "circle"])
@pytest.mark.parametrize("name", ["dca", "l1"])
def test_prepared_steps_are_bit_for_bit_unprepared_ones(traj, name, monkeypatch):
    calls = {"feedback": 0}
    feedback = nh.DirectRti.feedback

    def counted(self):
        calls["feedback"] += 1
        return feedback(self)

    monkeypatch.setattr(nh.DirectRti, "feedback", counted)
    a = _fly(traj, prepare=False, name=name)
    assert calls["feedback"] == 0
    b = _fly(traj, prepare=True, name=name)
    assert np.array_equal(a, b)
    c = make_controller(name, P, traj)
    if c.nmpc.compiled:  # the prepared path was the one taken (1200 samples, NMPC every 5th)
        assert calls["feedback"] >= 230


def test_a_trajectory_changed_after_preparing_is_used_not_the_prepared_one():
    traj = Hover(np.array([0.0, 0.0, 2.0]))
    a = _fly(traj, prepare=False, samples=400, change_at=203)  # after sample 202 prepared 203
    b = _fly(traj, prepare=True, samples=400, change_at=203)
    assert np.array_equal(a, b)


def test_two_controllers_in_one_process_do_not_share_a_preparation():
    """The compiled step's state is static, one per library file: a controller whose
    preparation was overwritten by another one's step redoes the whole step."""
    traj = Hover(np.array([0.0, 0.0, 2.0]))
    alone = _fly(traj, prepare=True, samples=300)
    sims = [Simulation(AF, SP, Scenario.from_defaults("static", SP.scenario, seed=s))
            for s in (3, 11)]
    ctrls = [make_controller("dca", P, traj), make_controller("dca", P, Hover(np.zeros(3)))]
    for c in ctrls:
        c.prepare(0.0)
    out = []
    for _ in range(300):
        for i, (sim, c) in enumerate(zip(sims, ctrls, strict=True)):
            s = sim.sample()
            t_usec = round(s.t * 1e6)
            u, st = c.step(Measurement(t_usec * 1e-6, s.p_W, s.q_WB, s.v_W, s.omega_B))
            if i == 0:
                out.append(np.r_[u, st.T_d_N, st.omega_d_B, st.nmpc_status])
            c.prepare_next((t_usec + 2000) * 1e-6)  # the second one overwrites the first's
            sim.advance(u)
    assert np.array_equal(np.array(out), alone)
