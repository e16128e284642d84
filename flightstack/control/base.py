"""The interface every controller meets (DCA-NMPC, its ablations, the baselines).

A controller is built once from the parameters and a trajectory, then called
at the inner rate with each measurement; it returns rotor thrust commands (N)
and a typed status record. Time comes from ``meas.t`` (the simulator clock).

:class:`Controller` is everything the flight node (flightstack/node.py) calls;
:class:`ControllerBase` gives the defaults of the parts a simple controller has no
use for (a controller that only implements ``step`` gets ``command``, ``status``,
``status_view``, ``pop_events`` and ``prepare_next`` from it). The status record,
:class:`ControlStatus`, and its view are declared in protocols/status.py (its
table is the one place the record's fields are written).
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from protocols.status import ControlStatus, StatusView

from .types import Measurement

__all__ = ["ControlStatus", "Controller", "ControllerBase", "StatusView", "NAN3", "NAN8"]


@runtime_checkable
class Controller(Protocol):
    name: str  # the registry's name (flightstack.control.registry.CONTROLLERS)
    trajectory: Any  # the trajectory being flown (set_trajectory)
    #: The FlightParams sections the controller is built from: a parameter change in
    #: any other section leaves it alone (the node rebuilds it only for these).
    PARAM_SECTIONS: ClassVar[tuple[str, ...]]

    def set_trajectory(self, trajectory) -> None: ...

    def reset(self) -> None: ...

    def prepare(self, t0: float) -> None:
        """Get ready to fly from time t0 (e.g. warm an optimiser); called after reset."""
        ...

    def set_landed(self, landed: bool) -> None:
        """On the ground: hold every adaptive state at its start value (as PX4 freezes
        its integrators while landed), so nothing winds up before take-off."""
        ...

    def step(self, meas: Measurement) -> tuple[np.ndarray, ControlStatus]:
        """The rotor thrusts (N) for this sample and its status record."""
        ...

    def command(self, meas: Measurement) -> np.ndarray:
        """The rotor thrusts (N) for this sample; :meth:`status` / :meth:`status_view`
        then give its status (call them before the next command).

        Split from the status so that the flight node can answer the simulator first
        and build the status afterwards, off the lockstep path. ``step`` is the two.
        """
        ...

    def status(self) -> ControlStatus:
        """The status record of the last :meth:`command`."""
        ...

    def status_view(self) -> ControlStatus | StatusView:
        """The last command's status as cheaply as the controller can give it: its
        :class:`StatusView` (the values as they are, floats and lists) or the record
        itself. The node reads ``p_ref_W``, ``v_ref_W``, ``nmpc_ran`` and
        ``nmpc_solve_s`` of it and packs it for zenoh
        (``protocols.messages.encode_status_record``): both take either."""
        ...

    def pop_events(self) -> list[tuple[int, str]]:
        """(MAV_SEVERITY, text) of what the ground station should be told since the last
        call (STATUSTEXT), e.g. the NMPC fallback taking over or handing back."""
        ...

    def prepare_next(self, t_next: float) -> None:
        """Between samples, after the answer: get ready for the next sample (time
        ``t_next``, as the next measurement will carry it). It must not change the
        next sample's result, only how soon it is ready."""
        ...


class ControllerBase:
    """Defaults of the :class:`Controller` methods a controller need not have.

    A subclass implements ``step`` (and ``set_trajectory``, ``reset``, ``prepare``,
    ``set_landed``); ``command`` is then ``step`` keeping its record, the record is
    its own view, there are no events and nothing is prepared between samples. It
    says which parameter sections it is built from (``PARAM_SECTIONS``): no default.
    """

    name: str
    trajectory: Any
    PARAM_SECTIONS: ClassVar[tuple[str, ...]]
    _last_status: ControlStatus | None = None

    def step(self, meas: Measurement) -> tuple[np.ndarray, ControlStatus]:
        raise NotImplementedError

    def command(self, meas: Measurement) -> np.ndarray:
        u, self._last_status = self.step(meas)
        return u

    def status(self) -> ControlStatus:
        if self._last_status is None:
            raise RuntimeError(f"{type(self).__name__}.status() before any command")
        return self._last_status

    def status_view(self) -> ControlStatus | StatusView:
        return self.status()

    def pop_events(self) -> list[tuple[int, str]]:
        return []

    def prepare_next(self, t_next: float) -> None:
        return None


NAN3 = np.full(3, np.nan)
NAN8 = np.full(8, np.nan)
