"""DCA-NMPC: the cascade of Sec. III (Fig. 2 of the paper).

    NMPC (every 1/nmpc_rate)  ->  T_d, omega_d = omega_1 of the prediction   (held)
    Thrust MRAC (every sample) ->  T_a = k_t T_d                              (eq. 15)
    Rate MRAC   (every sample) ->  tau_a = -varphi^T gamma - K_p e_omega      (eq. 23)
    QP allocation              ->  rotor thrusts u                            (eq. 25)

The ablations the paper does not show come from the same code with one or
both adaptation channels switched off (k_t held at 1; gamma held at the
nominal gamma_0, which makes the rate loop tau = J K_omega (omega_d - omega)
- K_p e_omega, a plain model-reference rate controller).
"""

from __future__ import annotations

import time

import numpy as np

from flightstack.params import FlightParams
from flightstack.trajectory import window

from .allocation import Allocator
from .base import ControlStatus
from .nmpc import Nmpc
from .rate_mrac import RateMrac
from .thrust_mrac import ThrustMrac
from .types import Measurement


def _z_B_W(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


class DcaCascade:
    """DCA-NMPC and its ablations behind the Controller interface."""

    VARIANTS = {
        "dca": (True, True),
        "nmpc": (False, False),
        "nmpc+thrust": (True, False),
        "nmpc+rate": (False, True),
    }

    def __init__(self, params: FlightParams, trajectory, name: str = "dca"):
        if name not in self.VARIANTS:
            raise ValueError(f"unknown cascade variant {name!r}")
        self.name = name
        self.adapt_thrust, self.adapt_rate = self.VARIANTS[name]
        self.params = params
        self.vehicle = params.vehicle
        c = params.cascade
        ratio = c.inner_rate_hz / c.nmpc_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("cascade: inner_rate_hz must be a multiple of nmpc_rate_hz")
        self.inner_dt = 1.0 / c.inner_rate_hz
        self.nmpc_every = round(ratio)
        self.nmpc = Nmpc(params.nmpc, params.vehicle)
        self.thrust = ThrustMrac(params.thrust_mrac, params.vehicle)
        self.rate = RateMrac(params.rate_mrac, params.vehicle)
        self.alloc = Allocator(params.allocation, params.vehicle)
        self.trajectory = trajectory
        self.reset()

    def set_trajectory(self, trajectory) -> None:
        self.trajectory = trajectory
        self.nmpc.reset()

    def reset(self) -> None:
        self.nmpc.reset()
        self.thrust.reset()
        self.rate.reset()
        self._k_last_nmpc: int | None = None
        self._T_d = self.vehicle.mass_kg * self.vehicle.g_m_s2
        self._omega_d = np.zeros(3)
        self._x_pred = None
        self._nmpc_status = 0
        self._nmpc_solve_s = float("nan")

    def _outer(self, meas: Measurement, k: int) -> None:
        ref = window(self.trajectory, meas.t, self.nmpc.dt, self.nmpc.N,
                     self.vehicle.mass_kg, self.vehicle.g_m_s2)
        t0 = time.perf_counter()
        out = self.nmpc.step(meas.as_x(), ref)
        self._nmpc_solve_s = time.perf_counter() - t0
        self._T_d = out.T_d
        self._omega_d = out.omega_d_B  # the paper's omega_d: predicted omega at node 1
        self._x_pred = out.x_pred
        self._nmpc_status = out.status
        self._ref0 = ref.x_ref[0]
        self._k_last_nmpc = k

    def step(self, meas: Measurement) -> tuple[np.ndarray, ControlStatus]:
        k = round(meas.t / self.inner_dt)  # sample index on the simulator clock
        ran = self._k_last_nmpc is None or k - self._k_last_nmpc >= self.nmpc_every
        if ran:
            self._outer(meas, k)
        dt = self.inner_dt
        th = self.thrust.step(self._T_d, _z_B_W(meas.q_WB), meas.v_W, dt,
                              freeze=not self.adapt_thrust)
        T_a = th.T_a
        rt = self.rate.step(self._omega_d, meas.omega_B, dt, freeze=not self.adapt_rate)
        al = self.alloc.allocate(T_a, rt.tau_a_B)
        p_ref, v_ref = self.trajectory.state(meas.t)[:2]
        status = ControlStatus(
            t=meas.t,
            u_rotor_N=al.u,
            p_ref_W=np.asarray(p_ref, dtype=float),
            v_ref_W=np.asarray(v_ref, dtype=float),
            T_d_N=self._T_d,
            omega_d_B=self._omega_d,
            T_a_N=T_a,
            tau_a_B=rt.tau_a_B,
            k_t=th.k_t,
            gamma=rt.gamma,
            e_v_W=th.e_v_W,
            e_omega_B=rt.e_omega_B,
            saturated=al.saturated,
            wrench_unallocated=al.wrench_unallocated,
            nmpc_ran=ran,
            nmpc_solve_s=self._nmpc_solve_s,
            nmpc_status=self._nmpc_status,
            x_pred=self._x_pred,
        )
        return al.u, status
