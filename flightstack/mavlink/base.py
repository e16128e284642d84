"""What the parts of the vehicle's MAVLink side share: one link's wire state, the way the
managers send (:class:`Outbox`), and the integer encodings of the wire."""

from __future__ import annotations

import math
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from protocols import mavlink as mav

M = mav.mavlink

COMPONENT_ID = M.MAV_COMP_ID_AUTOPILOT1  # 1

I16_MAX = 32767
#: COMMAND_INT / MISSION_ITEM_INT x, y meaning "unset": INT32_MAX, INT32_MIN (MAVSDK's
#: int cast of NaN) and the bits of a float NaN
I32_UNSET = (2**31 - 1, -(2**31), 0x7FF80000)
GLOBAL_FRAMES = frozenset((M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT,
                           M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
AMSL_FRAMES = frozenset((M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT))
LOCAL_FRAMES = frozenset((M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_ENU))


@dataclass
class LinkState:
    """One UDP link: its socket, framer and peers (the streams and the parameter manager
    keep their own per-link state, by ``name``)."""

    name: str
    local_port: int
    remote: tuple[str, int]
    defaults_hz: dict  # msg id -> Hz: this link's default stream rates
    sock: socket.socket | None = None
    framer: mav.Link | None = None
    peer: tuple[str, int] | None = None
    signed_peer: tuple[str, int] | None = None  # the last address that sent a signed frame
    last_heartbeat_rx: float | None = None  # monotonic time of the last GCS heartbeat
    rx_messages: int = 0
    tx_messages: int = 0
    tx_errors: int = 0

    def destinations(self) -> list[tuple[str, int]]:
        out = [self.remote]
        for p in (self.signed_peer, self.peer):
            if p is not None and p not in out:
                out.append(p)
        return out


class Outbox(Protocol):
    """How a manager answers: on one link, on both, or as a STATUSTEXT on both."""

    def send(self, link: LinkState, msg) -> None: ...

    def send_all(self, make: Callable[[], object]) -> None:
        """``make()`` once per link (a message, or None for nothing)."""
        ...

    def statustext(self, text: str, severity: int = ..., *, now: float | None = None) -> None:
        ...


def i16(x: float) -> int:
    return int(min(I16_MAX, max(-I16_MAX, round(x))))


def i32(x: float) -> int:
    return int(min(2**31 - 1, max(-(2**31), round(x))))


def finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def partner(msg) -> tuple[int, int]:
    """(system, component) that sent ``msg``: where the answer goes."""
    return msg.get_srcSystem(), msg.get_srcComponent()
