"""The interface every controller meets (DCA-NMPC, its ablations, the baselines).

A controller is built once from the parameters and a trajectory, then called
at the inner rate with each measurement; it returns rotor thrust commands (N)
and a typed status record. Time comes from ``meas.t`` (the simulator clock).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .types import Measurement


@dataclass(frozen=True, slots=True)
class ControlStatus:
    """Every internal worth logging, one record per inner sample.

    Fields a controller does not have are NaN (arrays of NaN) or None.
    """

    t: float  # sample time, s
    u_rotor_N: np.ndarray  # (4,) rotor thrust commands sent, N
    p_ref_W: np.ndarray  # (3,) reference position at t, m
    v_ref_W: np.ndarray  # (3,) reference velocity at t, m/s
    T_d_N: float  # collective thrust from the outer loop, N
    omega_d_B: np.ndarray  # (3,) desired body rate from the outer loop, rad/s
    T_a_N: float  # collective thrust after adaptation, N
    tau_a_B: np.ndarray  # (3,) torque command after adaptation, N m
    k_t: float  # Thrust MRAC gain (eq. 15), 1
    gamma: np.ndarray  # (8,) Rate MRAC estimate (eq. 20)
    e_v_W: np.ndarray  # (3,) Thrust MRAC error v - v_m, m/s
    e_omega_B: np.ndarray  # (3,) Rate MRAC error omega - omega_m, rad/s
    saturated: np.ndarray  # (4,) bool, rotor at a bound
    wrench_unallocated: np.ndarray  # (4,) [T, tau] requested minus achieved
    nmpc_ran: bool  # did the outer loop run at this sample
    nmpc_solve_s: float  # wall time of the last outer-loop solve, s (instrumentation only)
    nmpc_status: int  # 0 ok
    x_pred: np.ndarray | None  # (N+1, 13) last NMPC prediction, or None


@runtime_checkable
class Controller(Protocol):
    name: str

    def set_trajectory(self, trajectory) -> None: ...

    def reset(self) -> None: ...

    def prepare(self, t0: float) -> None:
        """Get ready to fly from time t0 (e.g. warm an optimiser); called after reset."""
        ...

    def set_landed(self, landed: bool) -> None:
        """On the ground: hold every adaptive state at its start value (as PX4 freezes
        its integrators while landed), so nothing winds up before take-off."""
        ...

    def step(self, meas: Measurement) -> tuple[np.ndarray, ControlStatus]: ...


NAN3 = np.full(3, np.nan)
NAN8 = np.full(8, np.nan)
