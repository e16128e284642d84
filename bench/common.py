"""Shared bits of the benchmark scripts: table printing and JSON output."""

from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np


def stats_ms(samples_s) -> dict:
    a = np.asarray(samples_s, dtype=float) * 1e3
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "n": int(a.size)}


def machine() -> dict:
    import os

    return {"python": platform.python_version(), "machine": platform.machine(),
            "cpus": os.cpu_count()}


def write_json(path: str | None, data: dict) -> None:
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(data, indent=2) + "\n")


def check_sensing(parser, name: str | None) -> None:
    """Refuse an unknown ``--sensing`` (a profile of sitl/sim.toml) before anything
    runs: one line naming the option, exit 2."""
    if name is not None:
        from protocols.schema import ConfigError
        from sitl.config import load_sim_params

        try:
            load_sim_params(sensing=name, key="--sensing")
        except ConfigError as exc:
            parser.error(str(exc))


def print_table(rows: list[tuple], header: tuple) -> None:
    cols = list(zip(header, *rows, strict=True))
    widths = [max(len(str(c)) for c in col) for col in cols]
    for r in [header, tuple("-" * w for w in widths), *rows]:
        print("  ".join(str(c).rjust(w) for c, w in zip(r, widths, strict=True)))
