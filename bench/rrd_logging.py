"""The cost of logging a flight to ``.rrd`` (:class:`groundstation.rrd.RrdLogger`).

``python -m bench.rrd_logging [seconds]`` prints the CPU time per second of flight (500 Hz
truth + 500 Hz status), as JSON.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from groundstation.rrd import RrdLogger
from protocols.messages import PAYLOAD_ATTACHED, PAYLOAD_NONE, ControlStatusMsg, TruthMsg


def synthetic_flight(seconds: float) -> tuple[list[TruthMsg], list[ControlStatusMsg]]:
    """Truth and status at 500 Hz for ``seconds``: an orbit of 1 m radius at 1.5 m,
    x_pred 21 x 13 on every 5th status as the flight stack publishes it, and a payload
    attached (the impact) from half-way on."""
    n = int(round(seconds / 0.002))
    t = np.arange(n) * 0.002
    p = np.stack([np.cos(t), np.sin(t), np.full(n, 1.5)], axis=1)
    v = np.stack([-np.sin(t), np.cos(t), np.zeros(n)], axis=1)
    q = np.stack([np.cos(t / 2), np.zeros(n), np.zeros(n), np.sin(t / 2)], axis=1)
    truth = [TruthMsg(t[i], p[i] + 0.01, q[i], v[i], np.zeros(3), np.full(4, 4.7),
                      np.full(4, 4.7), PAYLOAD_ATTACHED if t[i] > seconds / 2 else PAYLOAD_NONE,
                      p[i] if t[i] > seconds / 2 else np.full(3, np.nan), 1.9, i)
             for i in range(n)]
    x_pred = np.zeros((21, 13))
    status = [ControlStatusMsg(t[i], np.full(4, 4.7), p[i], v[i], 18.6, np.zeros(3), 18.6,
                               np.zeros(3), 1.0, np.arange(8.0), np.zeros(3), np.zeros(3),
                               np.zeros(4, bool), np.zeros(4), i % 5 == 0, 0.003, 0,
                               x_pred if i % 5 == 0 else None, "dca", i)
              for i in range(n)]
    return truth, status


def bench_logging(seconds: float = 20.0, path: str | Path | None = None,
                  flush_every_s: float = 0.5) -> dict:
    """CPU cost of :class:`RrdLogger` per second of flight (500 Hz truth + 500 Hz status).

    The messages of :func:`synthetic_flight` are built first; then each
    ``flush_every_s`` of sim time is added and flushed, as the background thread does in
    real time. The cost is the process CPU time (all threads, rerun's own writer threads
    included) of the adds, the flushes and the close, divided by the sim seconds.
    """
    import os
    import tempfile

    truth, status = synthetic_flight(seconds)
    n = len(truth)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(path) if path is not None else Path(tmp) / "bench.rrd"
        per_flush = int(round(flush_every_s / 0.002))
        cpu0, wall0 = time.process_time(), time.perf_counter()
        lg = RrdLogger(out, background=False)
        for a in range(0, n, per_flush):
            for i in range(a, min(n, a + per_flush)):
                lg.add_truth(truth[i])
                lg.add_status(status[i])
            lg.flush()
        lg.close()
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        size = os.path.getsize(out)
    return {"sim_s": seconds, "cpu_s": cpu, "wall_s": wall,
            "cpu_s_per_flight_s": cpu / seconds, "bytes_per_flight_s": size / seconds,
            "flushes": lg.stats["flushes"], "flush_s_max": lg.stats["flush_s_max"]}


if __name__ == "__main__":  # python -m bench.rrd_logging [seconds]
    import json
    import sys

    print(json.dumps(bench_logging(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0), indent=1))
