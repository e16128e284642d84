"""A real client (MAVSDK 4.x) flies the real processes: sitl idle on the ground at
real time, flightstack as a vehicle for ground stations (commander + MAVLink links).
"""

import socket
import time

import pytest

from bench.sitl_pair import Pair, wait_for_line

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture()
def vehicle():
    api = _udp_port()
    fs_args = ["--api-port", str(api), "--gcs-port", str(_udp_port()),
               "--api-local-port", str(_udp_port()), "--gcs-local-port", str(_udp_port())]
    with Pair(["--scenario", "idle", "--speed", "1"], fs_args, record=False) as pair:
        wait_for_line(pair.log_dir / "flightstack.err", "GCS link", 60, pair.fs)
        sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.GROUND_STATION))
        plugins = []
        try:
            assert sdk.add_any_connection(f"udpin://127.0.0.1:{api}") == \
                mavsdk.ConnectionResult.SUCCESS
            system = sdk.first_autopilot(15.0)
            assert system is not None
            yield pair, system, plugins
        finally:
            for p in plugins:
                p.destroy()
            sdk.destroy()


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
