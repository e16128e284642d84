"""Full-state references for the NMPC from flat-output trajectories.

A trajectory gives the flat outputs of the quadrotor (Mellinger & Kumar 2011):
position p_W(t) with its derivatives v, a, j, and the heading yaw psi(t). The
rest of the NMPC's state x = [p_W, q_WB, v_W, omega_B] and input u = [T, omega_B]
(flightstack/control/types.py) follows by differential flatness of the model
eqs. 1-3 (p' = v, v' = T z_B / m + g_W):

    z_B = (a - g_W) / ||a - g_W||,   T = m ||a - g_W||            (from eq. 3)
    x_C = [cos psi, sin psi, 0],  y_B = z_B x x_C / ||z_B x x_C||,  x_B = y_B x z_B
    R_WB = [x_B y_B z_B]  ->  q_WB
    h_omega = m / T (j - (z_B . j) z_B)   (= z_B' = omega_W x z_B, from m j = T' z_B + T z_B')
    omega_x = -h_omega . y_B,   omega_y = h_omega . x_B

omega_z: Mellinger & Kumar give omega_z = psi' z_W . z_B, which is not the body
rate of the frame built above once the vehicle is tilted (their construction
keeps y_B orthogonal to x_C, and that constraint moves y_B about z_B as z_B tilts
even at constant yaw). Differentiating y_B . x_C = 0 with y_B' = omega_W x y_B and
x_C' = psi' y_C, y_C = [-sin psi, cos psi, 0], gives the exact rate

    omega_z = (omega_x (x_C . z_B) + psi' (y_C . y_B)) / (x_C . x_B)

(= psi' when level). tests/unit/test_trajectory.py checks omega against a
finite difference of q_WB.

Units SI, world W ENU-like z up, g_W = [0, 0, -g]. Both trajectories are defined
for every t (no duration); `state` accepts a scalar t or an array of times.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from flightstack.control.types import NX, ReferenceWindow
from protocols.rotation import rot_to_quat


class Trajectory(Protocol):
    """Flat outputs: position and derivatives (world), and heading."""

    def state(self, t: float | np.ndarray) -> tuple[np.ndarray, ...]:
        """(p_W, v_W, a_W, j_W) at t: each (3,) for scalar t, (n, 3) for n times."""
        ...

    def heading(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(psi, psi') at t, rad and rad/s (scalars, or (n,) for n times)."""
        ...


class Hover:
    """Hold p_W (m, world) with constant heading yaw (rad)."""

    def __init__(self, p_W, yaw: float = 0.0) -> None:
        self.p_W = np.asarray(p_W, dtype=float).reshape(3)
        self.yaw = float(yaw)
        self._windows: dict = {}  # window() cache: the reference does not change in time

    def __repr__(self) -> str:
        return f"Hover(p_W={self.p_W.tolist()}, yaw={self.yaw})"

    def state(self, t):
        n = np.shape(t)
        p = np.broadcast_to(self.p_W, (*n, 3)).copy()
        return p, np.zeros((*n, 3)), np.zeros((*n, 3)), np.zeros((*n, 3))

    def heading(self, t):
        return np.full(np.shape(t), self.yaw)[()], np.zeros(np.shape(t))[()]


class Circle:
    """Horizontal circle about center_W (m) at constant speed (m/s) and heading yaw (rad).

    theta(t) = phase0 + s Omega t, Omega = speed / radius, s = +1 counter-clockwise
    seen from above (ccw=True), -1 clockwise; p = c + r [cos theta, sin theta, 0].
    Centripetal acceleration speed^2 / radius (1.125 m/s^2 for the paper's 2 m, 1.5 m/s).
    """

    def __init__(
        self,
        center_W,
        radius: float,
        speed: float,
        yaw: float = 0.0,
        phase0: float = 0.0,
        ccw: bool = True,
    ) -> None:
        if not radius > 0.0:
            raise ValueError("Circle: radius must be positive")
        self.center_W = np.asarray(center_W, dtype=float).reshape(3)
        self.radius = float(radius)
        self.speed = float(speed)
        self.yaw = float(yaw)
        self.phase0 = float(phase0)
        self.ccw = bool(ccw)
        # signed angular rate of the point about z_W, rad/s
        self.Omega = (1.0 if self.ccw else -1.0) * self.speed / self.radius

    def __repr__(self) -> str:
        return (
            f"Circle(center_W={self.center_W.tolist()}, radius={self.radius}, "
            f"speed={self.speed}, yaw={self.yaw}, phase0={self.phase0}, ccw={self.ccw})"
        )

    def state(self, t):
        r, W = self.radius, self.Omega
        th = self.phase0 + W * np.asarray(t, dtype=float)
        c, s = np.cos(th)[..., None], np.sin(th)[..., None]
        e_r = np.concatenate([c, s, np.zeros_like(c)], axis=-1)  # radial unit vector
        e_t = np.concatenate([-s, c, np.zeros_like(c)], axis=-1)  # d e_r / d theta
        p = self.center_W + r * e_r
        v = r * W * e_t  # |v| = speed
        a = -r * W**2 * e_r  # centripetal, speed^2 / r
        j = -r * W**3 * e_t
        return p, v, a, j

    def heading(self, t):
        return np.full(np.shape(t), self.yaw)[()], np.zeros(np.shape(t))[()]


def flat_states(
    traj: Trajectory, t: np.ndarray, mass_kg: float, g: float
) -> tuple[np.ndarray, np.ndarray]:
    """States x (n, 13) = [p_W, q_WB, v_W, omega_B] and thrusts T (n,) at the times t (n,).

    Quaternions are made sign-continuous along t (the first with w >= 0).
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    p, v, a, j = (np.atleast_2d(x) for x in traj.state(t))
    psi, psi_dot = (np.atleast_1d(x) for x in traj.heading(t))
    g_W = np.array([0.0, 0.0, -g])
    thrust_acc = a - g_W  # T z_B / m = a - g_W (eq. 3)
    a_norm = np.linalg.norm(thrust_acc, axis=1)
    if np.any(a_norm < 1e-6):
        raise ValueError("trajectory: free fall (a = g_W), attitude undefined")
    z_B = thrust_acc / a_norm[:, None]
    T = mass_kg * a_norm  # T = m ||a - g_W||
    x_C = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1)
    y_C = np.stack([-np.sin(psi), np.cos(psi), np.zeros_like(psi)], axis=1)
    y_B = np.cross(z_B, x_C)
    y_n = np.linalg.norm(y_B, axis=1)
    if np.any(y_n < 1e-6):
        raise ValueError("trajectory: z_B parallel to the heading x_C, attitude undefined")
    y_B /= y_n[:, None]
    x_B = np.cross(y_B, z_B)
    R = np.stack([x_B, y_B, z_B], axis=2)  # columns: R_WB = [x_B y_B z_B]
    q = rot_to_quat(R)
    for k in range(1, len(q)):  # sign continuity along the window
        if q[k] @ q[k - 1] < 0.0:
            q[k] = -q[k]
    # body rate from jerk: h_omega = z_B' = m/T (j - (z_B . j) z_B)
    zj = np.einsum("ij,ij->i", z_B, j)
    h_omega = (mass_kg / T)[:, None] * (j - zj[:, None] * z_B)
    omega_x = -np.einsum("ij,ij->i", h_omega, y_B)
    omega_y = np.einsum("ij,ij->i", h_omega, x_B)
    # exact omega_z of this frame construction (module docstring)
    omega_z = (
        omega_x * np.einsum("ij,ij->i", x_C, z_B) + psi_dot * np.einsum("ij,ij->i", y_C, y_B)
    ) / np.einsum("ij,ij->i", x_C, x_B)
    x = np.empty((len(t), NX))
    x[:, 0:3] = p
    x[:, 3:7] = q
    x[:, 7:10] = v
    x[:, 10:13] = np.stack([omega_x, omega_y, omega_z], axis=1)
    return x, T


def window(
    traj: Trajectory, t0: float, dt: float, N: int, mass_kg: float, g: float
) -> ReferenceWindow:
    """Reference window for the NMPC: x_ref (N+1, 13) at t0 + k dt, u_ref (N, 4) = [T, omega_B].

    u_ref's body-rate part is the reference body rate itself (the steady input of
    the rate model eq. 12, omega_c = omega); its thrust part is the flat thrust.
    """
    if isinstance(traj, Hover):  # time-invariant: computed once per (dt, N, m, g)
        key = (dt, N, mass_kg, g)
        hit = traj._windows.get(key)
        if hit is not None:
            return ReferenceWindow(t0=float(t0), dt=float(dt), x_ref=hit[0], u_ref=hit[1])
    t = t0 + dt * np.arange(N + 1)
    x, T = flat_states(traj, t, mass_kg, g)
    u = np.empty((N, 4))
    u[:, 0] = T[:N]
    u[:, 1:] = x[:N, 10:13]
    if isinstance(traj, Hover):
        x.setflags(write=False)
        u.setflags(write=False)
        traj._windows[key] = (x, u)
    return ReferenceWindow(t0=float(t0), dt=float(dt), x_ref=x, u_ref=u)


def initial_state(traj: Trajectory, mass_kg: float, g: float, t: float = 0.0) -> np.ndarray:
    """The trajectory's full state x (13,) = [p_W, q_WB, v_W, omega_B] at t (default 0).

    Start the simulation here to start on the trajectory (with T = hover_thrust
    of the same point as the rotors' initial collective thrust).
    """
    x, _ = flat_states(traj, np.array([t]), mass_kg, g)
    return x[0]


def reference_thrust(traj: Trajectory, mass_kg: float, g: float, t: float = 0.0) -> float:
    """The flat collective thrust T = m ||a - g_W|| at t, N (e.g. to initialise rotor thrusts)."""
    _, T = flat_states(traj, np.array([t]), mass_kg, g)
    return float(T[0])
