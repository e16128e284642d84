"""Airframe parameters: one TOML file validated into a frozen dataclass.

The control-effectiveness matrix G (eq. 6) is built here from the rotor
geometry, in one place.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from protocols.schema import ConfigError, load_file, param

DEFAULT_AIRFRAME = Path(__file__).with_name("airframes") / "x650.toml"


@dataclass(frozen=True)
class Airframe:
    name: str = param(unit="", doc="airframe name")
    mass_kg: float = param(unit="kg", min=0.05, max=50.0, doc="take-off mass m without payload")
    J_B_kgm2: tuple[tuple[float, ...], ...] = param(
        unit="kg m^2", length=3, doc="inertia J about the geometric centre, body axes"
    )
    d_x_m: float = param(unit="m", min=0.01, max=2.0, doc="rotor distance from the x_B axis")
    d_y_m: float = param(unit="m", min=0.01, max=2.0, doc="rotor distance from the y_B axis")
    c_tau_m: float = param(unit="m", min=0.0, max=0.2, doc="rotor drag-torque constant Q/F")
    f_min_N: float = param(unit="N", min=0.0, max=100.0, doc="lowest rotor thrust")
    f_max_N: float = param(unit="N", min=0.1, max=200.0, doc="highest rotor thrust")
    sigma_a_s: float = param(unit="s", min=1e-4, max=1.0, doc="rotor time constant (eq. 7)")
    cylinder_radius_m: float = param(
        unit="m", min=0.01, max=2.0, doc="radius of the smooth cylinder of the impact model"
    )

    def validate(self) -> None:
        J = np.asarray(self.J_B_kgm2, dtype=float)
        if J.shape != (3, 3):
            raise ConfigError("J_B_kgm2: expected a 3x3 matrix")
        if not np.allclose(J, J.T):
            raise ConfigError("J_B_kgm2: must be symmetric")
        eig = np.linalg.eigvalsh(J)
        if eig.min() <= 0.0:
            raise ConfigError("J_B_kgm2: must be positive definite")
        # Triangle inequality of principal moments (any real rigid body).
        a, b, c = np.sort(eig)
        if a + b < c * (1 - 1e-9):
            raise ConfigError("J_B_kgm2: principal moments violate the triangle inequality")
        if self.f_min_N >= self.f_max_N:
            raise ConfigError("f_min_N: must be below f_max_N")
        if 4 * self.f_max_N <= self.mass_kg * 9.80665:
            raise ConfigError("f_max_N: four rotors cannot lift the airframe")

    @cached_property
    def J_B(self) -> np.ndarray:
        return np.asarray(self.J_B_kgm2, dtype=float)

    @cached_property
    def G(self) -> np.ndarray:
        """Control-effectiveness matrix of eq. 6: [T, tau_B] = G f."""
        dx, dy, c = self.d_x_m, self.d_y_m, self.c_tau_m
        return np.array(
            [
                [1.0, 1.0, 1.0, 1.0],
                [-dy, -dy, dy, dy],
                [-dx, dx, dx, -dx],
                [-c, c, -c, c],
            ]
        )

    @cached_property
    def rotor_positions_B(self) -> np.ndarray:
        """Rotor centres in the body frame (4 x 3), consistent with G."""
        dx, dy = self.d_x_m, self.d_y_m
        return np.array([[dx, -dy, 0.0], [-dx, -dy, 0.0], [-dx, dy, 0.0], [dx, dy, 0.0]])

    def contains_point(self, x: float, y: float) -> bool:
        """Is (x, y) in the body x-y plane on the impact cylinder's top face?"""
        return x * x + y * y <= self.cylinder_radius_m**2

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "mass_kg": self.mass_kg,
            "J_B_kgm2": [list(r) for r in self.J_B_kgm2],
            "d_x_m": self.d_x_m,
            "d_y_m": self.d_y_m,
            "c_tau_m": self.c_tau_m,
            "f_min_N": self.f_min_N,
            "f_max_N": self.f_max_N,
            "sigma_a_s": self.sigma_a_s,
            "cylinder_radius_m": self.cylinder_radius_m,
        }


def load_airframe(path: str | Path | None = None) -> Airframe:
    """Load and validate an airframe TOML file (the X650 default when None)."""
    return load_file(Airframe, DEFAULT_AIRFRAME if path is None else path)
