import re
from pathlib import Path

import numpy as np
import pytest

from flightstack.params import load_params
from protocols.schema import ConfigError
from sitl.airframe import DEFAULT_AIRFRAME, load_airframe

G0 = 9.80665


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "af.toml"
    p.write_text(text)
    return p


def test_default_airframe_meets_the_survival_conditions():
    af = load_airframe()
    # control-pitfalls.md: 1.5-2.0 kg, arms >= 0.2 m, Jxx/Jyy >= 0.02, T/W >= 2.7 loaded.
    assert 1.5 <= af.mass_kg <= 2.0
    assert af.d_x_m >= 0.2 and af.d_y_m >= 0.2
    assert min(af.J_B[0, 0], af.J_B[1, 1]) >= 0.02
    assert 4 * af.f_max_N / ((af.mass_kg + 0.5) * G0) >= 2.7
    assert af.sigma_a_s == pytest.approx(0.025)
    # The paper's impact point is inside the rotor square and on the cylinder.
    assert 0.2 < af.d_x_m and 0.2 < af.d_y_m and af.contains_point(0.2, 0.2)


def test_G_matches_rotor_positions():
    af = load_airframe()
    f = np.array([1.0, 2.0, 3.0, 4.0])
    w = af.G @ f
    r = af.rotor_positions_B
    thrust_B = np.column_stack([np.zeros(4), np.zeros(4), f])
    tau = np.cross(r, thrust_B).sum(axis=0)
    assert w[0] == pytest.approx(f.sum())
    assert w[1:3] == pytest.approx(tau[:2])


def test_every_number_in_the_airframe_file_has_a_comment():
    commented = False
    for line in DEFAULT_AIRFRAME.read_text().splitlines():
        if line.startswith("#"):
            commented = True
        elif re.match(r"^[a-zA-Z_]+\s*=", line):
            assert commented, f"no source comment above: {line}"
            if not line.startswith(("d_x_m", "f_min_N")):  # pairs share one comment
                commented = False


def test_flightstack_vehicle_agrees_with_the_simulator_airframe():
    af = load_airframe()
    v = load_params().vehicle
    assert v.mass_kg == af.mass_kg
    assert np.allclose(v.J_B, af.J_B)
    assert np.allclose(v.G, af.G)
    assert (v.f_min_N, v.f_max_N, v.sigma_a_s) == (af.f_min_N, af.f_max_N, af.sigma_a_s)


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda t: t + "\nspare_kg = 1.0\n", "spare_kg"),
        (lambda t: re.sub(r"(?m)^c_tau_m.*$", "", t), "c_tau_m"),
        (lambda t: re.sub(r"(?m)^mass_kg.*$", "mass_kg = -1.0", t), "mass_kg"),
        (lambda t: re.sub(r"(?m)^mass_kg.*$", 'mass_kg = "heavy"', t), "mass_kg"),
        (lambda t: re.sub(r"(?m)^J_B_kgm2.*$", "J_B_kgm2 = [[1, 0], [0, 1]]", t), "J_B_kgm2"),
        (lambda t: re.sub(r"(?m)^J_B_kgm2.*$",
                          "J_B_kgm2 = [[0.04, 0.01, 0], [0, 0.04, 0], [0, 0, 0.08]]", t),
         "J_B_kgm2"),
        (lambda t: re.sub(r"(?m)^f_max_N.*$", "f_max_N = 2.0", t), "f_max_N"),
    ],
)
def test_bad_airframe_files_name_the_key(tmp_path, edit, key):
    path = _write(tmp_path, edit(DEFAULT_AIRFRAME.read_text()))
    with pytest.raises(ConfigError, match=key):
        load_airframe(path)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_airframe(tmp_path / "none.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_airframe(_write(tmp_path, "mass_kg = = 1"))
