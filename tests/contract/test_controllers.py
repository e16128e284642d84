"""Every controller meets the same interface (rotorpy-style contract test)."""

import dataclasses

import numpy as np
import pytest

from flightstack.control.base import Controller, ControlStatus
from flightstack.control.registry import CONTROLLERS, make_controller
from flightstack.control.types import Measurement
from flightstack.params import load_params
from flightstack.trajectory import Circle, Hover

PARAMS = load_params()
V = PARAMS.vehicle


def _meas(t, p=(0, 0, 2.0), q=(1, 0, 0, 0), v=(0, 0, 0), w=(0, 0, 0)):
    return Measurement(t, np.array(p, float), np.array(q, float), np.array(v, float),
                       np.array(w, float))


@pytest.fixture(scope="module", params=CONTROLLERS)
def controller(request):
    return make_controller(request.param, PARAMS, Hover(np.array([0.0, 0.0, 2.0])))


def test_controller_meets_the_protocol(controller):
    assert isinstance(controller, Controller)
    assert controller.name in CONTROLLERS


def test_step_returns_bounded_commands_and_a_full_status(controller):
    controller.reset()
    controller.prepare(0.0)
    u0, _ = controller.step(_meas(0.0, p=(0.0, 0.0, 2.0)))
    # At hover on the reference the collective thrust is near m g.
    assert u0.sum() == pytest.approx(V.mass_kg * V.g_m_s2, rel=0.1)
    for k in range(1, 20):
        u, st = controller.step(_meas(k * 0.002, p=(0.1, -0.1, 1.9)))
        assert u.shape == (4,) and np.isfinite(u).all()
        assert (u >= V.f_min_N - 1e-9).all() and (u <= V.f_max_N + 1e-9).all()
        assert isinstance(st, ControlStatus)
        assert st.t == pytest.approx(k * 0.002)
        for f in dataclasses.fields(ControlStatus):
            assert hasattr(st, f.name)
        assert st.u_rotor_N.shape == (4,) and st.saturated.shape == (4,)
        assert st.gamma.shape == (8,) and st.e_v_W.shape == (3,) and st.e_omega_B.shape == (3,)
        assert st.p_ref_W == pytest.approx([0, 0, 2.0])


def test_nan_measurements_never_raise_and_give_finite_commands(controller):
    controller.reset()
    controller.step(_meas(0.0))
    u, st = controller.step(_meas(0.002, p=(np.nan, 0, 2.0), w=(np.inf, 0, 0)))
    assert np.isfinite(u).all()
    assert (u >= V.f_min_N - 1e-9).all() and (u <= V.f_max_N + 1e-9).all()
    u, st = controller.step(_meas(0.004))
    assert np.isfinite(u).all()


def test_landed_holds_adaptation_at_its_start(controller):
    controller.reset()
    controller.prepare(0.0)
    controller.set_landed(True)
    for k in range(50):  # on the ground, a hover reference 2 m up: large errors
        u, st = controller.step(_meas(k * 0.002, p=(0, 0, 0.0)))
    if not np.isnan(st.k_t):
        assert st.k_t == pytest.approx(PARAMS.thrust_mrac.k_t_init)
    controller.set_landed(False)
    u, st = controller.step(_meas(0.1, p=(0, 0, 0.0)))
    assert np.isfinite(u).all()


def test_trajectory_can_be_changed(controller):
    controller.reset()
    controller.set_trajectory(Circle(np.array([0.0, 0.0, 2.0]), 2.0, 1.5))
    u, st = controller.step(_meas(0.0, p=(2.0, 0.0, 2.0), v=(0, 1.5, 0)))
    assert st.p_ref_W == pytest.approx([2.0, 0.0, 2.0])
    assert st.v_ref_W == pytest.approx([0.0, 1.5, 0.0])
    controller.set_trajectory(Hover(np.array([0.0, 0.0, 2.0])))


def test_unknown_controller_is_refused():
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("pid", PARAMS, Hover(np.zeros(3)))
