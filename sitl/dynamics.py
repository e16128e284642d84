"""Rigid-body quadrotor with rotor lag, as casadi SX functions stepped by RK4.

State  x = [p_W (3), q_WB (4), v_W (3), omega_B (3), f (4)]   (17 entries)
Input  u = rotor thrust commands (4), held constant over a step (zero-order hold)
Params P = [M, J_S (9, row-major), J_eff^-1 (9, row-major), r_BM_B (3),
            d_x, d_y, c_tau, sigma_a, g]                        (27 entries)

p and v are those of the geometric centre B (the paper's choice, Sec. II-B).
World frame ENU-like, z up, g_W = [0, 0, -g]; body FLU; q_WB = [w, x, y, z].

Two attached-payload models, selectable:

* ``paper``: eqs. 1-4 before impact and eqs. 10-11 after it, as written:
    p' = v                                                   (1)
    q' = q ⊗ [0, omega/2]                                    (2)
    v' = T z_B / M + g,            M = m + m_P               (3), (10)
    omega' = J_S^-1 [tau + tau_CoM - omega x J_S omega]      (4), (11)
  with tau_CoM = r_BM x (R_WB^T M g_W) (eq. 33, in body axes: the paper writes
  its level-attitude form [-r_BM2, r_BM1, 0] M g). J_eff^-1 = J_S^-1.
* ``rigid``: the exact Newton-Euler equations of the composite rigid body,
  written at B, which the paper simplifies by dropping the coupling terms
  (it "ignores the relative acceleration of the B frame and the M frame").
  With c = r_BM, a_B = R^T v', alpha = omega', F_B = T e3 + M R^T g_W:
    M (a_B + alpha x c + omega x (omega x c)) = F_B
    J_S alpha + omega x J_S omega + M c x a_B = tau + c x M R^T g_W
  Eliminating a_B gives J_C alpha = tau - omega x J_S omega
      + M c x (omega x (omega x c)) - c x T e3,  J_C = J_S - M ([c]^T [c])
  (J_C: the inertia about the composite CoM, parallel-axis theorem), then
  a_B = F_B / M - alpha x c - omega x (omega x c). J_eff^-1 = J_C^-1.

With no payload (M = m, J_S = J, r_BM = 0) both reduce to eqs. 1-4.
Rotor lag, eq. 7: f_i' = (u_i - f_i) / sigma_a. Thrust and torque from the
rotor thrusts through G of eq. 6: [T, tau] = G f.

The quaternion is renormalised after each RK4 step (it stays on S^3).
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from protocols.codegen import compiled

NX = 17
NU = 4
NP = 27
MODELS = ("paper", "rigid")

# Slices of the state vector.
P_W = slice(0, 3)
Q_WB = slice(3, 7)
V_W = slice(7, 10)
OMEGA_B = slice(10, 13)
F_ROT = slice(13, 17)


def quat_to_rot(q) -> ca.SX:
    """R_WB of a unit quaternion [w, x, y, z] (casadi)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def _quat_rate(q, omega_B):
    """Eq. 2: q' = q ⊗ [0, omega/2]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    p, r_, s = omega_B[0], omega_B[1], omega_B[2]
    return 0.5 * ca.vertcat(
        -x * p - y * r_ - z * s,
        w * p + y * s - z * r_,
        w * r_ - x * s + z * p,
        w * s + x * r_ - y * p,
    )


def _unpack(P):
    M = P[0]
    J_S = ca.reshape(P[1:10], 3, 3).T
    J_eff_inv = ca.reshape(P[10:19], 3, 3).T
    r_BM = P[19:22]
    d_x, d_y, c_tau, sigma_a, g = P[22], P[23], P[24], P[25], P[26]
    return M, J_S, J_eff_inv, r_BM, d_x, d_y, c_tau, sigma_a, g


def xdot(x, u, P, model: str):
    """Continuous dynamics x' = f(x, u; P) for the given attached-payload model."""
    M, J_S, J_eff_inv, c, d_x, d_y, c_tau, sigma_a, g = _unpack(P)
    q = x[Q_WB]
    v_W = x[V_W]
    omega = x[OMEGA_B]
    f = x[F_ROT]
    R = quat_to_rot(q)
    # Eqs. 5-6: [T, tau] = G f.
    T = f[0] + f[1] + f[2] + f[3]
    tau = ca.vertcat(
        d_y * (-f[0] - f[1] + f[2] + f[3]),
        d_x * (-f[0] + f[1] + f[2] - f[3]),
        c_tau * (-f[0] + f[1] - f[2] + f[3]),
    )
    g_W = ca.vertcat(0, 0, -g)
    g_B = R.T @ g_W
    e3 = ca.vertcat(0, 0, 1)
    if model == "paper":
        # Eq. 10 and eq. 11 with tau_CoM of eq. 33.
        v_dot = R @ (T * e3) / M + g_W
        tau_com = ca.cross(c, M * g_B)
        omega_dot = J_eff_inv @ (tau + tau_com - ca.cross(omega, J_S @ omega))
    elif model == "rigid":
        wxc = ca.cross(omega, c)
        wwc = ca.cross(omega, wxc)
        omega_dot = J_eff_inv @ (
            tau - ca.cross(omega, J_S @ omega) + M * ca.cross(c, wwc) - ca.cross(c, T * e3)
        )
        a_B = (T * e3) / M + g_B - ca.cross(omega_dot, c) - wwc
        v_dot = R @ a_B
    else:  # pragma: no cover - checked by the caller
        raise ValueError(f"unknown model {model!r}")
    f_dot = (u - f) / sigma_a  # eq. 7
    return ca.vertcat(v_W, _quat_rate(q, omega), v_dot, omega_dot, f_dot)


@cache
def step_function(model: str, h: float) -> ca.Function:
    """One explicit RK4 step of length h with u held, quaternion renormalised."""
    if model not in MODELS:
        raise ValueError(f"unknown dynamics model {model!r}; choose one of {MODELS}")
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    P = ca.SX.sym("P", NP)
    k1 = xdot(x, u, P, model)
    k2 = xdot(x + h / 2 * k1, u, P, model)
    k3 = xdot(x + h / 2 * k2, u, P, model)
    k4 = xdot(x + h * k3, u, P, model)
    xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    q = xn[Q_WB]
    xn = ca.vertcat(xn[0:3], q / ca.norm_2(q), xn[7:NX])
    return ca.Function(f"rk4_{model}", [x, u, P], [xn], ["x", "u", "P"], ["x_next"])


@cache
def derivative_function(model: str) -> ca.Function:
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    P = ca.SX.sym("P", NP)
    return ca.Function(f"xdot_{model}", [x, u, P], [xdot(x, u, P, model)])


def _fast(fn: ca.Function) -> ca.Function:
    return compiled(fn) or fn


class Stepper:
    """Allocation-free RK4 stepping through casadi's buffer interface.

    ``x`` is the state array, advanced in place by :meth:`step`; ``u`` and
    ``P`` are arrays the caller writes into. One call costs about 1-2 us (casadi's
    virtual machine) or well under 1 us (compiled).
    """

    def __init__(self, model: str, h: float):
        self.model = model
        self.h = h
        self.x = np.zeros(NX)
        self.u = np.zeros(NU)
        self.P = np.zeros(NP)
        self._out = np.zeros(NX)
        self._xd = np.zeros(NX)
        # Compiled to C when gcc is there (protocols.codegen: ~0.3 us a step instead of
        # ~1.8 us); the Functions are kept alive with their buffers.
        self._fn = _fast(step_function(model, h))
        self._buf, self._eval = self._fn.buffer()
        self._buf.set_arg(0, memoryview(self.x))
        self._buf.set_arg(1, memoryview(self.u))
        self._buf.set_arg(2, memoryview(self.P))
        self._buf.set_res(0, memoryview(self._out))
        self._dfn = _fast(derivative_function(model))
        self._dbuf, self._deval = self._dfn.buffer()
        self._dbuf.set_arg(0, memoryview(self.x))
        self._dbuf.set_arg(1, memoryview(self.u))
        self._dbuf.set_arg(2, memoryview(self.P))
        self._dbuf.set_res(0, memoryview(self._xd))

    def step(self) -> None:
        self._eval()
        self.x[:] = self._out

    def derivative(self) -> np.ndarray:
        """x' at the current state and input (a copy)."""
        self._deval()
        return self._xd.copy()


def pack_params(
    M: float,
    J_S: np.ndarray,
    r_BM_B: np.ndarray,
    d_x: float,
    d_y: float,
    c_tau: float,
    sigma_a: float,
    g: float,
    model: str,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Fill the parameter vector P for the given mass properties."""
    J_S = np.asarray(J_S, dtype=float)
    r = np.asarray(r_BM_B, dtype=float)
    if model == "paper":
        J_eff = J_S
    else:
        # Parallel-axis theorem: inertia about the composite CoM.
        J_eff = J_S - M * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    P = np.zeros(NP) if out is None else out
    P[0] = M
    P[1:10] = J_S.ravel()
    P[10:19] = np.linalg.inv(J_eff).ravel()
    P[19:22] = r
    P[22:27] = (d_x, d_y, c_tau, sigma_a, g)
    return P
