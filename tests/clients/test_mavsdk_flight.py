"""A real client (MAVSDK 4.x) flies the real processes: sitl idle on the ground at
real time, flightstack as a vehicle for ground stations (commander + MAVLink links).
"""

import time

import pytest

from tests.clients.conftest import wait_until as _wait

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402


def test_arm_take_off_to_2_m_land_and_disarm(vehicle):
    pair, system, plugins = vehicle
    tel, action, param = Telemetry(system), Action(system), Param(system)
    plugins += [tel, action, param]
    _wait(lambda: tel.health().is_armable and tel.health().is_local_position_ok, 20,
          "a healthy, armable vehicle")
    action.set_takeoff_altitude(2.0)
    assert param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.0)
    action.arm()
    _wait(lambda: tel.armed(), 5, "armed")
    action.takeoff()
    _wait(lambda: tel.position().relative_altitude_m > 1.9, 20, "2 m")
    time.sleep(2.0)
    alt = tel.position().relative_altitude_m
    assert alt == pytest.approx(2.0, abs=0.1)
    assert tel.in_air()
    action.land()
    _wait(lambda: not tel.in_air(), 30, "touchdown")
    _wait(lambda: not tel.armed(), 10, "disarmed after landing")
    assert pair.fs.poll() is None and pair.sitl.poll() is None  # both still running
