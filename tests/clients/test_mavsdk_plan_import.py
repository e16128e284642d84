"""A .plan the ground station writes (issue 21), imported by MAVSDK's
``MissionRaw.import_qgroundcontrol_mission``, uploaded with MAVSDK and flown to the end
against the real processes. MAVSDK 4.1 takes the items as they are (no planned home put
in front of them as item 0, which older MAVSDK releases did)."""

import time

import pytest

from tests.clients.conftest import wait_until

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission_raw import MissionRaw  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

from groundstation import mission_files as mfiles  # noqa: E402
from groundstation.mission import circle_plan  # noqa: E402
from protocols.frames import PX4_HOME  # noqa: E402

HOME = (PX4_HOME.lat_deg, PX4_HOME.lon_deg, PX4_HOME.alt_m)


def test_mavsdk_imports_our_plan_and_flies_it(vehicle, tmp_path):
    _pair, system, plugins = vehicle
    plan = circle_plan(1.5, 1.0, 0.5, 1.5, HOME[:2])  # take off, speed, half a lap, land
    path = tmp_path / "circle.plan"
    mf = mfiles.MissionFile(mfiles.normalised(plan.items), HOME)
    mfiles.write(path, mf)
    tel, action, mission = Telemetry(system), Action(system), MissionRaw(system)
    plugins += [tel, action, mission]
    data = mission.import_qgroundcontrol_mission(str(path))
    items = list(data.mission_items)  # the file's items, NULL yaw as NaN
    assert [it.command for it in items] == [it.command for it in mf.items]
    for a, b in zip(items, mf.items, strict=True):
        assert (a.seq, a.frame, a.x, a.y) == (b.seq, b.frame, b.x, b.y)
        assert a.z == pytest.approx(b.z)
    wait_until(lambda: tel.health().is_armable and tel.health().is_local_position_ok, 20,
               "a healthy, armable vehicle")
    mission.upload_mission(items)
    down = mission.download_mission()
    assert [mfiles.item_key(it) for it in down] == [mfiles.item_key(it) for it in mf.items]
    action.arm()
    mission.start_mission()
    end = time.monotonic() + 90
    while time.monotonic() < end:
        if mission.is_mission_finished() and not tel.armed():
            break
        time.sleep(0.2)
    else:
        pytest.fail(f"mission not finished: progress {mission.mission_progress()}")
    assert not tel.in_air()
