"""Quaternion helpers (numpy): [w, x, y, z], Hamilton, q_WB maps body to world."""

from __future__ import annotations

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """R_WB of a unit quaternion."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_exp(dtheta: np.ndarray) -> np.ndarray:
    """Exp map of a rotation vector to a unit quaternion (Sola 2017, eq. 101)."""
    angle = float(np.linalg.norm(dtheta))
    if angle < 1e-12:
        return np.array([1.0, 0.5 * dtheta[0], 0.5 * dtheta[1], 0.5 * dtheta[2]]) / np.sqrt(
            1.0 + 0.25 * angle * angle
        )
    axis = dtheta / angle
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Log map of a unit quaternion to a rotation vector (shortest rotation)."""
    q = q if q[0] >= 0 else -q
    vn = float(np.linalg.norm(q[1:]))
    if vn < 1e-12:
        return 2.0 * q[1:]
    return 2.0 * np.arctan2(vn, q[0]) * q[1:] / vn


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions [w, x, y, z] (w >= 0) of rotation matrices R, (3, 3) or (n, 3, 3).

    Shepperd's method, vectorised: each row takes the branch of its largest
    of (trace, R00, R11, R22).
    """
    R = np.asarray(R, dtype=float)
    if R.ndim == 2:
        return rot_to_quat(R[None])[0]
    R00, R11, R22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    d = np.stack([R00 + R11 + R22, R00, R11, R22], axis=1)
    k = np.argmax(d, axis=1)
    s = 2.0 * np.sqrt(np.maximum(1.0 + 2.0 * d[np.arange(len(k)), k] - d[:, 0], 1e-300))
    a21, a12 = R[:, 2, 1], R[:, 1, 2]
    a02, a20 = R[:, 0, 2], R[:, 2, 0]
    a10, a01 = R[:, 1, 0], R[:, 0, 1]
    cand = np.array(
        [
            [0.25 * s, (a21 - a12) / s, (a02 - a20) / s, (a10 - a01) / s],
            [(a21 - a12) / s, 0.25 * s, (a01 + a10) / s, (a02 + a20) / s],
            [(a02 - a20) / s, (a01 + a10) / s, 0.25 * s, (a12 + a21) / s],
            [(a10 - a01) / s, (a02 + a20) / s, (a12 + a21) / s, 0.25 * s],
        ]
    )  # (branch, component, n)
    q = cand[k, :, np.arange(len(k))]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0.0] *= -1.0
    return q


def tilt_angle(q: np.ndarray) -> float:
    """Angle between z_B and z_W, rad."""
    R = quat_to_rot(q)
    return float(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))
