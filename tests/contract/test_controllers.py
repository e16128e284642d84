"""Every controller meets the same interface (rotorpy-style contract test)."""

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from flightstack.control.base import Controller, ControllerBase, ControlStatus
from flightstack.control.registry import CONTROLLERS, make_controller
from flightstack.control.types import Measurement
from flightstack.params import load_params
from flightstack.trajectory import Circle, Hover
from protocols import messages as msgs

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


def _declared(proto) -> set[str]:
    names = set(getattr(proto, "__annotations__", {}))
    names |= {n for n, v in vars(proto).items() if callable(v) and not n.startswith("_")}
    return names


def test_the_protocol_declares_everything_the_node_uses_of_a_controller():
    node = Path(__file__).resolve().parents[2] / "flightstack" / "node.py"
    used = set()
    for n in ast.walk(ast.parse(node.read_text())):
        if not isinstance(n, ast.Attribute):
            continue
        v = n.value
        on_controller = (isinstance(v, ast.Attribute) and v.attr == "controller"
                         and isinstance(v.value, ast.Name) and v.value.id == "self")
        on_controller |= isinstance(v, ast.Name) and v.id in ("controller", "new")
        if on_controller:
            used.add(n.attr)
    assert {"command", "status_view", "pop_events", "prepare_next", "PARAM_SECTIONS"} <= used
    assert used <= _declared(Controller), used - _declared(Controller)
    # and it asks nothing by getattr/hasattr of a controller (no probes left)
    for n in ast.walk(ast.parse(node.read_text())):
        if isinstance(n, ast.Call) and getattr(n.func, "id", "") in ("getattr", "hasattr"):
            target = ast.unparse(n.args[0])
            assert "controller" not in target and target != "new", ast.unparse(n)


def test_the_node_path_of_every_controller(controller):
    """command, then status_view / status / pop_events / prepare_next, as the node calls
    them: the view packs the record's bytes and says what the record says."""
    controller.reset()
    controller.prepare(0.0)
    for k in range(12):
        u = controller.command(_meas(k * 0.002, p=(0.1, -0.1, 1.9)))
        view, rec = controller.status_view(), controller.status()
        assert isinstance(rec, ControlStatus) and rec.t == pytest.approx(k * 0.002)
        np.testing.assert_array_equal(np.asarray(rec.u_rotor_N), u)
        for pred in (True, False):
            assert msgs.encode_status_record(view, controller.name, k, pred) == \
                msgs.encode_status_record(rec, controller.name, k, pred)
        np.testing.assert_array_equal(view.p_ref_W, rec.p_ref_W)
        assert view.nmpc_ran == rec.nmpc_ran
        assert all(isinstance(s, int) and isinstance(t, str) for s, t in controller.pop_events())
        assert controller.prepare_next((k + 1) * 0.002) is None
    assert set(controller.PARAM_SECTIONS) <= {f.name for f in dataclasses.fields(PARAMS)}


class _StepOnly(ControllerBase):
    """A controller with a step and nothing else: the base class gives the rest."""

    name = "step-only"
    PARAM_SECTIONS = ("vehicle",)

    def __init__(self, trajectory):
        self.trajectory = trajectory

    def set_trajectory(self, trajectory):
        self.trajectory = trajectory

    def reset(self):
        pass

    def prepare(self, t0):
        pass

    def set_landed(self, landed):
        pass

    def step(self, meas):
        p_ref = np.asarray(self.trajectory.state(meas.t)[0], dtype=float)
        return np.full(4, 4.5), ControlStatus(t=meas.t, u_rotor_N=np.full(4, 4.5),
                                              p_ref_W=p_ref, v_ref_W=np.zeros(3))


def test_the_base_class_gives_a_step_only_controller_the_rest_of_the_protocol():
    c = _StepOnly(Hover(np.array([0.0, 0.0, 2.0])))
    assert isinstance(c, Controller)
    with pytest.raises(RuntimeError, match="before any command"):
        c.status()
    u = c.command(_meas(0.5))
    assert u.tolist() == [4.5] * 4
    assert c.status_view() is c.status() and c.status().t == 0.5
    assert np.isnan(c.status().k_t) and c.status().x_pred is None  # the fields it lacks
    assert c.pop_events() == [] and c.prepare_next(0.502) is None
    msgs.decode(msgs.encode_status_record(c.status_view(), c.name, 0))
