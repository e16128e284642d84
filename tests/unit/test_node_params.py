"""Parameters set at run time and the flight node's controller (flightstack/node.py):
which changes rebuild it (a parameter it is built from, on the ground) and which must
leave it and its adaptive state alone (the commander's, same values, refusals)."""

import dataclasses
import logging

import numpy as np
import pytest

from flightstack.commander import Commander
from flightstack.control.registry import CONTROLLERS, make_controller
from flightstack.node import FlightNode, controller_inputs
from flightstack.param_store import ParamStore
from flightstack.params import FlightParams, load_params
from flightstack.trajectory import Hover
from protocols import mavlink as mav

P0 = load_params()
HOVER_Z = 2.0


class Conn:
    """The simulator's end of the HIL socket: the answers, kept."""

    def __init__(self):
        self.sent = []

    def sendall(self, data):
        self.sent.append(data)


class Vehicle:
    """A flight node for ground stations (commander, parameter store), fed its samples
    (ODOMETRY, then the HIL_SENSOR that triggers the step) directly; ``fly()``
    force-arms it hovering at 2 m, so the adaptation runs."""

    def __init__(self, controller="dca"):
        params = dataclasses.replace(P0, cascade=dataclasses.replace(
            P0.cascade, controller=CONTROLLERS.index(controller)))
        self.commander = Commander(params.commander, params.vehicle, home_W=np.zeros(3))
        self.store = ParamStore(params)
        self.node = FlightNode(params, controller, Hover(np.zeros(3)), armed=False,
                               commander=self.commander, reconnect=True)
        self.node.attach_param_store(self.store)
        self.conn = Conn()
        self.k = 0
        self.z = 0.0

    def sample(self, n=1):
        for _ in range(n):
            self.k += 1
            m = mav.odometry(2000 * self.k, (0.0, 0.0, self.z), (1.0, 0.0, 0.0, 0.0),
                             (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            self.node._on_odometry(m)
            self.node._on_sample(mav.hil_sensor(2000 * self.k, (0.0, 0.0, 9.80665),
                                                (0.0, 0.0, 0.0)), self.conn)

    def fly(self):
        self.z = HOVER_Z
        self.sample(3)
        assert self.commander.arm(True, force=True).result == 0  # in the air
        self.sample(5)
        assert self.node._was_armed

    def rebuilt(self):
        """The next sample after the build running off the step thread (if any) is done."""
        b = self.node._build
        if b is not None:
            assert b.done.wait(60)
        self.sample()

    def set(self, name, value):
        """A PARAM_SET as the ground-station links apply it (gcs.py: store, on_params)."""
        ok, _old, why = self.store.set(name, value)
        if ok:
            self.commander.set_params(self.store.current().commander)
        return ok, why


def _adaptive(ctrl):
    """The DCA cascade's adaptive state and warm start (copies)."""
    return (ctrl.thrust.k_t, list(ctrl.thrust._v_m), list(ctrl.rate._dg),
            ctrl.nmpc._warm, ctrl.nmpc._X.copy(), ctrl.nmpc._U.copy())


def test_a_commander_parameter_in_flight_leaves_the_controller_and_its_state(caplog):
    v = Vehicle()
    v.fly()
    ctrl = v.node.controller
    ctrl.thrust.k_t = 1.26  # as adapted to a 0.5 kg payload
    ctrl.rate._dg[6] = 0.01  # a CoM estimate
    before = _adaptive(ctrl)
    with caplog.at_level(logging.INFO, logger="flightstack"):
        assert v.set("MIS_TAKEOFF_ALT", 2.6) == (True, "")
        assert v.store.version == 1
        v.node._apply_params()  # what the next sample does first
        assert v.node.controller is ctrl
        after = _adaptive(ctrl)
        assert after[:4] == before[:4]
        np.testing.assert_array_equal(after[4], before[4])
        np.testing.assert_array_equal(after[5], before[5])
        v.sample(20)  # and the samples after it: the same controller, k_t carried on
    assert v.node.controller is ctrl
    assert ctrl.thrust.k_t == pytest.approx(1.26, abs=1e-3)
    assert ctrl.rate._dg[6] == pytest.approx(0.01, abs=1e-3)
    assert v.node.params.commander.mis_takeoff_alt == pytest.approx(2.6)  # the node has it
    assert v.commander._params.mis_takeoff_alt == pytest.approx(2.6)  # and the commander
    assert "rebuilt" not in caplog.text


def test_a_storm_of_commander_parameters_in_flight_never_rebuilds(caplog):
    v = Vehicle()
    v.fly()
    ctrl = v.node.controller
    with caplog.at_level(logging.INFO, logger="flightstack"):
        for i in range(50):
            assert v.set("MIS_TAKEOFF_ALT", 2.5 + 0.01 * (i % 7))[0]
            assert v.set("MPC_XY_CRUISE", 5.0 + 0.1 * (i % 3))[0]
            assert v.set("NAV_DLL_ACT", i % 4)[0]
            v.sample()
    assert v.node.controller is ctrl and "rebuilt" not in caplog.text


def test_controller_parameters_are_refused_in_flight_and_rebuild_on_the_ground(caplog):
    v = Vehicle()
    v.sample(3)
    ctrl = v.node.controller
    with caplog.at_level(logging.INFO, logger="flightstack"):
        # the same value: nothing changes, nothing is rebuilt
        assert v.set("TM_GAMMA_T", P0.thrust_mrac.Gamma_t)[0]
        assert v.store.version == 0
        v.sample()
        assert v.node.controller is ctrl
        # a parameter another controller is built from (L1) leaves the DCA cascade alone
        assert v.set("L1_W_CO_THRUST", P0.l1.w_co_thrust * 2)[0]
        v.sample()
        assert v.node.controller is ctrl
        # one of its own, on the ground: rebuilt with it
        assert v.set("TM_GAMMA_T", 0.6)[0]
        v.sample()
        v.rebuilt()
        assert v.node.controller is not ctrl
        assert v.node.controller.thrust.Gamma_t == pytest.approx(0.6)
        assert caplog.text.count("controller dca rebuilt") == 1
        # in the air: refused with the reason, nothing applied
        v.fly()
        ctrl = v.node.controller
        ok, why = v.set("TM_GAMMA_T", 0.4)
        assert not ok and "on the ground" in why
        v.sample()
        assert v.node.controller is ctrl and v.node.controller.thrust.Gamma_t == 0.6
    assert caplog.text.count("rebuilt") == 1


def test_the_vehicle_limits_reach_the_command_normalisation():
    # the rotor command is u_N / f_max on the wire: after VEH_F_MAX changes, with the new one
    v = Vehicle()
    v.sample(2)
    assert v.set("VEH_F_MAX", 20.0)[0]
    v.sample()
    v.rebuilt()
    assert v.node.f_max == 20.0 and v.node.controller.alloc.f_max == 20.0


@pytest.mark.parametrize("name", CONTROLLERS)
def test_each_controller_reads_only_the_sections_it_declares(name):
    """PARAM_SECTIONS is what decides a rebuild: a section a controller reads but does
    not declare would be changed without effect. Built, prepared and stepped on
    parameters that record which sections are read."""
    seen = set()

    class Recording:
        def __getattr__(self, attr):
            seen.add(attr)
            return getattr(P0, attr)

    params = Recording()
    ctrl = make_controller(name, params, Hover(np.array([0.0, 0.0, 1.0])))
    ctrl.prepare(0.0)
    from flightstack.control.types import Measurement
    for k in range(12):
        meas = Measurement(0.002 * k, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]),
                           np.zeros(3), np.zeros(3))
        ctrl.step(meas)
    fields = {f.name for f in dataclasses.fields(FlightParams)}
    assert seen & fields <= set(ctrl.PARAM_SECTIONS) <= fields, seen
    assert "commander" not in ctrl.PARAM_SECTIONS
    assert controller_inputs(ctrl, P0) == tuple(getattr(P0, s) for s in ctrl.PARAM_SECTIONS)


@pytest.mark.parametrize("controller, sets, why", [
    ("dca", [("NMPC_R_T", 0.0)], "R_T and R_omega must be positive"),
    ("dca", [("ALLOC_Q_F0", 0.0)], "positive definite"),
    ("dca", [("RM_GAMMA_MIN0", 0.05)], "gamma_0 lies outside"),
    ("nmrac", [("VEH_MASS", 6.0)], "nominal mass lies outside"),
    ("dca", [("NR_M_MAX", 1.0), ("CASC_CONTROLLER", 2)], "nominal mass lies outside"),
])
def test_a_set_the_controller_could_not_be_built_with_is_refused(controller, sets, why):
    """Accepted before, these made the next sample's rebuild raise and the flight stack
    process die (on the ground). Now the store refuses them with the reason; the node
    flies on with its controller."""
    v = Vehicle(controller)
    v.sample(2)
    *before, (name, value) = sets
    for n, x in before:
        assert v.set(n, x)[0]
    v.sample()
    v.rebuilt()
    ctrl = v.node.controller
    ok, reason = v.set(name, value)
    assert not ok and reason.startswith(name) and why in reason, reason
    v.sample(3)
    assert v.node.controller is ctrl


def test_a_parameter_file_the_controller_cannot_be_built_from_is_refused_at_load(tmp_path):
    from flightstack.params import DEFAULT_PARAMS
    from protocols.schema import ConfigError

    text = DEFAULT_PARAMS.read_text().replace("Q_f = [1.0, 100.0, 100.0, 10.0]",
                                              "Q_f = [0.0, 100.0, 100.0, 10.0]")
    bad = tmp_path / "params.toml"
    bad.write_text(text)
    from flightstack.config import load_flight_params

    with pytest.raises(ConfigError, match="positive definite"):
        load_flight_params(bad)


# --- the rebuild off the step thread ---------------------------------------------------


@pytest.fixture
def slow_build(monkeypatch):
    """make_controller as an NMPC compile makes it: 0.3 s, the GIL released (gcc)."""
    import time

    from flightstack import node as node_mod

    real = node_mod.make_controller

    def slow(*a, **kw):
        time.sleep(0.3)
        return real(*a, **kw)

    monkeypatch.setattr(node_mod, "make_controller", slow)


def _timed_samples(v, n):
    import time

    worst = 0.0
    for _ in range(n):
        t0 = time.perf_counter()
        v.sample()
        worst = max(worst, time.perf_counter() - t0)
    return worst


def test_a_slow_rebuild_does_not_hold_the_step(slow_build, caplog):
    """An NMPC whose parameters are new compiles its library (~0.4 s here, seconds on a
    busy machine): on the step thread that held the simulator's answer as long."""
    v = Vehicle()
    v.sample(3)
    ctrl = v.node.controller
    assert v.set("NMPC_Q_P0", 201.0)[0]
    with caplog.at_level(logging.INFO, logger="flightstack"):
        worst = _timed_samples(v, 20)  # the build runs meanwhile; the old one answers
        assert v.node.controller is ctrl and v.node._build is not None
        assert worst < 0.1, worst
        v.rebuilt()
    assert v.node.controller is not ctrl
    assert v.node.controller.nmpc.params.Q_p[0] == 201.0
    assert v.node.stats.rebuilds == 1 and v.node.stats.rebuild_s_max >= 0.3
    assert v.node.stats.step_s_max < 0.1
    assert "controller dca rebuilt" in caplog.text


def test_arming_waits_for_the_build_of_the_parameters_set_before_it(slow_build):
    v = Vehicle()
    v.sample(3)
    assert v.set("TM_GAMMA_T", 0.6)[0]
    v.sample()  # the build starts
    assert v.commander.arm(True).result == 0
    v.sample()  # the first armed sample flies the new gains
    assert v.node.controller.thrust.Gamma_t == 0.6 and v.node._build is None
    assert v.node.stats.arm_wait_s_max > 0.1


def test_the_newest_parameters_win_over_a_build_overtaken(slow_build):
    v = Vehicle()
    v.sample(3)
    assert v.set("TM_GAMMA_T", 0.6)[0]
    v.sample()
    assert v.set("TM_GAMMA_T", 0.7)[0]  # while 0.6 is being built
    for _ in range(3):
        v.rebuilt()
    assert v.node.controller.thrust.Gamma_t == 0.7
    assert v.node.stats.rebuilds == 1  # the 0.6 build was dropped, not flown


def test_a_build_that_fails_is_reported_and_the_controller_flies_on(monkeypatch, caplog):
    from flightstack import node as node_mod

    def broken(*a, **kw):
        raise RuntimeError("no compiler today")

    v = Vehicle()
    v.sample(3)
    ctrl = v.node.controller
    monkeypatch.setattr(node_mod, "make_controller", broken)
    assert v.set("TM_GAMMA_T", 0.6)[0]
    with caplog.at_level(logging.ERROR, logger="flightstack"):
        v.sample()
        v.rebuilt()
        v.sample(5)  # not retried every sample
    assert v.node.controller is ctrl
    assert caplog.text.count("parameters not applied") == 1
    texts = [t.text for t in v.commander.pop_texts()]
    assert any("Parameters not applied: no compiler today" in t for t in texts), texts
