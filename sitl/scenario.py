"""Scenarios as data: the paper's static and dynamic cases (Sec. IV-B).

* static: start hovering at rest; the payload hits at t_impact.
* idle: on the ground at the origin, rotors stopped, no payload: waiting
  for a ground station to arm and take off.
* dynamic: start on a circle of radius r at speed s (counter-clockwise seen
  from above, centre at the start altitude, yaw 0), with the attitude and body
  rate that the circle's differential flatness gives (Mellinger & Kumar 2011).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from protocols.rotation import quat_log, quat_mul, rot_to_quat

from .config import ScenarioDefaults

KINDS = ("static", "dynamic", "idle")

# Bounds of a payload drop: the schema's (sim.toml ``[scenario]``). Beyond them a
# request is refused: a finite but absurd one (1e308 kg, 1e308 m) overflowed the
# release time or turned the state into NaN and ended the simulator.
_SD = {f.name: f.metadata for f in fields(ScenarioDefaults)}
MAX_PAYLOAD_MASS_KG: float = _SD["payload_mass_kg"]["max"]
MAX_DROP_HEIGHT_M: float = _SD["drop_height_m"]["max"]


@dataclass(frozen=True)
class PayloadDrop:
    mass_kg: float  # m_P
    height_m: float  # h_P, fall height above the impact point
    impact_time_s: float  # t_impact, sim time of contact
    point_B: tuple[float, float]  # r_BP = [x, y, 0] in the body x-y plane, m

    def check(self, cylinder_radius_m: float) -> None:
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ValueError(f"payload mass must be positive, got {self.mass_kg}")
        if self.mass_kg > MAX_PAYLOAD_MASS_KG:
            raise ValueError(f"payload mass must be at most {MAX_PAYLOAD_MASS_KG} kg, "
                             f"got {self.mass_kg}")
        if not (math.isfinite(self.height_m) and self.height_m >= 0):
            raise ValueError(f"drop height must be zero or more, got {self.height_m}")
        if self.height_m > MAX_DROP_HEIGHT_M:
            raise ValueError(f"drop height must be at most {MAX_DROP_HEIGHT_M} m, "
                             f"got {self.height_m}")
        if not (math.isfinite(self.impact_time_s) and self.impact_time_s >= 0):
            raise ValueError(f"impact time must be zero or more, got {self.impact_time_s}")
        x, y = self.point_B
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError("impact point must be finite")
        if math.hypot(x, y) > cylinder_radius_m:  # no overflow for huge x, y
            raise ValueError(
                f"impact point ({x}, {y}) m is off the airframe "
                f"(radius {cylinder_radius_m} m)"
            )


@dataclass(frozen=True)
class Scenario:
    kind: str
    duration_s: float
    altitude_m: float
    circle_radius_m: float
    circle_speed_m_s: float
    payload: PayloadDrop | None
    seed: int

    @classmethod
    def from_defaults(cls, kind: str, d: ScenarioDefaults, seed: int = 0, **kw) -> Scenario:
        if kind not in KINDS:
            raise ValueError(f"scenario must be one of {', '.join(KINDS)}, got {kind!r}")
        base = cls(
            kind=kind,
            duration_s=d.duration_s,
            altitude_m=d.altitude_m,
            circle_radius_m=d.circle_radius_m,
            circle_speed_m_s=d.circle_speed_m_s,
            payload=PayloadDrop(
                d.payload_mass_kg, d.drop_height_m, d.impact_time_s, tuple(d.impact_point_m)
            ),
            seed=seed,
        )
        return replace(base, **kw)

    @property
    def circle_center_W(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.altitude_m])

    def initial_state(self, mass_kg: float, g: float):
        """(p_W, q_WB, v_W, omega_B, T) at t = 0."""
        if self.kind == "idle":
            return (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3), 0.0)
        if self.kind == "static":
            return (np.array([0.0, 0.0, self.altitude_m]), np.array([1.0, 0.0, 0.0, 0.0]),
                    np.zeros(3), np.zeros(3), mass_kg * g)
        return circle_state(self.circle_center_W, self.circle_radius_m,
                            self.circle_speed_m_s, 0.0, mass_kg, g)


def _circle_kinematics(c, r, s, t):
    th = s * t / r
    w = s / r
    p = c + r * np.array([math.cos(th), math.sin(th), 0.0])
    v = s * np.array([-math.sin(th), math.cos(th), 0.0])
    a = -r * w * w * np.array([math.cos(th), math.sin(th), 0.0])
    return p, v, a


def _flat_attitude(a_W, g):
    """z_B along a - g_W, heading x_C = x_W (yaw 0)."""
    t_W = a_W - np.array([0.0, 0.0, -g])
    z_B = t_W / np.linalg.norm(t_W)
    y_B = np.cross(z_B, [1.0, 0.0, 0.0])
    y_B /= np.linalg.norm(y_B)
    x_B = np.cross(y_B, z_B)
    return rot_to_quat(np.column_stack([x_B, y_B, z_B])), float(np.linalg.norm(t_W))


def circle_state(c, r, s, t, mass_kg, g):
    """Flat state on the circle at time t; omega_B from the attitude's derivative."""
    p, v, a = _circle_kinematics(c, r, s, t)
    q, t_norm = _flat_attitude(a, g)
    eps = 1e-5
    qm, _ = _flat_attitude(_circle_kinematics(c, r, s, t - eps)[2], g)
    qp, _ = _flat_attitude(_circle_kinematics(c, r, s, t + eps)[2], g)
    # omega_B = Log(q(t-eps)^-1 ⊗ q(t+eps)) / (2 eps)
    qm_inv = np.array([qm[0], -qm[1], -qm[2], -qm[3]])
    omega_B = quat_log(quat_mul(qm_inv, qp)) / (2 * eps)
    return p, q, v, omega_B, mass_kg * t_norm
