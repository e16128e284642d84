"""A flight's figures from its log (``.rrd`` or ``.tlog``): tracking errors, impact, recovery.

Tracking errors are eqs. 26-27 of the paper on the true state against the reference the
controller flew, e_p(t) = ||p_W(t) - p_ref_W(t)||, e_v(t) = ||v_W(t) - v_ref_W(t)||,
MAE_p = mean e_p, MAE_v = mean e_v. From an ``.rrd`` the pairs are made exactly as
``bench.sitl_pair.metrics`` makes them: a truth sample is paired with the status sample
of the same ``round(t * 1e6)`` (the last one when a key repeats), unpaired samples are
left out. A ``.tlog`` carries position (LOCAL_POSITION_NED) and reference
(POSITION_TARGET_LOCAL_NED) at different rates and times, so there the reference is
interpolated linearly to each position sample's time (samples outside the reference's
span, or more than :data:`TLOG_MAX_GAP_S` from the nearest reference sample, are left
out); a .tlog has no NMPC figures (None).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .flight import (  # noqa: F401 - tracking_errors and impact_time: the report's own terms
    TLOG_MAX_GAP_S,
    Flight,
    LogError,
    impact_time,
    load_rrd,
    tilt_deg,
    tracking_errors,
)

#: Recovery threshold floor, m, and the hold time, s (see :func:`recovery_time`).
RECOVERY_FLOOR_M = 0.05
RECOVERY_HOLD_S = 1.0
def recovery_threshold(t: np.ndarray, e_p: np.ndarray, t_impact: float) -> float:
    """e_thr = max(5 cm, 2 median(e_p before the impact) + 1 cm), m."""
    pre = e_p[t < t_impact]
    pre = pre[np.isfinite(pre)]
    if not len(pre):
        return RECOVERY_FLOOR_M
    return max(RECOVERY_FLOOR_M, 2.0 * float(np.median(pre)) + 0.01)


def recovery_time(t: np.ndarray, e_p: np.ndarray, t_impact: float, threshold: float,
                  hold_s: float = RECOVERY_HOLD_S) -> float | None:
    """Time from the impact until the position error is back below ``threshold`` for good.

    t_rec = t_r - t_impact with t_r the first paired sample time >= t_impact such that
    every sample in [t_r, t_r + hold_s] has e_p < threshold and the log goes on to at
    least t_r + hold_s. 0 when the error never reached the threshold; None when it never
    recovers within the log (or the log ends less than hold_s after the impact).
    """
    after = t >= t_impact
    ta, ea = t[after], e_p[after]
    if not len(ta):
        return None
    above = np.nonzero(~(ea < threshold))[0]  # NaN counts as above
    cand = np.concatenate([[0], above + 1])
    cand = cand[cand < len(ta)]
    cand = cand[ea[cand] < threshold]
    if not len(cand):
        return None
    t_above = np.concatenate([ta[above], [np.inf]])
    t_next = t_above[np.searchsorted(above, cand)]  # first above sample after each candidate
    good = (t_next > ta[cand] + hold_s) & (ta[-1] >= ta[cand] + hold_s - 1e-9)
    if not good.any():
        return None
    return float(ta[cand[np.argmax(good)]] - t_impact)


def _cm(x) -> float | None:
    return None if x is None else float(100.0 * x)


def compute_report(flight: Flight) -> dict:
    """The figures of one flight (JSON-serialisable; None where the log cannot tell).

    ``duration_s`` (truth span), ``samples`` (paired samples), ``mae_p_cm``,
    ``mae_v_cm_s``, ``max_pos_err_cm``, ``max_vel_err_cm_s`` (eqs. 26-27 and their
    maxima), ``impact_time_s`` (:func:`impact_time`), ``recovery_threshold_cm``,
    ``recovery_time_s`` (:func:`recovery_time` with :func:`recovery_threshold`),
    ``max_pos_err_after_impact_cm`` (t >= impact), ``mae_p_pre_impact_cm`` (t <
    impact; None without an impact), ``tilt_max_deg`` (max angle between z_B and z_W),
    ``nmpc``: {count, median_ms, p99_ms, max_ms} of the solve times or None.
    """
    t, e_p, e_v = tracking_errors(flight)
    n = len(t)
    rep: dict = {
        "path": flight.path,
        "source": flight.source,
        "duration_s": flight.duration_s,
        "samples": int(n),
        "mae_p_cm": float(100 * e_p.mean()) if n else math.nan,
        "mae_v_cm_s": float(100 * e_v.mean()) if n else math.nan,
        "max_pos_err_cm": float(100 * e_p.max()) if n else math.nan,
        "max_vel_err_cm_s": float(100 * e_v.max()) if n else math.nan,
    }
    t_imp = impact_time(flight)
    rep["impact_time_s"] = t_imp
    rep["recovery_threshold_cm"] = None
    rep["recovery_time_s"] = None
    rep["max_pos_err_after_impact_cm"] = None
    rep["mae_p_pre_impact_cm"] = None
    if t_imp is not None and n:
        thr = recovery_threshold(t, e_p, t_imp)
        rep["recovery_threshold_cm"] = _cm(thr)
        rep["recovery_time_s"] = recovery_time(t, e_p, t_imp, thr)
        post, pre = e_p[t >= t_imp], e_p[t < t_imp]
        rep["max_pos_err_after_impact_cm"] = _cm(post.max()) if len(post) else None
        rep["mae_p_pre_impact_cm"] = _cm(pre.mean()) if len(pre) else None
    q = flight.q_WB
    rep["tilt_max_deg"] = float(np.nanmax(tilt_deg(q))) if len(q) else None
    s = np.asarray(flight.nmpc_solve_s, dtype=float)
    s = s[np.isfinite(s)]
    rep["nmpc"] = None if not len(s) else {
        "count": int(len(s)),
        "median_ms": float(1e3 * np.median(s)),
        "p99_ms": float(1e3 * np.percentile(s, 99)),
        "max_ms": float(1e3 * s.max()),
    }
    return rep


_ROWS = (
    ("duration_s", "duration", "s", 2),
    ("samples", "paired samples", "", 0),
    ("mae_p_cm", "MAE_p", "cm", 2),
    ("mae_v_cm_s", "MAE_v", "cm/s", 2),
    ("max_pos_err_cm", "max position error", "cm", 2),
    ("max_vel_err_cm_s", "max velocity error", "cm/s", 2),
    ("impact_time_s", "impact at", "s", 3),
    ("mae_p_pre_impact_cm", "MAE_p before impact", "cm", 2),
    ("max_pos_err_after_impact_cm", "max position error after impact", "cm", 2),
    ("recovery_threshold_cm", "recovery threshold", "cm", 2),
    ("recovery_time_s", "recovery time", "s", 3),
    ("tilt_max_deg", "max tilt", "deg", 1),
)
_NMPC_ROWS = (("count", "NMPC solves", "", 0), ("median_ms", "NMPC solve median", "ms", 2),
              ("p99_ms", "NMPC solve p99", "ms", 2), ("max_ms", "NMPC solve max", "ms", 2))


def _fmt(v, digits: int) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return f"{v:.{digits}f}" if digits else f"{int(v)}"


def format_report(d: dict) -> str:
    """The report as an aligned table (label, value, unit), one figure per line."""
    rows = [(label, _fmt(d.get(key), digits), unit) for key, label, unit, digits in _ROWS]
    nmpc = d.get("nmpc")
    for key, label, unit, digits in _NMPC_ROWS:
        rows.append((label, _fmt(None if nmpc is None else nmpc.get(key), digits), unit))
    wl = max(len(r[0]) for r in rows)
    wv = max(len(r[1]) for r in rows)
    head = f"{d.get('path', '')} ({d.get('source', '?')})".strip()
    lines = [head] if head else []
    lines += [f"  {label:<{wl}}  {value:>{wv}} {unit}".rstrip() for label, value, unit in rows]
    return "\n".join(lines)


def report_file(path: str | Path) -> dict:
    """:func:`compute_report` of an ``.rrd`` (:func:`~groundstation.flight.load_rrd`) or a
    ``.tlog`` (:func:`~groundstation.tlog.read_tlog`), by suffix; LogError otherwise."""
    p = Path(path)
    if not p.exists():
        raise LogError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".rrd":
        flight = load_rrd(p)
    elif suffix == ".tlog":
        from .tlog import read_tlog

        flight = read_tlog(p)
    else:
        raise LogError(f"{p}: unknown log type {p.suffix or '(no suffix)'!r}; "
                       "expected .rrd (Rerun) or .tlog (MAVLink telemetry log)")
    return compute_report(flight)
