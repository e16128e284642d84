"""``groundstation replay``: a flight log in the rerun viewer, or rendered headless to a PNG.

A ``.tlog`` is converted to an ``.rrd`` next to it first
(:func:`groundstation.tlog.tlog_to_rrd`). Then, for either:

1. The file is read here first (:func:`groundstation.flight.load_rrd`): a file that is not a
   flight log is refused with its reason before any viewer starts.
2. The viewer (the ``rerun`` binary of the rerun-sdk wheel) is started on it, through
   :class:`groundstation.viewer.Viewer`, which asks the viewer what it loaded. A file
   that holds no blueprint of its own (its writer was killed before it closed the log)
   is opened as a copy with the flight layout
   (:func:`groundstation.rrd_layout.flight_blueprint`) added (:func:`_with_layout`).
3. The replay succeeds only when the viewer shows the file's recording (same recording
   id, a ``sim_time`` timeline covering the flight) with the flight layout's views
   (3D world and events, the time series, zoomed on the impact), and its data at the
   cursor (the vehicle's position read back from the viewer equals the file's). The
   cursor is put at the impact (the payload attaching) when there is one, else at the
   end of the flight, and playback is paused there.

``--screenshot PNG`` does the same with a headless viewer (``--headless --renderer
vulkan``: needs a Vulkan driver, Debian ``mesa-vulkan-drivers``, software lavapipe) and
saves the window once the views have drawn. Any failure is a :class:`ReplayError`: one
line, exit code 1.
"""

from __future__ import annotations

import glob
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from .rrd_layout import POSITION, POSITION_VIEW, flight_blueprint
from .viewer import Viewer, ViewerError

LOAD_TIMEOUT_S = 60.0
MERGE_TIMEOUT_S = 120.0
#: After the data is in, how long the window gets to draw it and let its start-up
#: notifications fade before the screenshot (they cover the top right for ~2 s).
SETTLE_S = 3.0
WINDOW_SIZE = "1600x900"
VULKAN_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")
TIMELINE = "sim_time"


class ReplayError(RuntimeError):
    """One line for the user. ``exit_code`` 2: the file is not a flight log (a bad
    argument, as ``report`` says of it); 1: the viewer did not show it."""

    def __init__(self, message: str, exit_code: int = 2):
        super().__init__(message)
        self.exit_code = exit_code


def rerun_binary() -> str:
    """The viewer's own executable: the ``rerun`` on PATH is a Python wrapper that starts
    it as a child, which a signal to the wrapper would leave behind."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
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
    if not path.exists():
        raise ReplayError(f"{path}: no such file")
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


@dataclass
class Shown:
    """What the viewer showed: the facts a replay is checked against."""

    store_id: str
    recording_id: str
    t_range_s: tuple[float, float]
    cursor_s: float
    impact_s: float | None
    views: dict[str, str]          # view name -> view id
    p_W_at_cursor: list[float]     # /plots/position as the viewer has it at the cursor
    p_W_file: list[float]          # the same sample read from the file here
    layout_from: str               # "file", or the .rbl merged into a copy (killed log)
    viewer: Viewer | None = None


def _file_facts(rrd: Path):
    """(flight, impact time or None, recording entry, has its own blueprint)."""
    import rerun as rr

    from .flight import LogError, impact_time, load_rrd

    try:
        flight = load_rrd(rrd)
        with warnings.catch_warnings():  # a log without its footer (killed writer) is fine
            warnings.simplefilter("ignore")
            reader = rr.chunk.RrdReader(str(rrd))
            recs, bps = reader.recordings(), reader.blueprints()
    except (LogError, OSError, ValueError) as exc:
        raise ReplayError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - rerun's reader raises its own errors
        raise ReplayError(f"{rrd}: not a readable Rerun file ({exc})") from None
    if len(recs) != 1:
        raise ReplayError(f"{rrd}: {len(recs)} recordings in one file (expected one flight)")
    if not len(flight.t_truth):
        raise ReplayError(f"{rrd}: the recording holds no flight data")
    return flight, impact_time(flight), recs[0], bool(bps)


def _sample_at(t: float, times, values) -> list[float]:
    """The latest sample at or before t (what the viewer's latest-at query returns)."""
    import numpy as np

    k = int(np.searchsorted(times, t, side="right")) - 1
    return [float(x) for x in values[max(k, 0)]]


def show(path: str | Path, *, headless: bool, keep_open: bool = False,
         load_timeout_s: float = LOAD_TIMEOUT_S) -> Shown:
    """Open ``path`` in a viewer, check that it shows the flight, put the cursor at the
    impact. The viewer is closed on return unless ``keep_open`` (then ``Shown.viewer``)."""
    rrd = as_rrd(Path(path))
    flight, t_imp, rec, has_blueprint = _file_facts(rrd)
    if headless and vulkan_driver() is None:
        raise ReplayError("no Vulkan driver for the headless renderer (Debian: apt install "
                          "mesa-vulkan-drivers)", exit_code=1)
    tmp = tempfile.TemporaryDirectory(prefix="replay-")
    rbl, opened = None, rrd
    if not has_blueprint:
        rbl = Path(tmp.name) / (rrd.stem + ".rbl")
        flight_blueprint(t_imp).save(rec.application_id, str(rbl))
        opened = _with_layout(rrd, rbl, Path(tmp.name) / rrd.name)
    v = Viewer(rerun_binary(), [str(opened)], headless=headless,
               window_size=WINDOW_SIZE if headless else None)
    # the viewer streams a file in lazily: the copy it was given (a killed log's, with
    # the layout merged in) goes when the viewer does
    v.on_close.append(tmp.cleanup)
    ok = False
    try:
        try:
            v.start()
            shown = _check(v, flight, t_imp, rec, load_timeout_s)
        except ViewerError as exc:
            raise ReplayError(f"the viewer did not load {rrd}: {exc}", exit_code=1) from None
        shown.layout_from = "file" if rbl is None else str(rbl)
        shown.viewer = v if keep_open else None
        ok = True
        return shown
    finally:
        if not (ok and keep_open):  # a failed show never leaves a viewer behind
            v.close()


def _with_layout(rrd: Path, rbl: Path, out: Path) -> Path:
    """A copy of ``rrd`` with the blueprint ``rbl`` in it (``rerun rrd merge``).

    Not the two files side by side: the viewer registers each file with its local
    catalog on its own, and the layout was then sometimes lost to the heuristic one
    (seen in 1 of ~10 runs); nor the layout opened later (``viewer_open``), which the
    viewer never applied to the recording (its application id becomes the catalog's).
    """
    cmd = [rerun_binary(), "rrd", "merge", "--continue-on-error", str(rrd), str(rbl),
           "-o", str(out)]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=MERGE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise ReplayError(f"{rrd}: adding the flight layout took over {MERGE_TIMEOUT_S:g} s",
                          exit_code=1) from None
    if r.returncode != 0 or not out.exists():
        tail = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise ReplayError(f"{rrd}: adding the flight layout failed: {tail}", exit_code=1)
    return out


def _check(v: Viewer, flight, t_imp, rec, load_timeout_s: float) -> Shown:
    end = time.monotonic() + load_timeout_s
    shown = v.wait_recording(TIMELINE, load_timeout_s)
    if not shown["store_id"].endswith(":" + rec.recording_id):
        raise ViewerError(f"it shows recording {shown['store_id']}, not the file's "
                          f"{rec.recording_id}")
    tl = next(t for t in shown["timelines"] if t["timeline"]["name"] == TIMELINE)
    rng = tl.get("time_range", {})
    t0, t1 = rng.get("start", 0) * 1e-9, rng.get("end", 0) * 1e-9
    # the flight's own samples must lie within the range the viewer has (ns rounding)
    if t0 > flight.t_truth[0] + 1e-6 or t1 < flight.t_truth[-1] - 1e-6:
        raise ViewerError(f"its {TIMELINE} range {t0:.3f}-{t1:.3f} s does not cover the "
                          f"flight's {flight.t_truth[0]:.3f}-{flight.t_truth[-1]:.3f} s")
    cursor = t_imp if t_imp is not None else float(flight.t_truth[-1])
    t_ns = round(cursor * 1e9)
    v.seek(shown["store_id"], TIMELINE, t_ns, pause=True)
    want = {view.name for view in _blueprint_views(flight_blueprint(t_imp))}
    while True:
        st = v.state()
        views = {x["name"]: x["view_id"] for x in st.get("views") or []}
        if want <= set(views):
            break
        if time.monotonic() > end:
            raise ViewerError(f"it does not show the flight layout (views: "
                              f"{sorted(views) or 'none'}; missing {sorted(want - set(views))})")
        time.sleep(0.2)
    errors = [f"{x['name']}: {x.get('errors') or x.get('warnings')}" for x in st["views"]
              if x.get("errors")]
    if errors:
        raise ViewerError("a view reports errors: " + "; ".join(errors)[:300])
    # the data itself: the position series at the cursor, as the view sees it
    view_id = views[POSITION_VIEW]
    p_file = _sample_at(cursor, flight.t_truth, flight.p_W)
    p_view = None
    while True:
        got = v.latest_at(view_id, "/" + POSITION, TIMELINE, t_ns, ["Scalars:scalars"])
        for comp in got.get("components") or []:
            if comp.get("component") == "Scalars:scalars":
                p_view = [float(x) for x in json.loads(comp["json"])]
        if p_view is not None:
            break
        if time.monotonic() > end:
            raise ViewerError(f"no {POSITION} data at the cursor ({cursor:.3f} s) after "
                              f"{load_timeout_s:g} s")
        time.sleep(0.2)
    if len(p_view) != 3 or any(not math.isclose(a, b, abs_tol=1e-6)
                               for a, b in zip(p_view, p_file, strict=False)):
        raise ViewerError(f"its position at {cursor:.3f} s is {p_view}, the file's {p_file}")
    st = v.state()
    cur = next(r for r in st["recordings"] if r["store_id"] == shown["store_id"])
    cursor_ns = cur.get("current_time", {}).get("time", {}).get("time")
    if cursor_ns is None or abs(cursor_ns - t_ns) > 1000 or \
            cur.get("play_state") != "PLAY_STATE_PAUSED":
        raise ViewerError(f"the time cursor is at {cursor_ns} ns ({cur.get('play_state')}), "
                          f"not paused at {t_ns} ns")
    return Shown(store_id=shown["store_id"], recording_id=rec.recording_id,
                 t_range_s=(t0, t1), cursor_s=cursor_ns * 1e-9, impact_s=t_imp, views=views,
                 p_W_at_cursor=p_view, p_W_file=p_file, layout_from="file")


def _blueprint_views(bp):
    """Every view (leaf) of a blueprint, depth first."""
    import rerun.blueprint as rrb

    out, stack = [], [bp.root_container]
    while stack:
        node = stack.pop()
        if isinstance(node, rrb.View):
            out.append(node)
        else:
            stack.extend(getattr(node, "contents", []) or [])
    return out


def _summary(s: Shown) -> str:
    at = f"the impact, {s.cursor_s:.3f} s" if s.impact_s is not None else \
        f"the end, {s.cursor_s:.3f} s (no impact in this flight)"
    layout = "its own blueprint" if s.layout_from == "file" else "the flight layout, added"
    return (f"recording {s.recording_id}, sim_time {s.t_range_s[0]:.2f}-{s.t_range_s[1]:.2f} s, "
            f"{len(s.views)} views from {layout}, paused at {at}")


def replay(path: Path, screenshot: str | None = None) -> int:
    if screenshot is not None:
        png = Path(screenshot)
        if png.suffix.lower() != ".png":
            raise ReplayError(f"{png}: the screenshot must be a .png file")
        if not png.resolve().parent.is_dir():
            raise ReplayError(f"{png}: directory {png.resolve().parent} does not exist")
        s = show(path, headless=True, keep_open=True)
        try:
            time.sleep(SETTLE_S)
            s.viewer.screenshot(png, max_size=0)
        except ViewerError as exc:
            raise ReplayError(f"the screenshot failed: {exc}", exit_code=1) from None
        finally:
            s.viewer.close()
        print(f"{png}: {_summary(s)}")
        return 0
    s = show(path, headless=False, keep_open=True)
    print(f"viewer {s.viewer.endpoint}: {_summary(s)}; close its window to end", flush=True)
    try:
        return s.viewer.wait()
    except KeyboardInterrupt:
        return 130
    finally:
        s.viewer.close()
