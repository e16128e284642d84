"""``groundstation replay``: the viewer shows the flight, and says so only when it does.

The rerun viewer (the binary of the installed rerun-sdk) runs headless on a software
Vulkan driver and is asked, through its own control API (``rerun mcp``), what it has
loaded: the file's recording, the flight layout's views, the data at the cursor, the
cursor paused at the impact. Pictures of single views are checked for the plotted
series' colours, with a view that has no data as the control. The demo's own .rrd and
a mission's .rrd are checked the same way in test_demo.py and test_flights.py
(:func:`assert_viewer_shows_flight`).
"""

import os
import shutil

import numpy as np
import pytest

from groundstation.replay import image_is_blank, show, vulkan_driver
from groundstation.viewer import Viewer, ViewerError
from tests.groundstation.conftest import gs

needs_vulkan = pytest.mark.skipif(
    vulkan_driver() is None,
    reason="no Vulkan driver for rerun's headless renderer (Debian: apt install "
           "mesa-vulkan-drivers); .ci/run installs it")

#: The colours of plots/position's x, y, z lines (groundstation.rrd_layout.XYZ).
XYZ = np.array([[230, 60, 60], [60, 180, 60], [60, 110, 230]])


def colour_pixels(png, colours, tol=30) -> list[int]:
    """How many pixels lie within ``tol`` (per channel) of each colour."""
    from PIL import Image

    a = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    return [int((np.abs(a - np.array(c)).max(axis=2) <= tol).sum()) for c in colours]


def assert_viewer_shows_flight(rrd, tmp_path, impact: bool = True) -> None:
    """The viewer loads ``rrd``'s recording with the flight layout, has its data, is
    paused at the impact; its position plot shows the x, y and z lines."""
    from groundstation.flight import load_rrd
    from groundstation.report import impact_time
    from groundstation.rrd_layout import POSITION_VIEW

    flight = load_rrd(rrd)
    s = show(rrd, headless=True, keep_open=True)
    try:
        assert s.t_range_s[0] <= flight.t_truth[0] + 1e-6
        assert s.t_range_s[1] >= flight.t_truth[-1] - 1e-6
        if impact:
            assert s.impact_s is not None
            assert s.cursor_s == pytest.approx(impact_time(flight), abs=1e-6)
        assert s.p_W_at_cursor == pytest.approx(s.p_W_file, abs=1e-6)
        for name in ("World (ENU)", "Events", POSITION_VIEW, "Thrust MRAC k_t",
                     "Tracking error"):
            assert name in s.views, sorted(s.views)
        png = s.viewer.screenshot(tmp_path / "position_view.png", view_id=s.views[POSITION_VIEW])
        counts = colour_pixels(png, XYZ)
        assert min(counts) > 30, f"the position plot does not show x, y, z: {counts}"
    finally:
        s.viewer.close()


@pytest.fixture(scope="module")
def flight_rrd(tmp_path_factory):
    from bench.rrd_logging import bench_logging

    path = tmp_path_factory.mktemp("replay") / "flight.rrd"
    bench_logging(3.0, path)  # 3 s of synthetic truth + status at 500 Hz, with an impact
    return path


def test_a_closed_log_holds_one_recording_and_one_blueprint(flight_rrd):
    import rerun as rr

    r = rr.chunk.RrdReader(str(flight_rrd))
    assert len(r.recordings()) == 1
    assert len(r.blueprints()) == 1


@needs_vulkan
def test_replay_screenshot_shows_the_flight(flight_rrd, tmp_path):
    png = tmp_path / "shot.png"
    r = gs("replay", flight_rrd, "--screenshot", png, timeout=240)
    assert r.returncode == 0, r.stderr
    assert "paused at the impact, 1.502 s" in r.stdout and "14 views" in r.stdout, r.stdout
    assert not image_is_blank(png)
    from PIL import Image

    assert Image.open(png).size == (1600, 900)
    # the whole window has the plotted lines' colours (the start page has none)
    assert min(colour_pixels(png, XYZ)) > 100


@needs_vulkan
def test_the_viewer_shows_the_flight_and_a_view_without_data_is_empty(flight_rrd, tmp_path):
    assert_viewer_shows_flight(flight_rrd, tmp_path)


@needs_vulkan
def test_a_view_without_data_has_none_of_the_colours(tmp_path):
    """The control for the colour check: a .tlog has no k_t, so its k_t plot is empty."""
    tlog = _tlog(tmp_path)
    s = show(tlog, headless=True, keep_open=True)
    try:
        empty = s.viewer.screenshot(tmp_path / "kt.png", view_id=s.views["Thrust MRAC k_t"])
        full = s.viewer.screenshot(tmp_path / "pos.png",
                                   view_id=s.views["Position vs reference (m)"])
    finally:
        s.viewer.close()
    assert max(colour_pixels(empty, XYZ[:1], tol=30)) < 5
    assert colour_pixels(full, XYZ[2:], tol=30)[0] > 30  # z climbs: the blue line


@needs_vulkan
def test_a_log_whose_writer_was_killed_is_shown_with_the_flight_layout(tmp_path):
    """No close, no blueprint in the file: replay merges the flight layout into a copy."""
    import rerun as rr

    from bench.rrd_logging import synthetic_flight
    from groundstation.rrd import RrdLogger

    truth, status = synthetic_flight(2.0)
    live = tmp_path / "live.rrd"
    lg = RrdLogger(live, background=False)
    for a, b in zip(truth, status, strict=True):
        lg.add_truth(a)
        lg.add_status(b)
    lg.flush()  # on disk, as the background thread leaves it every 0.5 s
    cut = tmp_path / "cut.rrd"
    shutil.copyfile(live, cut)  # the bytes a SIGKILL leaves: no blueprint, no footer
    lg.close()
    assert not rr.chunk.RrdReader(str(cut)).blueprints()
    s = show(cut, headless=True)
    assert s.layout_from.endswith(".rbl")
    assert "World (ENU)" in s.views and len(s.views) == 14
    assert s.impact_s is not None and s.cursor_s == pytest.approx(s.impact_s, abs=1e-6)
    assert s.p_W_at_cursor == pytest.approx(s.p_W_file, abs=1e-6)


@needs_vulkan
def test_a_tlog_is_replayed_after_conversion(tmp_path):
    png = tmp_path / "tlog.png"
    r = gs("replay", _tlog(tmp_path), "--screenshot", png, timeout=240)
    assert r.returncode == 0, r.stderr
    assert "14 views" in r.stdout and "paused at the end" in r.stdout, r.stdout


@needs_vulkan
def test_the_viewer_refuses_a_broken_file(tmp_path):
    """The viewer's own refusal, read back from it (its log), not a guess from here."""
    from groundstation.replay import rerun_binary

    bad = tmp_path / "broken.rrd"
    bad.write_bytes(os.urandom(4096))
    with Viewer(rerun_binary(), [bad], headless=True, window_size="640x480") as v, \
            pytest.raises(ViewerError, match="Not an RRD file"):
        v.wait_recording("sim_time", 30)


def test_replay_of_a_broken_file_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "broken.rrd"
    bad.write_bytes(os.urandom(4096))
    r = gs("replay", bad, "--screenshot", tmp_path / "x.png", timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "not a readable Rerun" in lines[0], r.stderr
    assert not (tmp_path / "x.png").exists()


@needs_vulkan
def test_a_viewer_that_cannot_render_exits_1_with_one_line(flight_rrd, tmp_path):
    r = gs("replay", flight_rrd, "--screenshot", tmp_path / "x.png", timeout=120,
           extra_env={"VK_ICD_FILENAMES": str(tmp_path / "no-such-driver.json")})
    assert r.returncode == 1, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("groundstation replay: the viewer did not"), \
        r.stderr
    assert not (tmp_path / "x.png").exists()


@pytest.fixture
def xdisplay(tmp_path):
    """A virtual X display (Xvfb, its own number chosen with -displayfd), ended by pid."""
    import signal
    import subprocess

    if shutil.which("Xvfb") is None:
        pytest.skip("no Xvfb (Debian: apt install xvfb); .ci/run installs it")
    r, w = os.pipe()
    log = open(tmp_path / "xvfb.log", "w")  # noqa: SIM115 - closed below
    p = subprocess.Popen(["Xvfb", "-displayfd", str(w), "-screen", "0", "1600x900x24",
                          "-nolisten", "tcp", "-ac", "-noreset"], pass_fds=(w,),
                         stdout=log, stderr=log)
    os.close(w)
    try:
        import select

        ready, _, _ = select.select([r], [], [], 20)
        assert ready, "Xvfb did not report its display in 20 s"
        # the read end stays open until the end: Xvfb writes its number again at a server
        # regeneration, and dies ("Cannot write display number") if nobody can read it
        number = os.read(r, 64).decode().split()[0]
        import socket
        import time

        # accepting connections on its socket (-displayfd can report before that under load)
        sock_path, end = f"/tmp/.X11-unix/X{number}", time.monotonic() + 20
        while True:
            try:
                with socket.socket(socket.AF_UNIX) as s:
                    s.connect(sock_path)
                break
            except OSError:
                assert time.monotonic() < end, f"Xvfb :{number} does not accept connections"
                time.sleep(0.1)
        yield f":{number}"
    finally:
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=10)
        os.close(r)
        log.close()


@needs_vulkan
def test_replay_opens_the_viewer_window_on_the_flight(flight_rrd, xdisplay, tmp_path):
    """Without --screenshot: a windowed viewer (on a virtual display), paused at the
    impact; asked from outside through its own endpoint; Ctrl-C ends it and the viewer."""
    import re
    import signal

    from groundstation.replay import rerun_binary
    from tests.groundstation.conftest import gs_popen

    p = gs_popen("replay", flight_rrd, extra_env={"DISPLAY": xdisplay})
    viewer_pids = []
    try:
        line = p.stdout.readline()  # bounded: replay's own waits are (60 s load)
        m = re.match(r"viewer (http://127\.0\.0\.1:\d+): .*paused at the impact, 1\.502 s",
                     line)
        if not m:
            p.wait(timeout=60)
            pytest.fail(f"display {xdisplay}: {line!r}; stderr: {p.stderr.read()}; Xvfb: "
                        f"{(tmp_path / 'xvfb.log').read_text()[-1500:]}")
        v = Viewer.attach(rerun_binary(), m.group(1))
        try:
            st = v.state()
            (rec,) = st["recordings"]
            assert rec["play_state"] == "PLAY_STATE_PAUSED"
            assert rec["current_time"]["time"]["time"] == 1_502_000_000
            assert len(st["views"]) == 14
            png = v.screenshot(tmp_path / "window.png",
                               view_id={x["name"]: x["view_id"] for x in st["views"]}
                               ["Position vs reference (m)"])
            assert min(colour_pixels(png, XYZ)) > 30
        finally:
            v.close()
        viewer_pids = [int(x) for x in os.popen(f"pgrep -P {p.pid}").read().split()]
        assert viewer_pids, "no viewer child"
        p.send_signal(signal.SIGINT)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
    assert p.returncode == 130
    for pid in viewer_pids:
        assert not os.path.exists(f"/proc/{pid}") or \
            open(f"/proc/{pid}/stat").read().split()[2] == "Z", f"viewer {pid} still running"


def test_blank_detector_sees_a_blank_image(tmp_path):
    from PIL import Image

    blank = tmp_path / "blank.png"
    Image.new("RGB", (64, 48), (20, 20, 20)).save(blank)
    assert image_is_blank(blank)


def _tlog(tmp_path):
    os.environ.setdefault("MAVLINK20", "1")
    from groundstation.tlog import TlogWriter
    from protocols.mavlink import mavlink_module

    M = mavlink_module()
    tlog = tmp_path / "f.tlog"
    w = TlogWriter(str(tlog))
    for k in range(50):
        t_ms = 1000 + 20 * k
        w.write(M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3), 1e9 + k * 0.02)
        w.write(M.MAVLink_local_position_ned_message(t_ms, 0.0, 0.0, -1.0 - 0.01 * k, 0, 0,
                                                     -0.5), 1e9 + k * 0.02)
        w.write(M.MAVLink_position_target_local_ned_message(
            t_ms, 1, 0, 0.0, 0.0, -1.0 - 0.01 * k, 0, 0, -0.5, 0, 0, 0, 0, 0), 1e9 + k * 0.02)
    w.close()
    return tlog


def test_a_tlog_is_converted_for_the_viewer(tmp_path):
    from groundstation.flight import load_rrd
    from groundstation.replay import as_rrd

    rrd = as_rrd(_tlog(tmp_path))
    assert rrd.suffix == ".rrd" and rrd.exists()
    f = load_rrd(rrd)
    assert len(f.t_truth) == 50
    assert f.p_W[-1][2] == pytest.approx(1.49)  # NED down -1.49 -> ENU up 1.49
