"""Typed records passed between the control blocks.

Frames: world W is ENU-like with z up, gravity g_W = [0, 0, -g]; body B is
x forward, y left, z along the collective thrust (FLU). Quaternions are
[w, x, y, z], Hamilton, q_WB maps body vectors to world vectors. SI units.

The NMPC's state vector is x = [p_W (3), q_WB (4), v_W (3), omega_B (3)]
(13 entries, the paper's order of Sec. III-A) and its input is
c_d = [T_d, omega_c_B (3)].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NX = 13  # [p_W, q_WB, v_W, omega_B]
NU = 4  # [T_d, omega_c_B]


@dataclass(frozen=True, slots=True)
class Measurement:
    """The state the controller sees (noisy, as from motion capture + gyro)."""

    t: float  # sample time from the simulator clock, s
    p_W: np.ndarray  # position of the geometric centre, m
    q_WB: np.ndarray  # attitude, unit quaternion [w, x, y, z]
    v_W: np.ndarray  # velocity of the geometric centre, m/s
    omega_B: np.ndarray  # body rate, rad/s

    def as_x(self) -> np.ndarray:
        return np.concatenate([self.p_W, self.q_WB, self.v_W, self.omega_B])


@dataclass(frozen=True, slots=True)
class ReferenceWindow:
    """Full-state reference over the NMPC horizon.

    x_ref[k] is the reference state at t0 + k * dt (k = 0..N), u_ref[k] the
    reference input [T, omega_B] at t0 + k * dt (k = 0..N-1).
    """

    t0: float
    dt: float
    x_ref: np.ndarray  # (N + 1, 13)
    u_ref: np.ndarray  # (N, 4)
