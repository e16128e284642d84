"""The parameter protocol (:class:`flightstack.param_store.ParamStore`).

PARAM_REQUEST_LIST streams every PARAM_VALUE, paced at :data:`PARAM_RATE_HZ`
(restarted by a new request); PARAM_REQUEST_READ by name (index -1) or index;
PARAM_SET is answered with PARAM_VALUE on both links, as PX4 announces changes: the new
value, or when refused the old value followed by a STATUSTEXT with the reason (a client
waiting for its value times out and retries: MAVSDK's ``set_param_*`` ends in TIMEOUT
after its 5 retries, the reason in its log). An unknown name gets a STATUSTEXT and no
PARAM_VALUE (the client times out). After an accepted set, ``on_params(params.current())``
(a constructor argument) lets the owner hand the new values on, e.g. to
``commander.set_params``; ``ParamStore.version`` can be polled instead. The store
decides what is accepted (its schema and the controllers' checks); this manager converts.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable

from protocols import mavlink as mav
from protocols.mavlink_enums import MavSeverity

from ..param_store import ParamStore
from .base import LinkState, Outbox

M = mav.mavlink
log = logging.getLogger("flightstack.mavlink")

PARAM_RATE_HZ = 500.0  # PARAM_VALUE stream pace of PARAM_REQUEST_LIST


class ParameterManager:
    def __init__(self, params: ParamStore, out: Outbox, counters: dict,
                 on_params: Callable | None = None):
        self.params = params
        self.out = out
        self.counters = counters
        #: called (link thread) with ``params.current()`` after each accepted PARAM_SET
        self.on_params = on_params
        self._queue: dict[str, deque] = {}  # link -> indices still to send of a list
        self._next_t: dict[str, float] = {}

    def _value(self, index: int):
        info = self.params.at(index)
        value, ptype = self.params.to_wire(info.name)
        return M.MAVLink_param_value_message(info.name.encode("ascii"), value, ptype,
                                             self.params.count, index)

    def next_deadline(self, link: LinkState) -> float:
        return self._next_t[link.name] if self._queue.get(link.name) else math.inf

    def tick(self, link: LinkState, now: float) -> None:
        """Send the PARAM_VALUEs now due of a PARAM_REQUEST_LIST (PARAM_RATE_HZ on average)."""
        queue = self._queue.get(link.name)
        if not queue or now < self._next_t[link.name]:
            return
        due = int((now - self._next_t[link.name]) * PARAM_RATE_HZ) + 1
        k = min(due, len(queue), 32)
        for _ in range(k):
            self.out.send(link, self._value(queue.popleft()))
            self.counters["params_sent"] += 1
        self._next_t[link.name] = max(self._next_t[link.name] + k / PARAM_RATE_HZ, now - 0.05)

    def on_request_list(self, link: LinkState, msg) -> None:
        self._queue[link.name] = deque(range(self.params.count))
        self._next_t[link.name] = time.monotonic()

    def on_request_read(self, link: LinkState, msg) -> None:
        if msg.param_index >= 0:
            if msg.param_index >= self.params.count:
                return
            index = msg.param_index
        else:
            info = self.params.find(msg.param_id)
            if info is None:
                log.info("PARAM_REQUEST_READ for unknown %r", msg.param_id)
                return
            index = info.index
        self.out.send(link, self._value(index))
        self.counters["params_sent"] += 1

    def on_set(self, link: LinkState, msg) -> None:
        name = msg.param_id
        info = self.params.find(name)
        if info is None:
            self.out.statustext(f"param set: unknown parameter {name}", MavSeverity.WARNING)
            return
        try:
            value = self.params.from_wire(info.name, msg.param_value, msg.param_type)
        except ValueError as exc:
            ok, reason = False, f"{info.name}: {exc}"
        else:
            ok, _old, reason = self.params.set(info.name, value)
        if ok and self.on_params is not None:
            try:
                self.on_params(self.params.current())
            except Exception:  # noqa: BLE001
                self.counters["handler_errors"] += 1
                log.exception("on_params callback failed")
        self.out.send_all(lambda: self._value(info.index))
        self.counters["params_sent"] += 1
        if not ok:
            self.out.statustext(f"param {reason}"[:200], MavSeverity.WARNING)
