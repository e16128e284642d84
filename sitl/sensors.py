"""Noisy sensors: motion-capture-like odometry and an IMU (Sec. IV-A).

Odometry: p_meas = p + n_p, v_meas = v + n_v, q_meas = q ⊗ Exp(dtheta) with
dtheta ~ N(0, sigma_theta^2 I) (the exponential map, Sola 2017), omega from
the gyro. IMU: specific force f_B = R_WB^T (a_W - g_W) + n_a at B, and the
gyro omega_B + n_omega. Every draw comes from one seeded numpy Generator, so
the same seed gives the same samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import SensorParams


@dataclass(frozen=True, slots=True)
class SensorSample:
    t: float  # sample time, s (simulator clock)
    p_W: np.ndarray  # odometry position, m
    q_WB: np.ndarray  # odometry attitude
    v_W: np.ndarray  # odometry velocity, m/s
    omega_B: np.ndarray  # gyro, rad/s
    accel_B: np.ndarray  # specific force, m/s^2


_BLOCK = 512  # samples of noise drawn at a time (the same stream as 15 at a time)


class Sensors:
    def __init__(self, params: SensorParams, seed: int):
        self.params = params
        self.rng = np.random.default_rng(seed)
        self._noise: list[list[float]] = []
        self._next = 0

    def _draw(self) -> list[float]:
        """The next 15 standard normals. Drawn _BLOCK samples at a time: numpy's
        Generator fills sequentially, so the stream is the one 15-at-a-time draws give
        (tests/unit/test_sensors.py checks it)."""
        if self._next == len(self._noise):
            self._noise = self.rng.standard_normal((_BLOCK, 15)).tolist()
            self._next = 0
        n = self._noise[self._next]
        self._next += 1
        return n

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
        """One sample; the vectors are numpy arrays, computed in plain floats (a few
        3-vectors: about 5x faster than numpy calls)."""
        p, q, v, w, a = self.sample_lists(p_W, q_WB, v_W, omega_B, a_W, g)
        return SensorSample(t=t, p_W=np.array(p), q_WB=np.array(q), v_W=np.array(v),
                            omega_B=np.array(w), accel_B=np.array(a))

    def sample_lists(self, p_W, q_WB, v_W, omega_B, a_W, g: float) -> tuple[list, ...]:
        """:meth:`sample`'s (p_W, q_WB, v_W, omega_B, accel_B) as float lists (the
        simulator's 500 Hz path, which packs them straight into MAVLink)."""
        s = self.params
        n = self._draw()
        w, x, y, z = q_WB.tolist()
        # q_meas = q (x) Exp(dtheta), dtheta = sigma_theta n[6:9] (Sola 2017, eq. 101)
        st = s.sigma_theta_rad
        d0, d1, d2 = st * n[6], st * n[7], st * n[8]
        ang = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if ang < 1e-12:
            k = 1.0 / math.sqrt(1.0 + 0.25 * ang * ang)
            ew, ex, ey, ez = k, 0.5 * k * d0, 0.5 * k * d1, 0.5 * k * d2
        else:
            k = math.sin(0.5 * ang) / ang
            ew, ex, ey, ez = math.cos(0.5 * ang), k * d0, k * d1, k * d2
        qw = w * ew - x * ex - y * ey - z * ez
        qx = w * ex + x * ew + y * ez - z * ey
        qy = w * ey - x * ez + y * ew + z * ex
        qz = w * ez + x * ey - y * ex + z * ew
        qn = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        # f_B = R_WB^T (a_W - g_W) + n_a, g_W = [0, 0, -g]
        a0, a1, a2 = a_W.tolist()
        a2 += g
        f0 = (1 - 2 * (y * y + z * z)) * a0 + 2 * (x * y + w * z) * a1 + 2 * (x * z - w * y) * a2
        f1 = 2 * (x * y - w * z) * a0 + (1 - 2 * (x * x + z * z)) * a1 + 2 * (y * z + w * x) * a2
        f2 = 2 * (x * z + w * y) * a0 + 2 * (y * z - w * x) * a1 + (1 - 2 * (x * x + y * y)) * a2
        sp, sv, so, sa = s.sigma_p_m, s.sigma_v_m_s, s.sigma_omega_rad_s, s.sigma_accel_m_s2
        p0, p1, p2 = p_W.tolist()
        v0, v1, v2 = v_W.tolist()
        w0, w1, w2 = omega_B.tolist()
        return ([p0 + sp * n[0], p1 + sp * n[1], p2 + sp * n[2]],
                [qw * qn, qx * qn, qy * qn, qz * qn],
                [v0 + sv * n[3], v1 + sv * n[4], v2 + sv * n[5]],
                [w0 + so * n[9], w1 + so * n[10], w2 + so * n[11]],
                [f0 + sa * n[12], f1 + sa * n[13], f2 + sa * n[14]])
