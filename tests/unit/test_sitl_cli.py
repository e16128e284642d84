import json
import subprocess
import sys

import numpy as np
import pytest


def _run(*args):
    return subprocess.run([sys.executable, "-m", "sitl.cli", *args], capture_output=True,
                          text=True, timeout=60)


def test_impact_json_has_the_documented_fields():
    r = _run("impact", "--mass", "0.5", "--height", "0.8", "--point", "0.2,0.2", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for key in ["payload_mass_kg", "impact_speed_m_s", "impulse_Ns", "mass_total_kg"]:
        assert isinstance(d[key], float)
    assert d["airframe"]["mass_kg"] == 1.9
    assert np.array(d["airframe"]["J_B_kgm2"]).shape == (3, 3)
    assert np.array(d["J_S_kgm2"]).shape == (3, 3)
    for key in ["dv_W_m_s", "domega_B_rad_s", "r_BM_m", "tau_CoM_B_Nm"]:
        assert len(d[key]) == 3
    assert d["impact_speed_m_s"] == pytest.approx(np.sqrt(2 * 9.80665 * 0.8))
    assert d["mass_total_kg"] == pytest.approx(2.4)
    assert d["r_BM_m"] == pytest.approx([0.2 * 0.5 / 2.4, 0.2 * 0.5 / 2.4, 0.0])


def test_impact_table_output():
    r = _run("impact", "--mass", "0.2", "--height", "0.2")
    assert r.returncode == 0 and "impulse I" in r.stdout


@pytest.mark.parametrize(
    "args, words",
    [
        (["--mass", "-0.5", "--height", "0.8"], "--mass"),
        (["--mass", "nan", "--height", "0.8"], "--mass"),
        (["--mass", "0.5", "--height", "-1"], "--height"),
        (["--mass", "0.5", "--height", "0.8", "--point", "0.4,0.4"], "off the airframe"),
        (["--mass", "0.5", "--height", "0.8", "--point", "0.4"], "--point"),
        (["--mass", "0.5", "--height", "0.8", "--airframe", "/nonexistent.toml"], "no such file"),
        (["--height", "0.8"], "--mass"),
    ],
)
def test_bad_arguments_get_one_line_and_exit_2(args, words):
    r = _run("impact", *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], r.stderr
    assert r.stdout == ""


def test_flightstack_params_lists_and_validates(tmp_path):
    r = subprocess.run([sys.executable, "-m", "flightstack.cli", "params", "--json"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    rows = {row["name"]: row for row in json.loads(r.stdout)}
    assert rows["nmpc.nodes"]["value"] == 20
    assert rows["vehicle.mass_kg"]["unit"] == "kg"
    bad = tmp_path / "p.toml"
    from flightstack.params import DEFAULT_PARAMS

    bad.write_text(DEFAULT_PARAMS.read_text().replace("nodes = 20", "nodes = 0"))
    r = subprocess.run([sys.executable, "-m", "flightstack.cli", "params", "--params", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "nmpc.nodes" in r.stderr


@pytest.mark.parametrize("argv, words", [
    (["start", "--sensing", "no-such"], "--sensing: 'no-such' is not a sensing profile"),
    (["start", "--sensing", ""], "--sensing: '' is not a sensing profile"),
])
def test_sitl_start_refuses_an_unknown_sensing_profile_with_one_line(argv, words):
    r = _run(*argv, "--no-zenoh", "--duration", "0.1")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "mocap" in lines[0], r.stderr
    assert r.stdout == ""
