"""The interface every controller meets (DCA-NMPC, its ablations, the baselines).

A controller is built once from the parameters and a trajectory, then called
at the inner rate with each measurement; it returns rotor thrust commands (N)
and a typed status record. Time comes from ``meas.t`` (the simulator clock).

The status record, :class:`ControlStatus`, and its view are declared in
protocols/status.py (its table is the one place the record's fields are written).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from protocols.status import ControlStatus, StatusView

from .types import Measurement

__all__ = ["ControlStatus", "Controller", "StatusView", "NAN3", "NAN8"]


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
