"""Payload impact and attachment (paper Sec. II-C, II-D and Appendix A).

The vehicle is a smooth cylinder; the payload a particle of mass m_P that
hits the top face at r_BP = [x, y, 0] (body frame) and then stays attached.

Impact (perfectly inelastic along the contact normal n_q, which points into
the cylinder: for the top face n_q = -z_B). Momentum balance, eqs. 28-30:
    m (v+ - v-)                 =  I n_q                                  (28)
    m_P (v_P+ - v_P-)           = -I n_q                                  (29)
    J (omega+ - omega-)         =  I r_BP x n_q                           (30)
and equal normal velocities of the contact point afterwards, eq. 31:
    (v+ + omega+ x r_BP) . n_q  =  v_P+ . n_q
The paper writes eq. 31 as a vector equality; with a scalar impulse along
n_q (a smooth surface) only its normal component can hold, and that is the
component the paper's own solution for I satisfies. Solving,
    I  = (v_P- - v- - omega- x r_BP) . n_q / mu                           (32)
    mu = 1/m + 1/m_P + [J^-1 (r_BP x n_q) x r_BP] . n_q
and eqs. 8-9 give the jumps. All vectors here are in body axes; J is the
vehicle's inertia about B (its CoM before impact).

Attachment (eqs. 10-11, 33-34). The composite has mass M = m + m_P and
    J_S   = J + m_P ([r_BP]^T [r_BP])      (parallel-axis theorem, point mass)
    r_BM  = m_P / (m + m_P) r_BP           (definition of the centre of mass)
    tau_CoM = r_BM x M g_B = m_P r_BP x g_B
Paper slip: eq. 34 prints r_BM = m / (m + m_P) r_BP. By the definition of the
centre of mass, (m * 0 + m_P r_BP) / (m + m_P) = m_P / (m + m_P) r_BP; the
printed form would put the CoM of a 1.9 kg vehicle with a 0.5 kg payload
0.79 of the way to the payload. We follow the physics.

After attachment the payload moves with the body. Its velocity along the
surface (tangential to n_q) is not matched by the impulse of a smooth
cylinder; the paper's attachment ("no longer moves relative to the
quadrotor") discards that difference. In the static scenario the payload
falls vertically onto a level hovering body and the difference is zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocols.rotation import quat_to_rot


@dataclass(frozen=True, slots=True)
class ImpactResult:
    impulse_Ns: float  # I >= 0 of eq. 32
    n_B: np.ndarray  # contact normal n_q, body axes
    dv_W: np.ndarray  # velocity jump of B, eq. 8, world axes
    domega_B: np.ndarray  # body-rate jump, eq. 9
    v_P_after_W: np.ndarray  # payload velocity after the impulse (eq. 29), world axes


@dataclass(frozen=True, slots=True)
class MassProperties:
    """Mass properties of the (possibly loaded) vehicle about its geometric centre B."""

    mass_kg: float  # M = m + m_P
    J_S_B: np.ndarray  # inertia about B, body axes
    r_BM_B: np.ndarray  # centre of mass relative to B, body axes

    def tau_com_B(self, q_WB: np.ndarray, g: float) -> np.ndarray:
        """Gravity torque about B, eq. 33: tau_CoM = r_BM x (M R_WB^T g_W)."""
        g_B = quat_to_rot(q_WB).T @ np.array([0.0, 0.0, -g])
        return np.cross(self.r_BM_B, self.mass_kg * g_B)


def impact(
    m: float,
    J_B: np.ndarray,
    m_P: float,
    r_BP_B: np.ndarray,
    q_WB: np.ndarray,
    v_W: np.ndarray,
    omega_B: np.ndarray,
    v_P_W: np.ndarray,
) -> ImpactResult:
    """Impulse and state jumps of a particle hitting the top face (eqs. 8-9, 28-32)."""
    R = quat_to_rot(q_WB)
    n_B = np.array([0.0, 0.0, -1.0])  # into the cylinder through its top face
    r = np.asarray(r_BP_B, dtype=float)
    v_B = R.T @ v_W
    v_P_B = R.T @ v_P_W
    J_inv = np.linalg.inv(J_B)
    k = J_inv @ np.cross(r, n_B)
    mu = 1.0 / m + 1.0 / m_P + float(np.dot(np.cross(k, r), n_B))  # eq. 32
    approach = float(np.dot(v_P_B - v_B - np.cross(omega_B, r), n_B))
    impulse = max(0.0, approach / mu)  # no pulling impulse if already separating
    dv_B = impulse / m * n_B  # eq. 8
    domega_B = impulse * k  # eq. 9
    v_P_after_B = v_P_B - impulse / m_P * n_B  # eq. 29
    return ImpactResult(
        impulse_Ns=impulse,
        n_B=n_B,
        dv_W=R @ dv_B,
        domega_B=domega_B,
        v_P_after_W=R @ v_P_after_B,
    )


def attached(m: float, J_B: np.ndarray, m_P: float, r_BP_B: np.ndarray) -> MassProperties:
    """Mass properties with the payload attached at r_BP (eqs. 10-11, 33-34, corrected)."""
    r = np.asarray(r_BP_B, dtype=float)
    J_S = np.asarray(J_B, dtype=float) + m_P * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    r_BM = m_P / (m + m_P) * r
    return MassProperties(mass_kg=m + m_P, J_S_B=J_S, r_BM_B=r_BM)


def unloaded(m: float, J_B: np.ndarray) -> MassProperties:
    return MassProperties(mass_kg=m, J_S_B=np.asarray(J_B, dtype=float), r_BM_B=np.zeros(3))


def fall_time(height_m: float, g: float) -> float:
    """Time to fall height h from rest: t = sqrt(2 h / g)."""
    return float(np.sqrt(2.0 * height_m / g))


def impact_speed(height_m: float, g: float) -> float:
    """Speed after falling height h from rest: sqrt(2 g h)."""
    return float(np.sqrt(2.0 * g * height_m))
