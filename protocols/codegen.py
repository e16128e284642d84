"""casadi Functions compiled to C once and cached per user (the simulator's physics).

casadi's virtual machine evaluates an SX function in about 1.8 us for the
quadrotor's RK4 step (600-odd operations); the same function generated as C
and compiled with gcc takes about 0.3 us (measured on the 2-core development
machine). :func:`compiled` generates, compiles and loads it, keyed by a hash
of the function's own serialisation, casadi's version and the flags, so any
change to the model makes a new library. Without gcc, or if anything fails,
it returns None and the caller keeps the casadi function: same arithmetic
order, the results agree to rounding.

The flight stack's NMPC has its own generator (flightstack.control.nmpc)
because it patches the generated solver code; both use :func:`cache_dir`.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

CFLAGS = ("-O2", "-fPIC", "-shared")


def cache_dir(kind: str) -> Path:
    """$XDG_CACHE_HOME/dca-sitl/<kind> (or ~/.cache/dca-sitl/<kind>)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dca-sitl" / kind


def _key(fn: ca.Function) -> str:
    h = hashlib.sha256()
    h.update(fn.serialize().encode())
    h.update(ca.__version__.encode())
    h.update(repr(CFLAGS).encode())
    return h.hexdigest()[:20]


def compiled(fn: ca.Function, kind: str = "physics") -> ca.Function | None:
    """``fn`` as generated C, compiled once per user; None when that is not possible."""
    name = fn.name()
    try:
        so = cache_dir(kind) / f"{name}_{_key(fn)}.so"
        if not so.exists():
            gcc = shutil.which("gcc")
            if gcc is None:
                raise RuntimeError("gcc not found")
            so.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=so.parent) as tmp:
                cwd = os.getcwd()
                try:  # casadi writes into the working directory
                    os.chdir(tmp)
                    fn.generate(f"{name}.c", {"with_header": False})
                finally:
                    os.chdir(cwd)
                out = Path(tmp) / f"{name}.so"
                r = subprocess.run([gcc, *CFLAGS, str(Path(tmp) / f"{name}.c"), "-o", str(out),
                                    "-lm"], capture_output=True, text=True, timeout=300)
                if r.returncode != 0:
                    raise RuntimeError(f"gcc failed: {r.stderr[-1000:]}")
                os.replace(out, so)  # atomic: a concurrent process sees all or nothing
        return ca.external(name, str(so))
    except Exception as exc:  # no compiler, read-only cache, casadi change, ...
        log.info("%s: not compiled (%s); casadi evaluates it", name, exc)
        return None
