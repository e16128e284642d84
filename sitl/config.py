"""Simulator parameters (sitl/sim.toml) as a validated frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from protocols.schema import ConfigError, load_file, param

from .dynamics import MODELS

DEFAULT_SIM = Path(__file__).with_name("sim.toml")


@dataclass(frozen=True)
class PhysicsParams:
    dt_s: float = param(unit="s", min=1e-5, max=0.01, doc="RK4 step")
    sample_rate_hz: float = param(unit="Hz", min=10.0, max=10000.0, doc="sensor/HIL rate")
    model: str = param(unit="", doc="attached-payload model: paper or rigid")
    g_m_s2: float = param(unit="m/s^2", min=9.0, max=10.0, doc="gravity")

    def validate(self) -> None:
        if self.model not in MODELS:
            raise ConfigError(f"physics.model: {self.model!r} is not one of {', '.join(MODELS)}")
        ratio = 1.0 / (self.sample_rate_hz * self.dt_s)
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                "physics.sample_rate_hz: the sample period must be a whole number of steps"
            )

    @property
    def steps_per_sample(self) -> int:
        return round(1.0 / (self.sample_rate_hz * self.dt_s))


@dataclass(frozen=True)
class SensorParams:
    sigma_p_m: float = param(unit="m", min=0.0, max=1.0, doc="position noise std")
    sigma_v_m_s: float = param(unit="m/s", min=0.0, max=1.0, doc="velocity noise std")
    sigma_theta_rad: float = param(unit="rad", min=0.0, max=0.5, doc="attitude noise std")
    sigma_omega_rad_s: float = param(unit="rad/s", min=0.0, max=1.0, doc="gyro noise std")
    sigma_accel_m_s2: float = param(unit="m/s^2", min=0.0, max=5.0, doc="accel noise std")


@dataclass(frozen=True)
class ScenarioDefaults:
    duration_s: float = param(unit="s", min=0.01, max=3600.0, doc="run length")
    altitude_m: float = param(unit="m", min=0.0, max=1000.0, doc="start altitude")
    circle_radius_m: float = param(unit="m", min=0.1, max=100.0, doc="circle radius")
    circle_speed_m_s: float = param(unit="m/s", min=0.0, max=20.0, doc="circle speed")
    payload_mass_kg: float = param(unit="kg", min=0.0, max=20.0, doc="payload mass m_P")
    drop_height_m: float = param(unit="m", min=0.0, max=100.0, doc="drop height h_P")
    impact_time_s: float = param(unit="s", min=0.0, max=3600.0, doc="time of contact")
    impact_point_m: tuple[float, ...] = param(unit="m", length=2, doc="r_BP [x, y]")


@dataclass(frozen=True)
class SimParams:
    physics: PhysicsParams
    sensors: SensorParams
    scenario: ScenarioDefaults


def load_sim_params(path: str | Path | None = None) -> SimParams:
    return load_file(SimParams, DEFAULT_SIM if path is None else path)
