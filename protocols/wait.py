"""Waiting for the lockstep peer's next message: poll briefly, then block.

In lockstep the simulator and the flight stack hand each sample back and forth,
so the pair's speed is set by the round trip. A blocking ``select`` on a TCP
socket costs a sleep and a wake-up each way, and on the 2-core development VM
a loopback round trip measured that way is about 100 us (``bench/transport.py``).
Polling a non-blocking socket for the first ``spin_s`` instead measured 9 us:
each process keeps its own core while the other one computes.

Polling only pays while the answer comes quickly. :class:`Waiter` therefore
adapts: it polls only while recent answers came within ``spin_s`` (tracked
per wait), so at real-time pacing (a sample every 2 ms) it blocks as before
and uses no CPU waiting, and at ``--speed max`` it polls. It never polls
longer than ``spin_s`` per wait; beyond that it blocks in ``select`` with
the caller's timeout.
"""

from __future__ import annotations

import select
import socket
import time

_perf = time.perf_counter


class Waiter:
    """recv() on a non-blocking socket: poll for up to ``spin_s``, then ``select``.

    ``recv(timeout_s)`` returns the bytes received, ``b""`` when the peer
    closed the stream, or ``None`` when nothing came within ``timeout_s``;
    OSError propagates. ``spin_s = 0`` never polls.

    Counters: ``spun`` (answers caught by polling), ``blocked`` (waits that
    went to ``select``).
    """

    def __init__(self, sock: socket.socket, spin_s: float = 0.0, bufsize: int = 65536):
        if not spin_s >= 0.0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s!r}")
        sock.setblocking(False)
        self.sock = sock
        self.spin_s = float(spin_s)
        self.bufsize = bufsize
        self._poll = self.spin_s > 0.0  # poll next time (the last answer came in time)
        self.spun = 0
        self.blocked = 0

    def recv(self, timeout_s: float):
        sock, n = self.sock, self.bufsize
        t0 = _perf()
        if self._poll:
            deadline = t0 + self.spin_s
            recv = sock.recv
            while True:
                try:
                    data = recv(n)
                except (BlockingIOError, InterruptedError):
                    if _perf() > deadline:
                        break
                    continue
                self.spun += 1
                return data
        self.blocked += 1
        r, _, _ = select.select([sock], [], [], timeout_s)
        if not r:
            self._poll = False
            return None
        try:
            data = sock.recv(n)
        except (BlockingIOError, InterruptedError):
            return None
        # Poll next time only if this answer would have been caught by polling.
        self._poll = self.spin_s > 0.0 and _perf() - t0 <= self.spin_s
        return data
