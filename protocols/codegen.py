"""casadi Functions compiled to C once and cached per user (the simulator's physics).

casadi's virtual machine evaluates an SX function in about 1.8 us for the
quadrotor's RK4 step (600-odd operations); the same function generated as C
and compiled with gcc takes about 0.3 us (measured on the 2-core development
machine). :func:`compiled` generates, compiles and loads it, keyed by a hash
of the function's own serialisation, casadi's version and the flags, so any
change to the model makes a new library. Without gcc, or if anything fails,
it returns None and the caller keeps the casadi function: same arithmetic
order, the results agree to rounding.

The flight stack's NMPC generates its own C (flightstack.control.nmpc and
nmpc_hpipm) and compiles it with :func:`build` into :func:`cache_dir`.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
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


def generate(gen, tmp: Path, *args) -> None:
    """``gen.generate(*args)`` (a Function or a CodeGenerator) inside ``tmp``: casadi
    writes its C file into the working directory."""
    cwd = os.getcwd()
    try:
        os.chdir(tmp)
        gen.generate(*args)
    finally:
        os.chdir(cwd)


def build(write_c: Callable[[Path], Path], so_path: Path, cflags: tuple[str, ...],
          libs: tuple[str, ...] = (), casadi_libs: bool = False) -> None:
    """Compile the C file ``write_c(tmp)`` writes into a scratch directory next to
    ``so_path`` into the shared library ``so_path`` (renamed into place: a concurrent
    process sees all of it or nothing). ``casadi_libs``: against the solver headers
    and libraries that ship in the casadi wheel. RuntimeError without gcc or if gcc
    fails."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc not found")
    extra: list[str] = []
    if casadi_libs:
        casadi_dir = Path(ca.__file__).parent
        inc = casadi_dir / "include"
        extra = [f"-I{inc}", f"-I{inc / 'osqp'}", f"-L{casadi_dir}",
                 f"-Wl,-rpath,{casadi_dir}"]
    so_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=so_path.parent) as tmp:
        c_file = write_c(Path(tmp))
        out = Path(tmp) / "out.so"
        r = subprocess.run([gcc, *cflags, str(c_file), "-o", str(out), *extra, *libs, "-lm"],
                           capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            raise RuntimeError(f"gcc failed: {r.stderr[-2000:]}")
        os.replace(out, so_path)


def compiled(fn: ca.Function, kind: str = "physics") -> ca.Function | None:
    """``fn`` as generated C, compiled once per user; None when that is not possible."""
    name = fn.name()
    try:
        so = cache_dir(kind) / f"{name}_{_key(fn)}.so"
        if not so.exists():
            def write_c(tmp: Path) -> Path:
                generate(fn, tmp, f"{name}.c", {"with_header": False})
                return tmp / f"{name}.c"

            build(write_c, so, CFLAGS)
        return ca.external(name, str(so))
    except Exception as exc:  # no compiler, read-only cache, casadi change, ...
        log.info("%s: not compiled (%s); casadi evaluates it", name, exc)
        return None
