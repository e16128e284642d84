"""``groundstation replay``: a flight log in the rerun viewer, or rendered headless to a PNG.

A ``.tlog`` is converted to an ``.rrd`` next to it first
(:func:`groundstation.tlog.tlog_to_rrd`). The viewer is the ``rerun`` binary
shipped in the rerun-sdk wheel. ``--screenshot`` runs it as ``rerun FILE
--headless --renderer vulkan --port 0 --screenshot-to PNG``, which needs a
Vulkan driver (Debian: ``mesa-vulkan-drivers``, software lavapipe); without
one the command says so and exits 2.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import sys
from pathlib import Path

SCREENSHOT_TIMEOUT_S = 180.0
VULKAN_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")


class ReplayError(RuntimeError):
    pass


def rerun_binary() -> str:
    here = Path(sys.executable).parent / "rerun"
    if here.exists():
        return str(here)
    found = shutil.which("rerun")
    if found is None:
        raise ReplayError("the rerun viewer is not installed (pip install rerun-sdk)")
    return found


def vulkan_driver() -> str | None:
    """Path of an installed Vulkan ICD manifest (None: no headless renderer here)."""
    env = os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES")
    if env:
        return env
    for d in VULKAN_ICD_DIRS:
        hits = sorted(glob.glob(os.path.join(d, "*.json")))
        if hits:
            return hits[0]
    return None


def as_rrd(path: Path) -> Path:
    if path.suffix == ".rrd":
        return path
    if path.suffix == ".tlog":
        from .tlog import tlog_to_rrd

        out = path.with_suffix(".rrd")
        if out.exists():
            out = path.with_name(path.stem + ".from-tlog.rrd")
        try:
            tlog_to_rrd(str(path), str(out))
        except (ValueError, OSError) as exc:
            raise ReplayError(str(exc)) from None
        return out
    raise ReplayError(f"{path}: not a .rrd or .tlog file")


def image_is_blank(png: Path) -> bool:
    """True when the image has (almost) one colour: a renderer that drew nothing."""
    import numpy as np
    from PIL import Image

    a = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    flat = a.reshape(-1, 3)
    return bool(flat.std(axis=0).max() < 2.0)


def render_screenshot(rrd: Path, png: Path, size: str = "1600x900") -> None:
    if vulkan_driver() is None:
        raise ReplayError("no Vulkan driver for the headless renderer (Debian: apt install "
                          "mesa-vulkan-drivers)")
    cmd = [rerun_binary(), str(rrd), "--headless", "--renderer", "vulkan", "--port", "0",
           "--window-size", size, "--screenshot-to", str(png)]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=SCREENSHOT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise ReplayError(f"the headless viewer did not finish in {SCREENSHOT_TIMEOUT_S:g} s") \
            from None
    if r.returncode != 0 or not png.exists():
        tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["no output"]
        raise ReplayError(f"the headless viewer failed (exit {r.returncode}): {tail[0]}")


def replay(path: Path, screenshot: str | None = None) -> int:
    rrd = as_rrd(Path(path))
    if screenshot is not None:
        png = Path(screenshot)
        render_screenshot(rrd, png)
        print(f"{png}: {'BLANK' if image_is_blank(png) else 'rendered'} from {rrd}")
        return 0
    return subprocess.call([rerun_binary(), str(rrd)])
