"""Controllers by name: DCA-NMPC, its ablations and the two baselines."""

from __future__ import annotations

from flightstack.params import FlightParams

from .base import Controller
from .cascade import DcaCascade
from .l1 import L1Nmpc
from .nmrac import Nmrac

CONTROLLERS = ("dca", "l1", "nmrac", "nmpc", "nmpc+thrust", "nmpc+rate")


def make_controller(name: str, params: FlightParams, trajectory) -> Controller:
    if name in DcaCascade.VARIANTS:
        return DcaCascade(params, trajectory, name)
    if name == "l1":
        return L1Nmpc(params, trajectory, name)
    if name == "nmrac":
        return Nmrac(params, trajectory, name)
    raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
