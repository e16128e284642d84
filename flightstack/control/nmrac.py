"""NMRAC: an Euler-angle nonlinear MIMO MRAC, the paper's baseline [maki2020model].

The DCA paper describes [maki2020model] only as "a nonlinear multi-input
multi-output MRAC adapting to the changes of the inertia matrix and center of
gravity position", using Euler angles, which "will lead to loss of control due
to singularity issues under large impact disturbances" (Sec. I, Remark 3). No
public copy of that controller was found (../shared/notes/baselines-and-anchors.md),
so everything below is this module's own design of that kind, built from
textbook parts; equation labels (N-x) are this module's own.

Outer loop, position PD with the trajectory's acceleration as feed-forward:

    a_cmd = a_ref + K_p,pos (p_ref - p) + K_d,pos (v_ref - v)                      (N-1)
    F_d   = m_hat (a_cmd - g_W)   (tilt of F_d bounded by tilt_max, F_d,z >= 0.2 m_hat g)
    T     = F_d . z_B  = m_hat (a_cmd - g_W) . z_B                                 (N-2)

Desired attitude as ZYX Euler angles eta = [phi, theta, psi] (R = Rz(psi) Ry(theta)
Rx(phi)), yaw from the reference heading; with f = Rz(-psi_d) F_d:

    theta_d = atan2(f_x, f_z),  phi_d = atan2(-f_y, sqrt(f_x^2 + f_z^2))            (N-3)

Euler kinematics, omega_B = W(eta) eta', singular at theta = +-90 deg (det W = cos theta):

    W = [[1, 0, -s_th], [0, c_ph, s_ph c_th], [0, -s_ph, c_ph c_th]]                (N-4)

Attitude reference model (per axis, the form the brief gives):

    eta_m'' = -K_d eta_m' - K_p (eta_m - eta_d)                                     (N-5)

Adaptive attitude law: a Slotine-Li composite-error MRAC (Slotine & Li, "Applied
Nonlinear Control", 1991, Sec. 9.2) written on Euler-angle errors. With
e = eta - eta_m (angles wrapped to (-pi, pi]):

    eta_r' = eta_m' - Lambda e,      eta_r'' = eta_m'' - Lambda e'                    (N-6)
    omega_r = W eta_r',              alpha_r = W eta_r'' + W' eta_r'
    s = omega - omega_r = W (e' + Lambda e)                                          (N-7)
    Y(alpha_r, omega, g_B) theta = J alpha_r + omega x J omega - c x g_B             (N-8)
    tau = Y theta_hat - K_s s                                                        (N-9)
    theta_hat' = -Gamma Y^T s - mu ||s|| (theta_hat - theta_0),  then projection   (N-10)

with theta = [J11, J22, J33, J12, J23, J13, c_x, c_y], c = [c_x, c_y, 0] the first
moment of mass about B (M r_BM = m_P r_BP, kg m), so c x g_B = tau_CoM of the
sitl's eq. 33 (the payload sits in the body x-y plane, as in the paper).
Plant J s' = tau + c x g_B - omega x J omega - J alpha_r = Y theta_tilde - K_s s, so
V = 1/2 s^T J s + 1/2 theta_tilde^T Gamma^-1 theta_tilde gives V' = -s^T K_s s with
(N-10) at mu = 0: s -> 0 (Barbalat), hence e' + Lambda e -> 0 while W is regular.
The e-modification pulls towards the nominal theta_0 = [J of [vehicle], 0, 0],
not towards zero (../shared/notes/control-pitfalls.md), and every entry is
clipped to [theta_min, theta_max] (discrete projection). Adaptation is frozen
while any rotor saturated at the previous sample (the torque applied was then not
tau; the same idea as the Rate MRAC's freeze).

Mass: a direct MRAC on the velocity along the thrust, the structure of the
paper's Thrust MRAC (eqs. 15-17) with the mass estimate itself as the gain. With
s_T = T_applied / m_hat the specific thrust the law intended,

    v_m' = s_T z_B + g_W + L_v (v - v_m)                                             (N-11)
    m_hat' = -Gamma_m s_T (v - v_m) . z_B,  projected on [m_min, m_max]              (N-12)

(plant v' = (m_hat / M) s_T z_B + g_W, so e' = -L_v e + (m_hat - M) s_T z_B / M and
V = 1/2 e^T e + (m_hat - M)^2 / (2 M Gamma_m) gives V' = -e^T L_v e).

Discretisation at the inner step dt: the reference model (N-5) exactly (the
2x2 matrix exponential per axis, eta_d held); (N-10) and (N-12) by forward
Euler with the e-mod decay exact; v_m as in thrust_mrac.py.

Failure handling (the baseline's documented weakness is kept: nothing here
regularises W): when |cos theta| < cos_pitch_min, or any input, state or output
is non-finite, the step returns hover-ish commands (T = m_hat g clipped, tau = 0,
allocated) without updating any state, and reports status 1 (singular W) or 2
(non-finite) in ControlStatus.nmpc_status; the closed loop then marks the run
failed on its own criteria (tilt, NaN, position error).

ControlStatus: T_d_N = T_a_N = T of (N-2); omega_d_B = omega_r; tau_a_B = tau of
(N-9); k_t = m_hat / m; gamma = [J11, J22, J33, J12, J23, J13, tau_CoM1, tau_CoM2]
with tau_CoM at level attitude (-g c_y, g c_x) to compare with the Rate MRAC's
gamma; e_v_W = v - v_m; e_omega_B = s. There is no NMPC: nmpc_ran = False,
nmpc_solve_s = NaN, x_pred = None.
"""

from __future__ import annotations

import math

import numpy as np

from flightstack.params import FlightParams
from protocols.rotation import quat_to_rot

from .allocation import Allocator
from .base import ControllerBase, ControlStatus
from .types import Measurement

STATUS_OK = 0
STATUS_SINGULAR = 1  # |cos pitch| < cos_pitch_min: W(eta) not invertible
STATUS_NONFINITE = 2  # NaN or inf in the measurement or the computed command


def euler_zyx(R: np.ndarray) -> np.ndarray:
    """[phi, theta, psi] of R = Rz(psi) Ry(theta) Rx(phi); theta in [-pi/2, pi/2]."""
    return np.array(
        [
            math.atan2(R[2, 1], R[2, 2]),
            -math.asin(max(-1.0, min(1.0, R[2, 0]))),
            math.atan2(R[1, 0], R[0, 0]),
        ]
    )


def euler_W(eta: np.ndarray) -> np.ndarray:
    """W(eta) of (N-4): omega_B = W eta'."""
    sp, cp = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    return np.array([[1.0, 0.0, -st], [0.0, cp, sp * ct], [0.0, -sp, cp * ct]])


def euler_rates(eta: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """eta' = W(eta)^-1 omega in closed form; the 1/cos(theta) is the singularity."""
    sp, cp = math.sin(eta[0]), math.cos(eta[0])
    ct = math.cos(eta[1])
    tt = math.tan(eta[1])
    w1, w2, w3 = omega.tolist()
    a = sp * w2 + cp * w3
    return np.array([w1 + tt * a, cp * w2 - sp * w3, a / ct])


def euler_W_dot(eta: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
    """dW/dt along eta' (N-4)."""
    sp, cp = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    dp, dt = eta_dot[0], eta_dot[1]
    return np.array(
        [
            [0.0, 0.0, -ct * dt],
            [0.0, -sp * dp, cp * ct * dp - sp * st * dt],
            [0.0, -cp * dp, -sp * ct * dp - cp * st * dt],
        ]
    )


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def regressor(alpha: np.ndarray, omega: np.ndarray, g_B: np.ndarray) -> np.ndarray:
    """Y (3x8) of (N-8): Y theta = J alpha + omega x J omega - c x g_B."""
    def jmap(a):  # J a = M(a) [J11, J22, J33, J12, J23, J13]
        a1, a2, a3 = a
        return np.array(
            [[a1, 0.0, 0.0, a2, 0.0, a3], [0.0, a2, 0.0, a1, a3, 0.0], [0.0, 0.0, a3, 0.0, a2, a1]]
        )

    w1, w2, w3 = omega
    skew_w = np.array([[0.0, -w3, w2], [w3, 0.0, -w1], [-w2, w1, 0.0]])
    Y = np.empty((3, 8))
    Y[:, :6] = jmap(alpha) + skew_w @ jmap(omega)
    gx, gy, gz = g_B
    # -c x g_B with c = [c_x, c_y, 0]: c x g = [c_y g_z, -c_x g_z, c_x g_y - c_y g_x]
    Y[:, 6] = [0.0, gz, -gy]
    Y[:, 7] = [-gz, 0.0, gx]
    return Y


def _expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential, scaling and squaring with a Taylor series (small matrices)."""
    n = max(0, int(math.ceil(math.log2(max(np.abs(A).sum(axis=1).max(), 1e-300)))) + 1)
    As = A / 2.0**n
    E = np.eye(len(A))
    term = np.eye(len(A))
    for k in range(1, 16):
        term = term @ As / k
        E = E + term
    for _ in range(n):
        E = E @ E
    return E


class Nmrac(ControllerBase):
    """The Euler-angle NMRAC baseline behind the Controller interface."""

    NTHETA = 8
    #: The parameter sections the controller is built from (as NmpcOuterLoop.PARAM_SECTIONS).
    PARAM_SECTIONS = ("vehicle", "nmrac", "allocation", "cascade")

    @staticmethod
    def check(params: FlightParams) -> None:
        """ValueError if the controller cannot be built from ``params`` (its
        constructor's checks; flightstack.config.check_buildable runs them)."""
        v, p = params.vehicle, params.nmrac
        J = v.J_B
        theta_0 = np.array([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[1, 2], J[0, 2], 0.0, 0.0])
        if np.any(theta_0 < np.asarray(p.theta_min)) or np.any(theta_0 > np.asarray(p.theta_max)):
            raise ValueError("nmrac: the nominal theta_0 lies outside [theta_min, theta_max]")
        if not p.m_min_kg <= float(v.mass_kg) <= p.m_max_kg:
            raise ValueError("nmrac: the nominal mass lies outside [m_min_kg, m_max_kg]")
        Allocator.check(params.allocation, v)

    def __init__(self, params: FlightParams, trajectory, name: str = "nmrac"):
        self.check(params)
        self.name = name
        self.params = params
        self.vehicle = v = params.vehicle
        p = params.nmrac
        self.p = p
        self.m = float(v.mass_kg)
        self.g = float(v.g_m_s2)
        self.g_W = np.array([0.0, 0.0, -self.g])
        self.inner_dt = 1.0 / params.cascade.inner_rate_hz
        self.K_p_pos = np.asarray(p.K_p_pos, dtype=float)
        self.K_d_pos = np.asarray(p.K_d_pos, dtype=float)
        self.tan_tilt_max = math.tan(p.tilt_max_rad)
        self.Lambda = np.asarray(p.Lambda, dtype=float)
        self.K_s = np.asarray(p.K_s, dtype=float)
        self.Gamma = np.asarray(p.Gamma, dtype=float)
        self.mu = float(p.mu)
        self.theta_min = np.asarray(p.theta_min, dtype=float)
        self.theta_max = np.asarray(p.theta_max, dtype=float)
        self.L_v = np.asarray(p.L_v, dtype=float)
        J = v.J_B
        self.theta_0 = np.array([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[1, 2], J[0, 2], 0.0, 0.0])
        self.T_max = 4.0 * float(v.f_max_N)
        self.alloc = Allocator(params.allocation, v)
        # exact discretisation of (N-5) per axis: [eta_m, eta_m'] <- Ad [.] + Bd eta_d
        dt = self.inner_dt
        self._Ad, self._Bd = [], []
        for kp, kd in zip(p.K_p_att, p.K_d_att, strict=True):
            M = np.zeros((3, 3))
            M[0, 1] = 1.0
            M[1, 0], M[1, 1], M[1, 2] = -kp, -kd, kp
            E = _expm(M * dt)
            self._Ad.append(E[:2, :2])
            self._Bd.append(E[:2, 2])
        self._Ad = np.array(self._Ad)  # (3, 2, 2)
        self._Bd = np.array(self._Bd)  # (3, 2)
        self.K_p_att = np.asarray(p.K_p_att, dtype=float)
        self.K_d_att = np.asarray(p.K_d_att, dtype=float)
        self._c_L = -np.expm1(-self.L_v * dt)
        self.trajectory = trajectory
        self._landed = False
        self.reset()

    def set_trajectory(self, trajectory) -> None:
        self.trajectory = trajectory

    def prepare(self, t0: float) -> None:
        """Nothing to warm: the NMRAC has no optimiser."""

    def set_landed(self, landed: bool) -> None:
        self._landed = bool(landed)  # adaptation and reference models held at their start

    def reset(self) -> None:
        self.theta = self.theta_0.copy()
        self.m_hat = self.m
        self.eta_m = np.zeros(3)
        self.eta_m_dot = np.zeros(3)
        self.v_m = np.zeros(3)
        self._started = False
        self._T_applied = self.m * self.g
        self._saturated = False

    # -- helpers ----------------------------------------------------------
    def _desired(self, t: float, p: np.ndarray, v: np.ndarray):
        p_r, v_r, a_r, _ = self.trajectory.state(t)
        psi_r = float(self.trajectory.heading(t)[0])
        a_cmd = a_r + self.K_p_pos * (p_r - p) + self.K_d_pos * (v_r - v)  # (N-1)
        F = self.m_hat * (a_cmd - self.g_W)
        F[2] = max(F[2], 0.2 * self.m_hat * self.g)
        h = math.hypot(F[0], F[1])
        h_max = F[2] * self.tan_tilt_max
        if h > h_max:
            F[:2] *= h_max / h
        c, s = math.cos(psi_r), math.sin(psi_r)
        fx, fy = c * F[0] + s * F[1], -s * F[0] + c * F[1]  # Rz(-psi) F
        eta_d = np.array([math.atan2(-fy, math.hypot(fx, F[2])), math.atan2(fx, F[2]), psi_r])
        return np.asarray(p_r, float), np.asarray(v_r, float), F, eta_d  # (N-3)

    def _hover(self, meas, p_r, v_r, code: int):
        T = min(max(self.m_hat * self.g, 0.0), self.T_max)
        al = self.alloc.allocate(T, np.zeros(3))
        return al.u, self._status(meas, al, p_r, v_r, T, np.zeros(3), np.full(3, np.nan),
                                  np.full(3, np.nan), np.full(3, np.nan), code)

    def _status(self, meas, al, p_r, v_r, T, tau, omega_r, e_v, s, code) -> ControlStatus:
        th = self.theta
        gamma = np.array([*th[:6], -self.g * th[7], self.g * th[6]])
        return ControlStatus(
            t=meas.t,
            u_rotor_N=al.u,
            p_ref_W=p_r,
            v_ref_W=v_r,
            T_d_N=float(T),
            omega_d_B=omega_r,
            T_a_N=float(T),
            tau_a_B=tau,
            k_t=self.m_hat / self.m,
            gamma=gamma,
            e_v_W=e_v,
            e_omega_B=s,
            saturated=al.saturated,
            wrench_unallocated=al.wrench_unallocated,
            nmpc_ran=False,
            nmpc_solve_s=float("nan"),
            nmpc_status=code,
            x_pred=None,
        )

    # -- the loop ---------------------------------------------------------
    def step(self, meas: Measurement) -> tuple[np.ndarray, ControlStatus]:
        if self._landed:
            self.reset()
        p = np.asarray(meas.p_W, dtype=float)
        v = np.asarray(meas.v_W, dtype=float)
        q = np.asarray(meas.q_WB, dtype=float)
        omega = np.asarray(meas.omega_B, dtype=float)
        with np.errstate(all="ignore"):
            finite = bool(np.isfinite(p).all() and np.isfinite(v).all() and np.isfinite(q).all()
                          and np.isfinite(omega).all() and np.linalg.norm(q) > 1e-6)
            if finite:
                p_r, v_r, F, eta_d = self._desired(meas.t, p, v)
            else:
                p_r, v_r = (np.asarray(x, dtype=float) for x in self.trajectory.state(meas.t)[:2])
                return self._hover(meas, p_r, v_r, STATUS_NONFINITE)
            R = quat_to_rot(q / np.linalg.norm(q))
            eta = euler_zyx(R)
            if abs(math.cos(eta[1])) < self.p.cos_pitch_min:
                return self._hover(meas, p_r, v_r, STATUS_SINGULAR)
            try:
                out = self._law(meas, v, R, omega, eta, eta_d, F, p_r, v_r)
            except (ArithmeticError, ValueError, np.linalg.LinAlgError):
                out = None
            if out is None:
                return self._hover(meas, p_r, v_r, STATUS_NONFINITE)
            return out

    def _law(self, meas, v, R, omega, eta, eta_d, F, p_r, v_r):
        dt = self.inner_dt
        z_B = R[:, 2]
        W = euler_W(eta)
        eta_dot = euler_rates(eta, omega)  # W^-1 omega (N-4): the singular step
        if not self._started:
            self.eta_m = eta.copy()
            self.eta_m_dot = eta_dot.copy()
            self.v_m = v.copy()
            self._started = True
        # reference model state at this sample (N-5); the yaw target unwrapped next to eta_m
        eta_m, eta_m_dot = self.eta_m, self.eta_m_dot
        eta_d = eta_d.copy()
        eta_d = eta_m + _wrap(eta_d - eta_m)
        eta_m_ddot = -self.K_d_att * eta_m_dot - self.K_p_att * (eta_m - eta_d)
        # (N-6), (N-7)
        e = _wrap(eta - eta_m)
        e_dot = eta_dot - eta_m_dot
        eta_r_dot = eta_m_dot - self.Lambda * e
        eta_r_ddot = eta_m_ddot - self.Lambda * e_dot
        omega_r = W @ eta_r_dot
        alpha_r = W @ eta_r_ddot + euler_W_dot(eta, eta_dot) @ eta_r_dot
        s = omega - omega_r
        g_B = R.T @ self.g_W
        Y = regressor(alpha_r, omega, g_B)
        tau = Y @ self.theta - self.K_s * s  # (N-9)
        T = float(F @ z_B)  # (N-2)
        T = min(max(T, 0.0), self.T_max)
        e_v = v - self.v_m
        if not (np.isfinite(tau).all() and math.isfinite(T)):
            return None
        al = self.alloc.allocate(T, tau)
        # -- state updates to t + dt ------------------------------------------
        if not self._saturated:  # (N-10), frozen after a saturated sample
            decay = math.exp(-self.mu * float(np.linalg.norm(s)) * dt)
            delta = decay * (self.theta - self.theta_0) - dt * self.Gamma * (Y.T @ s)
            self.theta = np.minimum(np.maximum(self.theta_0 + delta, self.theta_min),
                                    self.theta_max)
        self._saturated = bool(al.saturated.any())
        # (N-11), (N-12) with the thrust actually allocated
        s_T = float(al.wrench_achieved[0]) / self.m_hat
        m_dot = -self.p.Gamma_m * s_T * float(e_v @ z_B)
        self.m_hat = min(max(self.m_hat + dt * m_dot, self.p.m_min_kg), self.p.m_max_kg)
        self.v_m = self.v_m + dt * (s_T * z_B + self.g_W) + self._c_L * e_v
        # (N-5), exact step with eta_d held
        Ad, Bd = self._Ad, self._Bd
        self.eta_m = Ad[:, 0, 0] * eta_m + Ad[:, 0, 1] * eta_m_dot + Bd[:, 0] * eta_d
        self.eta_m_dot = Ad[:, 1, 0] * eta_m + Ad[:, 1, 1] * eta_m_dot + Bd[:, 1] * eta_d
        status = self._status(meas, al, p_r, v_r, T, tau, omega_r, e_v, s, STATUS_OK)
        return al.u, status
