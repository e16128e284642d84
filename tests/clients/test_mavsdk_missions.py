"""MAVSDK's MissionRaw, Offboard and Param plugins against the real processes
(simulator paced at real time, as a ground station expects)."""

import time

import pytest

from tests.clients.conftest import wait_until

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw  # noqa: E402
from mavsdk.plugins.offboard import Offboard, PositionNedYaw  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

HOME_LAT, HOME_LON = 47.397742, 8.545594  # PX4 SITL's home, the flight stack's default
REL_ALT = 6  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MISSION_FRAME = 2  # MAV_FRAME_MISSION


def _item(seq, command, frame=REL_ALT, p1=0.0, p2=0.0, p3=0.0, p4=0.0, z=2.0):
    return MissionItem(seq=seq, frame=frame, command=command, current=int(seq == 0),
                       autocontinue=1, param1=p1, param2=p2, param3=p3, param4=p4,
                       x=int(HOME_LAT * 1e7), y=int(HOME_LON * 1e7), z=z, mission_type=0)


def _ready(system, plugins):
    tel, action = Telemetry(system), Action(system)
    plugins += [tel, action]
    wait_until(lambda: tel.health().is_armable and tel.health().is_local_position_ok, 20,
               "a healthy, armable vehicle")
    return tel, action


def test_circle_mission_through_mission_raw_survives_a_payload(vehicle):
    """The issue's mission: take off, change speed, circle r = 2 m at 1.5 m/s twice,
    return and land; a 0.5 kg payload from 0.8 m hits the vehicle on the circle."""
    import zenoh

    from protocols import messages as msgs
    from protocols import zenoh_link as zl

    pair, system, plugins = vehicle
    tel, action = _ready(system, plugins)
    mission = MissionRaw(system)
    plugins.append(mission)
    items = [
        _item(0, 22),  # NAV_TAKEOFF to 2 m
        _item(1, 178, frame=MISSION_FRAME, p1=1.0, p2=1.5),  # DO_CHANGE_SPEED 1.5 m/s
        _item(2, 18, p1=2.0, p3=2.0),  # NAV_LOITER_TURNS: 2 turns, r = 2 m, round home
        _item(3, 20, frame=MISSION_FRAME, z=0.0),  # NAV_RETURN_TO_LAUNCH
    ]
    mission.upload_mission(items)
    down = mission.download_mission()
    assert [it.command for it in down] == [22, 178, 18, 20]
    action.arm()
    mission.start_mission()
    seen = set()
    reached_circle = None
    drop = None
    end = time.monotonic() + 120
    with zenoh.open(zl.make_config(listen=None, connect=[pair.endpoint])) as session:
        while time.monotonic() < end:
            p = mission.mission_progress()
            seen.add(p.current)
            if p.current == 2 and reached_circle is None:
                reached_circle = time.monotonic()
            if drop is None and reached_circle and time.monotonic() - reached_circle > 7.0:
                drop = zl.request(session, zl.key(1, zl.SIM_PAYLOAD),
                                  msgs.PayloadRequest(0.5, 0.8, (0.2, 0.2)), msgs.PayloadReply,
                                  timeout_s=5)
                assert drop.ok, drop.error
            if mission.is_mission_finished() and not tel.armed():
                break
            time.sleep(0.2)
        else:
            pytest.fail(f"mission not finished: progress seen {sorted(seen)}")
    assert drop is not None and drop.impulse_Ns > 0
    # DO_CHANGE_SPEED passes at once and RTL ends the mission: the 5 Hz poll sees
    # the take-off, the circle and the end (current = count).
    assert reached_circle and {0, 2, len(items)} <= seen, sorted(seen)
    assert not tel.in_air()


def test_offboard_position_setpoints_and_params(vehicle):
    pair, system, plugins = vehicle
    tel, action = _ready(system, plugins)
    param, offboard = Param(system), Offboard(system)
    plugins += [param, offboard]
    # Parameters by PX4 name: set, read back, refuse an out-of-range value.
    param.set_param_float("MPC_XY_CRUISE", 3.0)
    assert param.get_param_float("MPC_XY_CRUISE") == pytest.approx(3.0)
    with pytest.raises(Exception):  # noqa: B017 - MAVSDK reports the refusal as an error
        param.set_param_float("MIS_TAKEOFF_ALT", -5.0)
    assert param.get_param_float("MIS_TAKEOFF_ALT") > 0
    # A controller gain on the ground: accepted, and the controller is rebuilt with it.
    param.set_param_float("TM_GAMMA_T", 0.6)
    assert param.get_param_float("TM_GAMMA_T") == pytest.approx(0.6)
    wait_until(lambda: "controller dca rebuilt" in pair.log("flightstack"), 10, "the rebuild")
    # Switch the controller on the ground: the rest of this flight is flown by L1.
    assert param.get_param_int("CASC_CONTROLLER") == 0
    param.set_param_int("CASC_CONTROLLER", 1)
    wait_until(lambda: "controller l1 rebuilt" in pair.log("flightstack"), 10, "the switch")
    with pytest.raises(Exception):  # noqa: B017 - there are six controllers
        param.set_param_int("CASC_CONTROLLER", 9)
    action.set_takeoff_altitude(2.0)
    action.arm()
    action.takeoff()
    wait_until(lambda: tel.position().relative_altitude_m > 1.9, 20, "2 m")
    with pytest.raises(Exception):  # noqa: B017 - gains are not changed in the air
        param.set_param_float("TM_GAMMA_T", 0.4)
    assert param.get_param_float("TM_GAMMA_T") == pytest.approx(0.6)
    offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -2.0, 0.0))
    offboard.start()
    offboard.set_position_ned(PositionNedYaw(1.0, 0.5, -2.5, 0.0))  # north 1, east 0.5, up 2.5
    pv = wait_until(lambda: (lambda x: x if abs(x.position.north_m - 1.0) < 0.05
                             and abs(x.position.east_m - 0.5) < 0.05
                             and abs(x.position.down_m + 2.5) < 0.05 else None)(
        tel.position_velocity_ned()), 20, "the offboard setpoint")
    assert pv is not None
    offboard.stop()
    action.land()
    wait_until(lambda: not tel.armed(), 30, "disarmed after landing")


def test_waypoint_mission_through_the_mission_plugin(vehicle):
    import math

    from mavsdk.plugins.mission import Mission, MissionPlan
    from mavsdk.plugins.mission import MissionItem as Wp

    pair, system, plugins = vehicle
    tel, action = _ready(system, plugins)
    mission = Mission(system)
    plugins.append(mission)

    def wp(north_m, east_m):
        lat = HOME_LAT + north_m / 111_195.0
        lon = HOME_LON + east_m / (111_195.0 * math.cos(math.radians(HOME_LAT)))
        return Wp(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=2.0, speed_m_s=1.0,
                  is_fly_through=False, loiter_time_s=1.0,
                  camera_action=Wp.CameraAction.NONE, vehicle_action=Wp.VehicleAction.NONE)

    mission.set_return_to_launch_after_mission(True)
    mission.upload_mission(MissionPlan([wp(2.0, 0.0), wp(2.0, 2.0)]))
    action.set_takeoff_altitude(2.0)
    action.arm()
    action.takeoff()
    wait_until(lambda: tel.position().relative_altitude_m > 1.9, 20, "2 m")
    mission.start_mission()
    corner = wait_until(lambda: (lambda pv: pv if abs(pv.position.north_m - 2.0) < 0.1
                                 and abs(pv.position.east_m - 2.0) < 0.1 else None)(
        tel.position_velocity_ned()), 40, "the second waypoint")
    assert corner is not None
    wait_until(lambda: mission.is_mission_finished(), 30, "the mission's end")
    wait_until(lambda: not tel.armed(), 40, "return, landing and disarm")
    pv = tel.position_velocity_ned().position
    assert math.hypot(pv.north_m, pv.east_m) < 0.3  # back home
