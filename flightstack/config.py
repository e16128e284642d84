"""The flight stack's parameters as a whole: loaded, and checked against the controller
they select.

:mod:`flightstack.params` validates each section on its own; whether the controller
``cascade.controller`` selects can be built from the sections together (the checks
across sections its constructor makes: e.g. the allocation's G^T Q_f G + R_f I positive
definite, the nominal gamma_0 inside the Rate MRAC's bounds) needs the controllers, which
import ``flightstack.params``. This module sits above both, so neither imports the other
round a loop (tests/contract/test_layers.py). The parameter store runs
:func:`check_buildable` on every set, so a PARAM_SET the controller could not be rebuilt
with is refused with the reason; ``flightstack start`` loads with
:func:`load_flight_params`.
"""

from __future__ import annotations

from pathlib import Path

from protocols.schema import ConfigError

from .control.registry import check_params
from .params import FlightParams, load_params


def check_buildable(params: FlightParams) -> None:
    """ConfigError with the reason if the selected controller cannot be built."""
    try:
        check_params(params)
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def load_flight_params(path: str | Path | None = None) -> FlightParams:
    """:func:`flightstack.params.load_params`, then :func:`check_buildable`."""
    params = load_params(path)
    check_buildable(params)
    return params
