"""``groundstation replay``: a headless screenshot of a flight log that is not blank
(where a Vulkan driver exists), and a .tlog converted on the fly."""

import pytest

from groundstation.replay import image_is_blank, vulkan_driver
from tests.groundstation.conftest import gs


@pytest.fixture(scope="module")
def flight_rrd(tmp_path_factory):
    from groundstation.rrd import bench_logging

    path = tmp_path_factory.mktemp("replay") / "flight.rrd"
    bench_logging(3.0, path)  # 3 s of synthetic truth + status at 500 Hz, as logged
    return path


@pytest.mark.skipif(vulkan_driver() is None,
                    reason="no Vulkan driver for rerun's headless renderer "
                           "(Debian: apt install mesa-vulkan-drivers)")
def test_replay_screenshot_is_not_blank(flight_rrd, tmp_path):
    png = tmp_path / "shot.png"
    r = gs("replay", flight_rrd, "--screenshot", png, timeout=240)
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 10_000
    assert not image_is_blank(png)
    assert "rendered" in r.stdout


def test_blank_detector_sees_a_blank_image(tmp_path):
    from PIL import Image

    blank = tmp_path / "blank.png"
    Image.new("RGB", (64, 48), (20, 20, 20)).save(blank)
    assert image_is_blank(blank)


def test_a_tlog_is_converted_for_the_viewer(tmp_path):
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from groundstation.replay import as_rrd
    from groundstation.rrd import load_rrd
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
    rrd = as_rrd(tlog)
    assert rrd.suffix == ".rrd" and rrd.exists()
    f = load_rrd(rrd)
    assert len(f.t_truth) == 50
    assert f.p_W[-1][2] == pytest.approx(1.49)  # NED down -1.49 -> ENU up 1.49
