"""Noisy sensors: motion-capture-like odometry and an IMU (Sec. IV-A).

Odometry: p_meas = p + n_p, v_meas = v + n_v, q_meas = q ⊗ Exp(dtheta) with
dtheta ~ N(0, sigma_theta^2 I) (the exponential map, Sola 2017), omega from
the gyro. IMU: specific force f_B = R_WB^T (a_W - g_W) + n_a at B, and the
gyro omega_B + n_omega. Every draw comes from one seeded numpy Generator, so
the same seed gives the same samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocols.rotation import quat_exp, quat_mul, quat_to_rot

from .config import SensorParams


@dataclass(frozen=True, slots=True)
class SensorSample:
    t: float  # sample time, s (simulator clock)
    p_W: np.ndarray  # odometry position, m
    q_WB: np.ndarray  # odometry attitude
    v_W: np.ndarray  # odometry velocity, m/s
    omega_B: np.ndarray  # gyro, rad/s
    accel_B: np.ndarray  # specific force, m/s^2


class Sensors:
    def __init__(self, params: SensorParams, seed: int):
        self.params = params
        self.rng = np.random.default_rng(seed)

    def sample(
        self,
        t: float,
        p_W: np.ndarray,
        q_WB: np.ndarray,
        v_W: np.ndarray,
        omega_B: np.ndarray,
        a_W: np.ndarray,
        g: float,
    ) -> SensorSample:
        s = self.params
        n = self.rng.standard_normal(15)
        dtheta = s.sigma_theta_rad * n[6:9]
        q = quat_mul(q_WB, quat_exp(dtheta))
        f_B = quat_to_rot(q_WB).T @ (a_W - np.array([0.0, 0.0, -g]))
        return SensorSample(
            t=t,
            p_W=p_W + s.sigma_p_m * n[0:3],
            q_WB=q / np.linalg.norm(q),
            v_W=v_W + s.sigma_v_m_s * n[3:6],
            omega_B=omega_B + s.sigma_omega_rad_s * n[9:12],
            accel_B=f_B + s.sigma_accel_m_s2 * n[12:15],
        )
