"""DCA-NMPC: the cascade of Sec. III (Fig. 2 of the paper).

    NMPC (every 1/nmpc_rate)  ->  T_d, omega_d = omega_1 of the prediction   (held)
    Thrust MRAC (every sample) ->  T_a = k_t T_d                              (eq. 15)
    Rate MRAC   (every sample) ->  tau_a = -varphi^T gamma - K_p e_omega      (eq. 23)
    QP allocation              ->  rotor thrusts u                            (eq. 25)

The ablations the paper does not show come from the same code with one or
both adaptation channels switched off (k_t held at 1; gamma held at the
nominal gamma_0, which makes the rate loop tau = J K_omega (omega_d - omega)
- K_p e_omega, a plain model-reference rate controller).

:class:`NmpcOuterLoop` is the part every NMPC-based controller shares (this
one and the L1 baseline): the NMPC at its rate on the simulator clock, its
outputs held between solves, the allocator, and the status record.
"""

from __future__ import annotations

import time

import numpy as np

from flightstack.params import FlightParams
from flightstack.trajectory import window

from .allocation import AllocationOutput, Allocator
from .base import ControlStatus
from .nmpc import Nmpc
from .rate_mrac import RateMrac
from .thrust_mrac import ThrustMrac
from .types import Measurement


def z_B_W(q: np.ndarray) -> np.ndarray:
    """Third column of R_WB: the thrust direction in world axes."""
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


class NmpcOuterLoop:
    """The NMPC outer loop at its rate, outputs held, plus allocation and status."""

    def __init__(self, params: FlightParams, trajectory, name: str):
        self.name = name
        self.params = params
        self.vehicle = params.vehicle
        c = params.cascade
        ratio = c.inner_rate_hz / c.nmpc_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"{name}: inner_rate_hz must be a multiple of nmpc_rate_hz")
        self.inner_dt = 1.0 / c.inner_rate_hz
        self.nmpc_every = round(ratio)
        self.nmpc = Nmpc(params.nmpc, params.vehicle)
        self.alloc = Allocator(params.allocation, params.vehicle)
        self.trajectory = trajectory

    def set_trajectory(self, trajectory) -> None:
        # The warm start is kept: node 0 is the measured state anyway, and the
        # commander joins new references smoothly to the old ones (a cold start
        # would take ~3.5 ms, past the 2 ms inner period).
        self.trajectory = trajectory

    def set_landed(self, landed: bool) -> None:
        self._landed = bool(landed)  # the subclass holds its adaptive states while set

    def reset(self) -> None:
        self.nmpc.reset()
        self._landed = False
        self._k_last_nmpc: int | None = None
        self._T_d = self.vehicle.mass_kg * self.vehicle.g_m_s2
        self._omega_d = np.zeros(3)
        self._x_pred = None
        self._nmpc_status = 0
        self._nmpc_solve_s = float("nan")

    def prepare(self, t0: float) -> None:
        """Warm the NMPC before flight: solve once (cold, iterated) on the reference's
        own state at t0, so the first real step is an ordinary warm-started RTI step
        (a cold start takes ~3.5 ms, past the 2 ms inner period)."""
        ref = window(self.trajectory, t0, self.nmpc.dt, self.nmpc.N, self.vehicle.mass_kg,
                     self.vehicle.g_m_s2)
        self.nmpc.step(ref.x_ref[0].copy(), ref)

    def _outer(self, meas: Measurement) -> bool:
        """Run the NMPC when it is due on the simulator clock; returns whether it ran."""
        k = round(meas.t / self.inner_dt)  # sample index
        if self._k_last_nmpc is not None and k - self._k_last_nmpc < self.nmpc_every:
            return False
        ref = window(self.trajectory, meas.t, self.nmpc.dt, self.nmpc.N,
                     self.vehicle.mass_kg, self.vehicle.g_m_s2)
        t0 = time.perf_counter()  # instrumentation only: nothing below depends on it
        out = self.nmpc.step(meas.as_x(), ref)
        self._nmpc_solve_s = time.perf_counter() - t0
        self._T_d = out.T_d
        self._omega_d = out.omega_d_B  # the paper's omega_d: predicted omega at node 1
        self._x_pred = out.x_pred
        self._nmpc_status = out.status
        self._k_last_nmpc = k
        return True

    def _status(self, meas: Measurement, al: AllocationOutput, ran: bool, T_a: float,
                tau_B: np.ndarray, k_t: float, gamma: np.ndarray, e_v_W: np.ndarray,
                e_omega_B: np.ndarray) -> ControlStatus:
        p_ref, v_ref = self.trajectory.state(meas.t)[:2]
        return ControlStatus(
            t=meas.t,
            u_rotor_N=al.u,
            p_ref_W=np.asarray(p_ref, dtype=float),
            v_ref_W=np.asarray(v_ref, dtype=float),
            T_d_N=self._T_d,
            omega_d_B=self._omega_d,
            T_a_N=float(T_a),
            tau_a_B=tau_B,
            k_t=float(k_t),
            gamma=gamma,
            e_v_W=e_v_W,
            e_omega_B=e_omega_B,
            saturated=al.saturated,
            wrench_unallocated=al.wrench_unallocated,
            nmpc_ran=ran,
            nmpc_solve_s=self._nmpc_solve_s,
            nmpc_status=self._nmpc_status,
            x_pred=self._x_pred,
        )


class DcaCascade(NmpcOuterLoop):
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
        super().__init__(params, trajectory, name)
        self.adapt_thrust, self.adapt_rate = self.VARIANTS[name]
        self.thrust = ThrustMrac(params.thrust_mrac, params.vehicle)
        self.rate = RateMrac(params.rate_mrac, params.vehicle)
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.thrust.reset()
        self.rate.reset()

    def step(self, meas: Measurement) -> tuple[np.ndarray, ControlStatus]:
        ran = self._outer(meas)
        dt = self.inner_dt
        if self._landed:  # k_t = k_t_init, gamma = gamma_0, reference models on the state
            self.thrust.reset()
            self.rate.reset()
        th = self.thrust.step(self._T_d, z_B_W(meas.q_WB), meas.v_W, dt,
                              freeze=self._landed or not self.adapt_thrust)
        rt = self.rate.step(self._omega_d, meas.omega_B, dt,
                            freeze=self._landed or not self.adapt_rate)
        al = self.alloc.allocate(th.T_a, rt.tau_a_B)
        return al.u, self._status(meas, al, ran, th.T_a, rt.tau_a_B, th.k_t, rt.gamma,
                                  th.e_v_W, rt.e_omega_B)
