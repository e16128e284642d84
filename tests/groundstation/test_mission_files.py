"""Mission files in the ground station (issue 21): QGroundControl ``.plan`` and
``QGC WPL 110`` waypoints read and written by :mod:`groundstation.mission_files`, and
``groundstation mission upload|download|fly FILE`` / ``mission hover|circle --save FILE``
against the real sitl + flightstack (the ``vehicle`` fixture)."""

import json
import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavwp  # noqa: E402

from groundstation import mission_files as mfiles  # noqa: E402
from groundstation.link import M  # noqa: E402
from groundstation.mission import circle_plan, hover_plan  # noqa: E402
from protocols.frames import PX4_HOME  # noqa: E402
from tests.groundstation.conftest import gs  # noqa: E402

HOME = (PX4_HOME.lat_deg, PX4_HOME.lon_deg, PX4_HOME.alt_m)
DLAT = 3.0 / 111_320.0  # 3 m north in degrees
DLON = 3.0 / (111_320.0 * math.cos(math.radians(HOME[0])))


def keys(items):
    return [mfiles.item_key(it) for it in items]


def simple(command, frame, params, auto=True):
    return {"AMSLAltAboveTerrain": None, "Altitude": params[6], "AltitudeMode": 1,
            "autoContinue": auto, "command": command, "doJumpId": 1, "frame": frame,
            "params": params, "type": "SimpleItem"}


def qgc_plan(items, home=HOME) -> dict:
    """A .plan as QGroundControl writes one (frame 3, NaN yaw as null)."""
    return {"fileType": "Plan", "geoFence": {"circles": [], "polygons": [], "version": 2},
            "groundStation": "QGroundControl", "rallyPoints": {"points": [], "version": 2},
            "version": 1,
            "mission": {"cruiseSpeed": 15, "firmwareType": 12, "globalPlanAltitudeMode": 1,
                        "hoverSpeed": 5, "items": items, "plannedHomePosition": list(home),
                        "vehicleType": 2, "version": 2}}


def square_items():
    """Take off, change speed, two waypoints 3 m out (one with a 1 s hold), back, land."""
    lat, lon = HOME[0], HOME[1]
    return [simple(22, 3, [0, 0, 0, None, lat, lon, 2.0]),
            simple(178, 2, [1, 1.5, -1, 0, 0, 0, 0]),
            simple(16, 3, [0, 0, 0, None, lat + DLAT, lon, 2.0]),
            simple(16, 3, [1.0, 0, 0, None, lat + DLAT, lon + DLON, 2.5]),
            simple(16, 3, [0, 0, 0, None, lat, lon, 2.0]),
            simple(21, 3, [0, 0, 0, None, lat, lon, 0.0])]


def square_plan() -> dict:
    return qgc_plan(square_items())


def square_wpl() -> str:
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME[0]:.6f}\t{HOME[1]:.6f}\t"
             f"{HOME[2]:.6f}\t1"]
    for i, it in enumerate(square_items(), start=1):
        p = ["nan" if v is None else repr(float(v)) for v in it["params"]]
        lines.append("\t".join([str(i), "0", str(it["frame"]), str(it["command"]), *p, "1"]))
    return "\n".join(lines) + "\n"


# --- the formats, without a vehicle ---------------------------------------------------------


@pytest.mark.parametrize("plan", [hover_plan(2.0, 3.0), circle_plan(2.0, 1.5, 1.0, 2.0,
                                                                    HOME[:2])],
                         ids=["hover", "circle"])
@pytest.mark.parametrize("fmt", ["plan", "wpl"])
def test_built_in_missions_written_and_read_back_are_equal(plan, fmt):
    mf = mfiles.MissionFile(mfiles.normalised(plan.items), HOME)
    text = mfiles.format_plan(mf) if fmt == "plan" else mfiles.format_wpl(mf)
    back = (mfiles.parse_plan if fmt == "plan" else mfiles.parse_wpl)(text)
    assert keys(back.items) == keys(mf.items)
    assert back.home == pytest.approx(HOME)
    # and the text is a fixed point
    assert (mfiles.format_plan(back) if fmt == "plan" else mfiles.format_wpl(back)) == text


def test_qgc_plan_and_its_older_coordinate_form_read_the_same():
    new = mfiles.parse_plan(json.dumps(square_plan()))
    old_items = []
    for it in square_items():
        it = dict(it)
        it["coordinate"] = it["params"][4:]
        it["params"] = it["params"][:4]
        old_items.append(it)
    old = mfiles.parse_plan(json.dumps(qgc_plan(old_items)))
    assert keys(old.items) == keys(new.items)
    assert len(new.items) == 6 and math.isnan(new.items[0].param4)  # null: NaN
    assert new.items[2].x == round((HOME[0] + DLAT) * 1e7)
    assert new.items[3].param1 == 1.0 and new.items[3].z == pytest.approx(2.5)
    assert new.home == HOME and new.hover_speed == 5


def test_our_plan_and_wpl_of_the_same_items_agree():
    a = mfiles.parse_plan(json.dumps(square_plan()))
    b = mfiles.parse_wpl(square_wpl())
    assert keys(a.items) == keys(b.items)


def test_pymavlink_mavwp_reads_our_waypoints(tmp_path):
    mf = mfiles.parse_plan(json.dumps(square_plan()))
    path = tmp_path / "square.waypoints"
    mfiles.write(path, mf)
    body = path.read_text().split("\n", 1)[1]
    assert "\t" in body and " " not in body  # tab-separated
    wp = mavwp.MAVWPLoader()
    assert wp.load(str(path)) == len(mf.items) + 1  # home on line 0
    home = wp.wp(0)
    assert (home.x, home.y, home.z) == pytest.approx(HOME)
    for it in mf.items:
        w = wp.wp(it.seq + 1)
        assert (w.command, w.frame, w.autocontinue) == (it.command, it.frame, it.autocontinue)
        assert w.x == pytest.approx(it.x * 1e-7, abs=1e-9)
        assert w.y == pytest.approx(it.y * 1e-7, abs=1e-9)
        assert w.z == pytest.approx(it.z)
        for k in ("param1", "param2", "param3", "param4"):
            a, b = getattr(w, k), getattr(it, k)
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b), k


def test_the_ground_station_knows_the_commands_the_vehicle_flies():
    from flightstack.commander_api import MISSION_COMMANDS
    from groundstation.mission import VEHICLE_COMMANDS

    assert VEHICLE_COMMANDS == {int(c) for c in MISSION_COMMANDS}


# --- refusals: one line, exit 2, before anything is sent ------------------------------------


def _plan_with(**changes) -> str:
    doc = square_plan()
    for k, v in changes.items():
        if k == "item":
            doc["mission"]["items"][v[0]] = v[1]
        else:
            doc[k] = v
    return json.dumps(doc, indent=4)


def _wpl_line(n: int, change) -> str:
    lines = square_wpl().splitlines()
    lines[n] = change(lines[n])
    return "\n".join(lines) + "\n"


BAD = [
    ("truncated.plan", json.dumps(square_plan(), indent=4)[:700],
     "line 29 column 18: not valid JSON: Expecting value"),
    ("wrong-type.plan", _plan_with(fileType="Mission"), 'fileType "Mission" is not "Plan"'),
    ("survey.plan", _plan_with(item=(2, {"type": "ComplexItem", "complexItemType": "survey",
                                         "version": 5})),
     "mission item 3: ComplexItem 'survey' is not supported"),
    ("corridor.plan", _plan_with(item=(1, {"type": "ComplexItem",
                                           "complexItemType": "CorridorScan"})),
     "mission item 2: ComplexItem 'CorridorScan'"),
    ("servo.plan", _plan_with(item=(4, simple(183, 2, [1, 1500, 0, 0, 0, 0, 0]))),
     "item 5: DO_SET_SERVO (183) is not supported by the vehicle"),
    ("nan-lat.plan", _plan_with(item=(2, simple(16, 3, [0, 0, 0, None, None, HOME[1], 2.0]))),
     "mission item 3: NAV_WAYPOINT: latitude is NaN"),
    ("nan-token.plan", json.dumps(square_plan(), indent=4).replace("null", "NaN", 1),
     "line 21: NaN is not JSON"),
    ("terrain.plan", _plan_with(item=(2, simple(16, 10, [0, 0, 0, None, HOME[0], HOME[1],
                                                         2.0]))),
     "mission item 3: NAV_WAYPOINT: frame 10 (GLOBAL_TERRAIN_ALT) is not supported"),
    ("eleven.waypoints", _wpl_line(3, lambda s: s.rsplit("\t", 1)[0]),
     "line 4: 11 tab-separated fields, not 12"),
    ("nan-alt.waypoints", _wpl_line(4, lambda s: "\t".join(
        s.split("\t")[:10] + ["nan", "1"])), "line 5: NAV_WAYPOINT: altitude is NaN"),
    ("nan-lon.txt", _wpl_line(5, lambda s: "\t".join(
        s.split("\t")[:9] + ["nan"] + s.split("\t")[10:])),
     "line 6: NAV_WAYPOINT: longitude is NaN"),
    ("header.waypoints", "QGC WPL 100\n" + square_wpl().split("\n", 1)[1],
     "line 1: not a 'QGC WPL 110' file"),
    ("index.waypoints", _wpl_line(3, lambda s: "7" + s[1:]), "line 4: index 7, expected 2"),
    ("mission.kml", "<kml/>", "unknown mission file type '.kml'"),
]


@pytest.mark.parametrize("cmd", ["upload", "fly"])
@pytest.mark.parametrize("name,text,needle", BAD, ids=[b[0] for b in BAD])
def test_a_bad_mission_file_exits_2_with_one_line_naming_the_line_or_item(
        tmp_path, cmd, name, text, needle):
    path = tmp_path / name
    path.write_text(text)
    # no vehicle on this port: the file is refused before the link is opened
    r = gs("mission", cmd, path, "--connect", "udpout:127.0.0.1:9", "--timeout", "1",
           timeout=30)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"groundstation mission {cmd}: error: {path}"), lines[0]
    assert needle in lines[0], lines[0]


def test_download_to_an_unknown_file_type_exits_2(tmp_path):
    r = gs("mission", "download", tmp_path / "m.json", "--connect", "udpout:127.0.0.1:9",
           "--timeout", "1", timeout=30)
    assert r.returncode == 2 and "unknown mission file type '.json'" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


# --- against the vehicle ----------------------------------------------------------------------


def _upload_and_download(vehicle, tmp_path, src, outs):
    r = gs("mission", "upload", src, *vehicle.args, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "items uploaded" in r.stdout
    for out in outs:
        r = gs("mission", "download", out, *vehicle.args, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        assert f"6 items downloaded to {out}" in r.stdout


def test_plan_and_wpl_round_trip_through_the_vehicle(vehicle, tmp_path):
    """.plan -> upload -> download -> .plan (and -> .waypoints) give the items read from
    the original; the same for a QGC WPL 110 file. Home is the vehicle's."""
    src = tmp_path / "square.plan"
    src.write_text(json.dumps(square_plan(), indent=4))
    orig = mfiles.read(src)
    down_plan, down_wpl = tmp_path / "down.plan", tmp_path / "down.waypoints"
    _upload_and_download(vehicle, tmp_path, src, [down_plan, down_wpl])
    for f in (down_plan, down_wpl):
        back = mfiles.read(f)
        assert keys(back.items) == keys(orig.items), f
        assert back.home == pytest.approx(HOME, abs=1e-6), f
    doc = json.loads(down_plan.read_text())
    assert doc["fileType"] == "Plan" and doc["mission"]["version"] == 2
    assert [it["type"] for it in doc["mission"]["items"]] == ["SimpleItem"] * 6
    assert doc["mission"]["items"][0]["params"][3] is None  # NaN yaw: null

    src = tmp_path / "square.waypoints"
    src.write_text(square_wpl())
    orig = mfiles.read(src)
    down = tmp_path / "down.txt"
    _upload_and_download(vehicle, tmp_path, src, [down])
    back = mfiles.read(down)
    assert keys(back.items) == keys(orig.items)
    assert down.read_text().splitlines()[0] == "QGC WPL 110"


def test_a_plan_the_ground_station_wrote_flies_to_completion(vehicle, tmp_path):
    plan = tmp_path / "hover.plan"
    r = gs("mission", "hover", "--alt", 1.5, "--hold", 2, "--save", plan, *vehicle.args,
           timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"3 items written to {plan}" in r.stdout
    assert mfiles.read(plan).home == pytest.approx(HOME, abs=1e-6)
    summary = tmp_path / "summary.json"
    r = gs("mission", "fly", plan, "--arm", "--log-dir", tmp_path, "--json", summary,
           *vehicle.args, timeout=150)
    print(r.stdout[-3000:])
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr
    assert "mission hover.plan: 3 items uploaded" in r.stdout
    assert "mission COMPLETE" in r.stdout
    assert "%" in r.stdout and "item 2/3 LOITER_TIME" in r.stdout  # the progress bar
    s = json.loads(summary.read_text())
    assert s["completed"] and os.path.getsize(s["tlog"]) > 0 and os.path.getsize(s["rrd"]) > 0
    assert s["report"]["mae_p_cm"] < 10.0
    assert vehicle.pair.recorder.truth[-1].p_W[2] < 0.1  # landed


def test_circle_save_writes_the_vehicle_s_position_as_centre(vehicle, tmp_path):
    path = tmp_path / "circle.waypoints"
    r = gs("mission", "circle", "--radius", 2, "--speed", 1, "--save", path, *vehicle.args,
           timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    mf = mfiles.read(path)
    assert [it.command for it in mf.items] == [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_CHANGE_SPEED,
                                                M.MAV_CMD_NAV_LOITER_TURNS, M.MAV_CMD_NAV_LAND]
    turns = mf.items[2]
    assert (turns.x * 1e-7, turns.y * 1e-7) == pytest.approx(HOME[:2], abs=1e-5)
    assert turns.param3 == 2.0


def test_a_waypoints_file_flies_its_legs_to_completion(vehicle, tmp_path):
    """A QGC WPL 110 square (take off, 1.5 m/s, two waypoints 3 m out, back, land)."""
    path = tmp_path / "square.waypoints"
    path.write_text(square_wpl())
    summary = tmp_path / "summary.json"
    r = gs("mission", "fly", path, "--arm", "--no-log", "--json", summary, *vehicle.args,
           timeout=150)
    print(r.stdout[-3000:])
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr
    assert "mission square.waypoints: 6 items uploaded" in r.stdout
    assert "mission COMPLETE" in r.stdout and "item 4/6 WAYPOINT" in r.stdout
    # it went round the square: 3 m north, then 3 m east of that, and landed at home
    truth = vehicle.pair.recorder.truth
    p = np.array([m.p_W for m in truth])
    assert p[:, 1].max() == pytest.approx(3.0, abs=0.3)  # north (ENU y)
    assert p[:, 0].max() == pytest.approx(3.0, abs=0.3)  # east
    assert p[:, 2].max() == pytest.approx(2.5, abs=0.3)
    assert np.hypot(*p[-1, :2]) < 0.3 and p[-1, 2] < 0.1


def test_a_mission_the_vehicle_refuses_exits_1_with_its_reason(vehicle, tmp_path):
    """The file is fine, the vehicle says no (a speed beyond MPC_XY_VEL_MAX): exit 1 with
    the vehicle's reason, and the stored mission is the one before."""
    good = tmp_path / "square.plan"
    good.write_text(json.dumps(square_plan()))
    assert gs("mission", "upload", good, *vehicle.args, timeout=60).returncode == 0
    items = square_items()
    items[1] = simple(178, 2, [1, 100.0, -1, 0, 0, 0, 0])  # 100 m/s
    bad = tmp_path / "wide.plan"
    bad.write_text(json.dumps(qgc_plan(items)))
    r = gs("mission", "upload", bad, *vehicle.args, timeout=60)
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("groundstation mission: mission refused: "
                                                   "INVALID_PARAM2"), r.stderr
    assert "MPC_XY_VEL_MAX" in lines[0], lines[0]  # the reason's last STATUSTEXT chunk
    down = tmp_path / "down.plan"
    assert gs("mission", "download", down, *vehicle.args, timeout=60).returncode == 0
    assert keys(mfiles.read(down).items) == keys(mfiles.read(good).items)
