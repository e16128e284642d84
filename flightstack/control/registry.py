"""Controllers by name: DCA-NMPC, its ablations and (later) the baselines."""

from __future__ import annotations

from flightstack.params import FlightParams

from .base import Controller
from .cascade import DcaCascade

CONTROLLERS = ("dca", "nmpc", "nmpc+thrust", "nmpc+rate")


def make_controller(name: str, params: FlightParams, trajectory) -> Controller:
    if name in DcaCascade.VARIANTS:
        return DcaCascade(params, trajectory, name)
    raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
