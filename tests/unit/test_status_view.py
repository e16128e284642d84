"""The cascade's StatusView packs exactly the bytes of its status record (the float
path of the allocation and its saturated path), and its record is the record."""

import numpy as np
import pytest

from flightstack.control.registry import make_controller
from flightstack.control.types import Measurement
from flightstack.params import load_params
from flightstack.trajectory import Circle, Hover
from protocols import messages as msgs
from sitl.airframe import load_airframe
from sitl.config import load_sim_params
from sitl.scenario import Scenario
from sitl.sim import Simulation

AF, SP, P = load_airframe(None), load_sim_params(None), load_params()


@pytest.mark.parametrize("traj", [Hover(np.array([0.0, 0.0, 2.0])),
                                  Circle(np.array([0.0, 0.0, 2.0]), 2.0, 1.5)],
                         ids=["hover", "circle"])
def test_view_bytes_and_fields_are_the_records(traj):
    # the static scenario's 0.5 kg impact saturates rotors: both allocation paths
    sim = Simulation(AF, SP, Scenario.from_defaults("static", SP.scenario, seed=2))
    c = make_controller("dca", P, traj)
    c.prepare(0.0)
    saturated = 0
    for k in range(2500):
        s = sim.sample()
        u = c.command(Measurement(round(s.t * 1e6) * 1e-6, s.p_W, s.q_WB, s.v_W, s.omega_B))
        view, rec = c.status_view(), c.status()
        for pred in (True, False):
            assert msgs.encode_status_record(view, "dca", k, pred) == \
                msgs.encode_status_record(rec, "dca", k, pred)
        assert np.array_equal(view.p_ref_W, rec.p_ref_W)
        assert np.array_equal(view.v_ref_W, rec.v_ref_W)
        assert view.nmpc_ran == rec.nmpc_ran and view.nmpc_solve_s == rec.nmpc_solve_s
        saturated += bool(rec.saturated.any())
        sim.advance(u)
    assert saturated > 0  # the record's own path was exercised too
