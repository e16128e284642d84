"""MAVLink telemetry logs (``.tlog``): read them into a :class:`~groundstation.flight.Flight`,
convert them for the Rerun viewer, and write them.

A ``.tlog`` (QGroundControl, MAVProxy) is a sequence of records, each an 8-byte
big-endian UNIX time in microseconds (when the ground station received the frame)
followed by one raw MAVLink frame. pymavlink reads it (``mavutil.mavlink_connection``
picks its log reader from the suffix). What the vehicle sends (``flightstack.mavlink``):

* LOCAL_POSITION_NED -> ``t_truth``, ``p_W``, ``v_W``: ENU = (y, x, -z)_NED
  (:func:`protocols.frames.ned_to_enu`);
* ATTITUDE_QUATERNION -> ``t_att``, ``q_WB``: q_ENU_FLU from q_NED_FRD
  (:func:`protocols.frames.quat_ned_frd_to_enu_flu`);
* POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED; the reference the controller flies)
  -> ``t_status``, ``p_ref_W``, ``v_ref_W`` (NaN for the parts the type_mask ignores);
* ACTUATOR_OUTPUT_STATUS (rotor commands as fractions of f_max) -> ``t_rotor``,
  ``u_rotor_N`` = fraction * ``f_max_N`` (the X650's 16 N unless told otherwise);
* STATUSTEXT (chunks with an id reassembled) -> ``events``.

Time is the vehicle's (``time_boot_ms``, ``time_usec`` = sim time). STATUSTEXT has no
time field: it gets the vehicle time of the closest earlier timed message of the same
vehicle plus the receive-time difference (or, before any, of the first later one).
Position, attitude and target samples are sorted by time; a repeated time keeps the
last sample. Only one vehicle is read: ``sysid``, or the first that sends
LOCAL_POSITION_NED.
"""

from __future__ import annotations

import struct
import threading
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from protocols import frames
from protocols.mavlink import mavlink_module

# rerun (via .rrd, ~0.4 s to import) is loaded only where a Flight is read or converted,
# so the ground station's MAVLink link (which writes .tlog files) starts fast.
if TYPE_CHECKING:
    from .flight import Flight

mavlink = mavlink_module()  # sets MAVLINK20 / MAVLINK_DIALECT before mavutil is imported
from pymavlink import mavutil  # noqa: E402 - after the dialect environment

#: Rotor command scale of ACTUATOR_OUTPUT_STATUS (fraction of f_max), N.
DEFAULT_F_MAX_N = 16.0

_TIMED = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "POSITION_TARGET_LOCAL_NED",
          "ATTITUDE", "GLOBAL_POSITION_INT")
_POS_IGNORE = 0b000000000111  # POSITION_TARGET_TYPEMASK X/Y/Z_IGNORE
_VEL_IGNORE = 0b000000111000


def severity_level(severity: int) -> str:
    """MAV_SEVERITY -> rerun TextLogLevel (0-2 CRITICAL, 3 ERROR, 4 WARN, 5-6 INFO, 7 DEBUG)."""
    if severity <= 2:
        return "CRITICAL"
    return {3: "ERROR", 4: "WARN", 5: "INFO", 6: "INFO"}.get(int(severity), "DEBUG")


class TlogWriter:
    """Writes a ``.tlog``: per frame the 8-byte big-endian receive time (us) and the frame.

    ``write(msg, t_unix_s)`` packs a pymavlink message (with this writer's MAVLink
    instance, i.e. its system/component ids and sequence); ``write_raw(frame, t_unix_s)``
    stores bytes as received. Thread-safe; ``flush`` after each frame is left to the OS
    (call :meth:`flush` or :meth:`close`). Context manager.
    """

    def __init__(self, path: str | Path, src_system: int = 1, src_component: int = 1):
        self.path = Path(path)
        self._f = open(self.path, "wb")
        self._lock = threading.Lock()
        self.mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)

    def write_raw(self, frame: bytes, t_unix_s: float) -> None:
        with self._lock:
            self._f.write(struct.pack(">Q", int(round(t_unix_s * 1e6))) + bytes(frame))

    def write(self, msg, t_unix_s: float) -> None:
        with self._lock:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            self._f.write(struct.pack(">Q", int(round(t_unix_s * 1e6))) + buf)

    def flush(self) -> None:
        with self._lock:
            self._f.flush()

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _sorted_unique(t: list[float], *cols: list) -> tuple:
    """Sort by time (stable) and keep the last sample of each repeated time."""
    ta = np.asarray(t, dtype=float)
    order = np.argsort(ta, kind="stable")
    ts = ta[order]
    last = np.ones(len(ts), dtype=bool)
    last[:-1] = ts[1:] != ts[:-1]
    idx = order[last]
    return (ta[idx],) + tuple(np.asarray(c, dtype=float)[idx] for c in cols)


def read_tlog(path: str | Path, *, sysid: int | None = None,
              f_max_N: float = DEFAULT_F_MAX_N) -> Flight:
    """A :class:`~groundstation.flight.Flight` (``source="tlog"``) from a MAVLink ``.tlog``.

    No payload state, mass, k_t or NMPC data (None / empty). Raises
    :class:`~groundstation.flight.LogError` naming the file when it is missing, empty,
    holds no MAVLink frames, or no LOCAL_POSITION_NED of the vehicle.
    """
    from .flight import Flight, LogError, readable_file

    p = readable_file(path, "a MAVLink .tlog")
    try:
        mlog = mavutil.mavlink_connection(str(p), notimestamps=False, robust_parsing=True)
    except Exception as exc:  # noqa: BLE001
        raise LogError(f"{p}: cannot open as a MAVLink log ({exc})") from exc
    pos_t, pos_p, pos_v = [], [], []
    att_t, att_q = [], []
    ref_t, ref_p, ref_v = [], [], []
    out_t, out_u = [], []
    anchors_rx, anchors_t = [], []  # receive time -> vehicle time
    texts = []  # (rx time, severity, text)
    chunks: dict[tuple, list] = {}
    good = 0
    try:
        while True:
            m = mlog.recv_msg()
            if m is None:
                break
            kind = m.get_type()
            if kind == "BAD_DATA":
                continue
            good += 1
            src = m.get_srcSystem()
            if sysid is None and kind == "LOCAL_POSITION_NED":
                sysid = src
            if sysid is not None and src != sysid:
                continue
            rx = float(getattr(m, "_timestamp", 0.0))
            if kind in _TIMED:
                anchors_rx.append(rx)
                anchors_t.append(m.time_boot_ms / 1e3)
            if kind == "LOCAL_POSITION_NED":
                pos_t.append(m.time_boot_ms / 1e3)
                pos_p.append((m.x, m.y, m.z))
                pos_v.append((m.vx, m.vy, m.vz))
            elif kind == "ATTITUDE_QUATERNION":
                att_t.append(m.time_boot_ms / 1e3)
                att_q.append((m.q1, m.q2, m.q3, m.q4))
            elif kind == "POSITION_TARGET_LOCAL_NED":
                if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
                    continue
                nan = float("nan")
                ign = int(m.type_mask)
                ref_t.append(m.time_boot_ms / 1e3)
                ref_p.append((nan,) * 3 if ign & _POS_IGNORE else (m.x, m.y, m.z))
                ref_v.append((nan,) * 3 if ign & _VEL_IGNORE else (m.vx, m.vy, m.vz))
            elif kind == "ACTUATOR_OUTPUT_STATUS":
                out_t.append(m.time_usec / 1e6)
                out_u.append(tuple(m.actuator[:4]))
                anchors_rx.append(rx)
                anchors_t.append(m.time_usec / 1e6)
            elif kind == "STATUSTEXT":
                _statustext(m, rx, src, texts, chunks)
    except Exception as exc:  # noqa: BLE001 - pymavlink's parser errors are untyped
        raise LogError(f"{p}: unreadable MAVLink data ({type(exc).__name__}: {exc})") from exc
    finally:
        mlog.close()
    for (_src, _id), parts in chunks.items():  # texts whose last chunk never came
        texts.append((parts[0][0], parts[0][1], "".join(x[2] for x in parts)))
    if not good:
        raise LogError(f"{p}: no MAVLink frames, not a .tlog")
    if not pos_t:
        raise LogError(f"{p}: no LOCAL_POSITION_NED"
                       + (f" from system {sysid}" if sysid is not None else "")
                       + ", nothing to report")

    t_truth, p_ned, v_ned = _sorted_unique(pos_t, pos_p, pos_v)
    t_att, q_ned = _sorted_unique(att_t, att_q) if att_t else (np.zeros(0), np.zeros((0, 4)))
    if ref_t:
        t_status, pr_ned, vr_ned = _sorted_unique(ref_t, ref_p, ref_v)
    else:
        t_status, pr_ned, vr_ned = np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    if out_t:
        t_rotor, u = _sorted_unique(out_t, out_u)
    else:
        t_rotor, u = np.zeros(0), np.zeros((0, 4))
    events, levels = _event_times(texts, anchors_rx, anchors_t)
    return Flight(
        path=str(p), source="tlog",
        t_truth=t_truth, p_W=frames.ned_to_enu(p_ned), v_W=frames.ned_to_enu(v_ned),
        t_att=t_att,
        q_WB=frames.quat_ned_frd_to_enu_flu(q_ned) if len(q_ned) else np.zeros((0, 4)),
        payload_state=None, mass_kg=None,
        t_status=t_status,
        p_ref_W=frames.ned_to_enu(pr_ned) if len(pr_ned) else np.zeros((0, 3)),
        v_ref_W=frames.ned_to_enu(vr_ned) if len(vr_ned) else np.zeros((0, 3)),
        k_t=np.full(len(t_status), np.nan),
        t_nmpc=np.zeros(0), nmpc_solve_s=np.zeros(0),
        t_rotor=t_rotor, u_rotor_N=u * float(f_max_N),
        events=events, event_levels=levels,
    )


def _statustext(m, rx: float, src: int, texts: list, chunks: dict) -> None:
    text = m.text if isinstance(m.text, str) else bytes(m.text).decode("ascii", "replace")
    text = text.rstrip("\x00")
    mid = int(getattr(m, "id", 0) or 0)
    if mid == 0:
        texts.append((rx, int(m.severity), text))
        return
    parts = chunks.setdefault((src, mid), [])
    parts.append((rx, int(m.severity), text))
    if len(text) < 50:  # the last chunk is shorter than the 50-byte field
        del chunks[(src, mid)]
        texts.append((parts[0][0], parts[0][1], "".join(x[2] for x in parts)))


def _event_times(texts: list, anchors_rx: list, anchors_t: list):
    """STATUSTEXTs on the vehicle's clock (see the module docstring), in time order."""
    if not texts:
        return [], []
    rx = np.asarray(anchors_rx, dtype=float)
    tv = np.asarray(anchors_t, dtype=float)
    out = []
    for t_rx, sev, text in texts:
        if len(rx):
            before = np.nonzero(rx <= t_rx)[0]
            k = before[-1] if len(before) else int(np.argmin(rx))
            t = tv[k] + (t_rx - rx[k])
        else:
            t = 0.0
        out.append((float(t), text, severity_level(sev)))
    out.sort(key=lambda e: e[0])
    return [(t, text) for t, text, _ in out], [lv for _, _, lv in out]


def tlog_to_rrd(tlog_path: str | Path, rrd_path: str | Path, *, app_id: str = "dca-sitl",
                recording_name: str | None = None, sysid: int | None = None,
                f_max_N: float = DEFAULT_F_MAX_N) -> Flight:
    """Convert a ``.tlog`` into an ``.rrd`` for the viewer; returns the Flight read.

    The entity paths are :mod:`groundstation.rrd_layout`'s where the data exists: position,
    velocity, trajectories, vehicle pose (attitude held from the last
    ATTITUDE_QUATERNION at each position sample), attitude, position/velocity
    reference, their errors (paired as :func:`groundstation.report.tracking_errors`
    pairs a .tlog), rotor commands, events.
    """
    import rerun as rr

    from . import rrd
    from .flight import impact_time, tracking_errors
    from .rrd_layout import ROTOR_COMMAND, flight_blueprint

    flight = read_tlog(tlog_path, sysid=sysid, f_max_N=f_max_N)
    out = Path(rrd_path)
    rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4())
    # one blueprint, zoomed on the impact (the whole flight is known here; see rrd's
    # module docstring for why a file holds one)
    rec.save(str(out), default_blueprint=flight_blueprint(impact_time(flight)))
    try:
        rec.send_recording_name(recording_name or Path(tlog_path).name)
        w = rrd.Writer(rec, rrd.rotor_positions_B(None))
        w.static(source="tlog")
        f = flight
        w.position(f.t_truth, f.p_W, f.v_W)
        if len(f.t_att):
            w.attitude(f.t_att, f.q_WB)
            k = np.searchsorted(f.t_att, f.t_truth, side="right") - 1
            q_hold = np.where((k >= 0)[:, None], f.q_WB[np.maximum(k, 0)], np.nan)
            w.vehicle(f.t_truth, f.p_W, q_hold)
        else:
            w.vehicle(f.t_truth, f.p_W, np.tile([1.0, 0.0, 0.0, 0.0], (len(f.t_truth), 1)))
        if len(f.t_status):
            w.reference(f.t_status, f.p_ref_W, f.v_ref_W)
            t, e_p, e_v = tracking_errors(f)
            if len(t):
                w.errors(rrd.ns(t), e_p, e_v)
        if len(f.t_rotor):
            w.scalars(ROTOR_COMMAND, rrd.ns(f.t_rotor), f.u_rotor_N)
        if f.events:
            w.events(np.array([t for t, _ in f.events]), [x for _, x in f.events],
                     list(f.event_levels))
        w.finish()
        rec.flush()
    finally:
        rec.disconnect()
    return flight
