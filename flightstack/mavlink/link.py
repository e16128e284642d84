"""The vehicle's MAVLink ground-station interface, as PX4 SITL presents it.

:class:`GcsLinks` runs two UDP links, as PX4 SITL does: the *GCS* link
(local 127.0.0.1:18570+i, remote 14550) and the *API/offboard* link (local
14580+i, remote 14540+i). Each socket is bound to its local port; every
outgoing frame goes to the configured remote and, when someone else has
written to the socket, to the address that wrote last too (so a client that
sends first, from any port, is answered at once). One thread serves both
links with a ``select`` loop (bounded waits, :data:`MAX_WAIT_S`); ``start()``
and ``stop()`` (joins). Wire frames are made and parsed by
:class:`protocols.mavlink.Link` (MAVLink 2, common dialect): malformed bytes
are counted and skipped, never raised; an exception in a handler is caught,
logged and counted (``stats()["handler_errors"]``).

Identity: HEARTBEAT at 1 Hz on both links, MAV_TYPE_QUADROTOR,
MAV_AUTOPILOT_PX4, base_mode / custom_mode (PX4: ``main << 16 | sub << 24``) /
system_status from ``commander.snapshot()`` (base_mode always has
CUSTOM_MODE_ENABLED). AUTOPILOT_VERSION on REQUEST_MESSAGE(148) and
REQUEST_AUTOPILOT_CAPABILITIES: capabilities MISSION_FLOAT | PARAM_FLOAT |
MISSION_INT | COMMAND_INT | PARAM_ENCODE_BYTEWISE |
SET_POSITION_TARGET_LOCAL_NED | MAVLINK2; flight_sw_version is PX4 v1.15.0
(the release whose behaviour is followed; clients gate features on it),
middleware_sw_version this project's version. PROTOCOL_VERSION (300, not in
pymavlink's common dialect: encoded here with its CRC extra 217) on
REQUEST_MESSAGE(300) or MAV_CMD_REQUEST_PROTOCOL_VERSION.

Commands (COMMAND_LONG and COMMAND_INT; each answered by COMMAND_ACK with
the same ``command`` to the sender, on the link it came in on):

* target_system other than ours and 0, or target_component other than 1
  and 0: ignored, no ACK (PX4).
* COMPONENT_ARM_DISARM: param1 1/0, param2 21196 = force.
* NAV_TAKEOFF: param7 NaN -> ``commander.takeoff(None)`` (its own default,
  MIS_TAKEOFF_ALT; MAVSDK sends NaN). Otherwise param7 is an altitude AMSL
  (PX4 reads COMMAND_LONG positions as MAV_FRAME_GLOBAL) and the commander
  gets the height above its home, ``param7 - (home.alt_m + home_W.z)``;
  not above home -> DENIED.
* NAV_LAND, NAV_RETURN_TO_LAUNCH, MISSION_START (``commander.mission_start()``
  when it has one, else ``set_mode(AUTO, MISSION)``; param1/2, the item
  range, are ignored), DO_SET_MODE (param1 needs
  MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 main mode, param3 sub mode).
* DO_CHANGE_SPEED: param2 (m/s) for speed types 0 and 1 (air and ground
  are one for a multicopter) -> ``commander.change_speed``, -1 (no change)
  and -2 (back to the default) included; NaN or another value <= 0 DENIED;
  types 2/3 (climb/descent) UNSUPPORTED.
* DO_ORBIT: ``commander.orbit(center_W, radius, speed)`` with param1 the
  radius as sent (MAVLink sign: > 0 clockwise seen from above), param2 the
  tangential speed as sent; NaN stays NaN (the commander's "current orbit's
  value / default"); infinite or zero radius DENIED.
* DO_REPOSITION: ``commander.reposition(p_W, speed)``, param1 ground speed
  (NaN or <= 0 -> None, the cruise speed); param2 (mode flag) and param4
  (yaw) are not used (the commander API has no yaw).
* Unset coordinates (NaN in COMMAND_LONG; INT32_MAX, INT32_MIN (MAVSDK's int
  cast of NaN) or 0x7ff80000 in COMMAND_INT x/y) reach the commander as NaN
  in the ENU point: it keeps the current coordinate (or orbit centre), as
  PX4 does. Latitude without longitude (or the reverse) is DENIED.
* Infinite parameters (issue 15): MAVLink gives "unset / default" to NaN only
  (and to INT32_MAX in the INT forms). An action command with a ±inf float
  parameter (COMMAND_LONG param1..7, COMMAND_INT param1..4 and z) is DENIED
  with the parameter named in the STATUSTEXT, never read as "unset".
* Positions: COMMAND_LONG and COMMAND_INT in any GLOBAL frame carry lat/lon
  (deg, 1e7 deg) and an altitude **AMSL** in param7/z. That is what PX4 reads
  whatever the frame says, and what clients send: MAVSDK's ``do_orbit``
  sends MAV_FRAME_GLOBAL_RELATIVE_ALT with an AMSL altitude. COMMAND_INT in
  MAV_FRAME_LOCAL_NED / LOCAL_ENU carries metres (x, y scaled 1e4) in the
  local frame around ``home``; other frames are DENIED. The conversions are
  :mod:`protocols.frames`' (local <-> geodetic around ``home``, ENU <-> NED).
* REQUEST_MESSAGE (512): AUTOPILOT_VERSION, PROTOCOL_VERSION, HOME_POSITION,
  MESSAGE_INTERVAL (param2 = the message id), and any streamable message
  once; unknown id -> UNSUPPORTED; known but nothing to send yet (no home,
  no state sample) -> TEMPORARILY_REJECTED. GET_HOME_POSITION (410) too.
* SET_MESSAGE_INTERVAL (511): param1 message id, param2 interval in us (0 =
  this link's default, -1 = off; longer than 2^31 - 1 us (int32, what
  MESSAGE_INTERVAL can report) DENIED; faster than :data:`MAX_RATE_HZ` is
  clamped), per link; a message that cannot be streamed -> UNSUPPORTED.
  GET_MESSAGE_INTERVAL (510) answers MESSAGE_INTERVAL.
* Anything else: UNSUPPORTED.
* A result other than ACCEPTED / IN_PROGRESS with a reason sends the reason
  as STATUSTEXT (WARNING); a text the commander also queues within
  :data:`TEXT_DEDUP_S` is sent once.
* Duplicates (issue 15: an ACK must never claim what did not happen): the
  cached ACK of an *action* command (arm .. reposition) is replayed, without
  executing it again, only for a true retransmission of the last action
  command: the same sender, message (LONG / INT), command and raw params,
  within :data:`DUPLICATE_WINDOW_S` of its execution, which was ACCEPTED or
  IN_PROGRESS, and which nothing has superseded: no action command (from
  any sender, whatever its result) and no mission change (upload, clear,
  MISSION_SET_CURRENT) was handled since, and the vehicle's armed state and
  custom_mode are what the command left (a failsafe or the end of a phase
  supersedes it too). COMMAND_LONG says it is a retransmission by its
  ``confirmation`` (0 = the first transmission, as MAVLink defines it), so it
  must be higher than the last one seen for that command; COMMAND_INT has no
  such field, and an identical one with nothing in between would leave the
  vehicle where re-executing it would. Everything else is executed, as PX4
  executes every new command (the commander's requests are idempotent:
  "already in ..."). Refusals are re-evaluated, so a retry after fixing the
  cause works.

Parameters (:class:`flightstack.param_store.ParamStore`): PARAM_REQUEST_LIST
streams every PARAM_VALUE, paced at :data:`PARAM_RATE_HZ` (restarted by a
new request); PARAM_REQUEST_READ by name (index -1) or index; PARAM_SET is
answered with PARAM_VALUE on both links, as PX4 announces changes: the new
value, or when refused the old value followed by a STATUSTEXT with the
reason (a client waiting for its value times out and retries: MAVSDK's
``set_param_*`` ends in TIMEOUT after its 5 retries, the reason in its log). An
unknown name gets a STATUSTEXT and no PARAM_VALUE (the client times out).
After an accepted set, ``on_params(params.current())`` (a constructor
argument) lets the owner hand the new values on, e.g. to
``commander.set_params``; ``ParamStore.version`` can be polled instead.

Offboard: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED ->
``commander.offboard_setpoint(t, p_W, v_W, yaw)`` with ENU values (None for
the parts the type_mask ignores; yaw ENU, from east towards north); other
frames, or no state sample yet, are counted and dropped. ``t`` is the
commander's time base: ``snapshot().t`` (its last update, the simulator's
sample time) when set, else the latest state sample's ``t``. A HEARTBEAT
from a ground station (MAV_TYPE_GCS) calls ``commander.gcs_heartbeat(t)``
when the commander has it (COM_DL_LOSS_T), with the same ``t``.

Telemetry (wall clock): per-link rates, PX4's GCS-mode defaults on the GCS
link and its onboard-mode defaults on the API link (:data:`GCS_RATES_HZ`,
:data:`ONBOARD_RATES_HZ`), changed by SET_MESSAGE_INTERVAL. From the state
sample ``telemetry_source()`` returns (``t`` s, ``p_W`` ENU m, ``q_WB``,
``v_W`` ENU m/s, ``omega_B`` FLU rad/s; None until there is one; called
from this thread, so it must be cheap and thread-safe): ATTITUDE,
ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, GPS_RAW_INT
(3D fix, HDOP 0.8, VDOP 1.2, 12 satellites), VFR_HUD, ODOMETRY (pose
LOCAL_NED, twist BODY_FRD, :func:`protocols.mavlink.odometry`). Position
messages are sent only when there is a sample. ``time_boot_ms`` is the
sample's ``t``. SYS_STATUS: gyro, accel, mag, absolute pressure, GPS, AHRS,
control and motor bits and battery, present and enabled; healthy while a
new sample arrived within :data:`STATE_FRESH_S`; PREARM_CHECK (268435456)
healthy when the snapshot's ``armable`` (or ``prearm_ok``) is true or,
without such an attribute, while the state is fresh and the vehicle not in
failsafe (CRITICAL). ``load`` is this process's CPU share (per mille of one
core); ``errors_comm`` the frames rejected on both links. EXTENDED_SYS_STATE
(VTOL state MC, the commander's landed state), BATTERY_STATUS (a constant 4S
LiPo at 15.6 V, 80 %), HOME_POSITION (from ``snapshot.home_W``: streamed at
0.5 Hz, on request, at start once home is known and after every arming),
STATUSTEXT (``commander.pop_texts()``: ``(severity, text)`` pairs or objects
with ``.severity`` / ``.text``, polled every :data:`TEXT_POLL_S`; texts over
50 bytes are sent in chunks with an id, MAVLink 2).

Missions (MAVLink mission microservice, mission_type MISSION; FENCE and RALLY
are answered MISSION_ACK MAV_MISSION_UNSUPPORTED). Upload: MISSION_COUNT ->
MISSION_REQUEST_INT seq by seq (re-sent after :data:`MISSION_ITEM_TIMEOUT_S`,
:data:`MISSION_RETRIES` times, then MISSION_ACK OPERATION_CANCELLED) ->
MISSION_ITEM_INT (or the legacy float MISSION_ITEM) -> MISSION_ACK ACCEPTED once
the last one is in; a new MISSION_COUNT restarts. Download: MISSION_REQUEST_LIST
-> MISSION_COUNT, then MISSION_ITEM_INT / MISSION_ITEM for each MISSION_REQUEST_INT
/ MISSION_REQUEST (the items exactly as uploaded). MISSION_CLEAR_ALL -> ACK;
MISSION_SET_CURRENT -> ``commander.set_mission_current(seq)`` and MISSION_CURRENT.
Every item is checked as it comes in; a refusal ends the upload with the fitting
MISSION_ACK and leaves the stored mission unchanged: count over
:data:`MISSION_MAX_ITEMS` NO_SPACE (count 0 clears); a seq other than the
expected one INVALID_SEQUENCE (and the expected one is requested again; the
upload goes on); a command other than NAV_WAYPOINT (param1 hold s >= 0),
NAV_LOITER_TURNS (param1 turns > 0, param3 radius, |r| in [1 m, MC_ORBIT_RAD_MAX],
> 0 clockwise), NAV_LOITER_TIME (param1 s >= 0), NAV_DELAY (param1 s >= 0, hover
where it is; MAVSDK's Mission plugin sends it), NAV_RETURN_TO_LAUNCH, NAV_LAND,
NAV_TAKEOFF and DO_CHANGE_SPEED (param1 0/1, param2 in (0, MPC_XY_VEL_MAX] or
-1/-2) UNSUPPORTED; a frame other than GLOBAL(_INT) (altitude AMSL),
GLOBAL_RELATIVE_ALT(_INT) (above home) and, for DO_CHANGE_SPEED, NAV_DELAY and RTL,
MISSION
UNSUPPORTED_FRAME; NaN or out-of-range params INVALID_PARAMn (latitude
INVALID_PARAM5_X, longitude INVALID_PARAM6_Y, altitude NaN, below home or more
than :data:`MISSION_ALT_MAX_M` above it INVALID_PARAM7), a point more than
:data:`MISSION_DIST_MAX_M` from home INVALID. Latitude and longitude both 0 (or
both NaN / INT32_MAX) mean "the current position" (NaN in the ENU point); one
set and the other unset is INVALID_PARAM5_X / 6_Y (the unset one). A ±inf in
any field (param1..4 INVALID_PARAMn, the legacy MISSION_ITEM's float x / y
INVALID_PARAM5_X / 6_Y, z INVALID_PARAM7) is refused in every item: inf is not
"unset" (issue 15). The legacy float latitude / longitude is range-checked as
sent, before it is scaled to 1e7 deg (a clamp to INT32_MAX would read as unset). The
accepted items go to ``commander.set_mission`` as
:class:`flightstack.commander.MissionItem` (ENU points around ``home``, via
:mod:`protocols.frames`); a refusal there is MISSION_ACK ERROR. The mission stored
already, uploaded again, is ACCEPTED without reaching the commander (a mission being
flown goes on: PX4 re-plans only a changed mission). Progress
(``commander.mission_progress()``, when it has one): MISSION_CURRENT streamed
(1 Hz on both links, and at once when the item changes) and MISSION_ITEM_REACHED
once per reached item, on both links.

Signing (issue 8; ``signing_key``, :mod:`protocols.signing`): off by
default. When on, every frame sent on both links is signed (link id 0 on the
GCS link, 1 on the API link; the timestamp follows the wall clock, see
:mod:`protocols.signing`), and every frame received is verified before it is
dispatched (one verifier for both links, so a frame captured on one link and
replayed on the other is a replay too). Accepted unsigned
(:data:`UNSIGNED_OK`, a default-deny allow-list): HEARTBEAT and RADIO_STATUS
(as the MAVLink spec suggests: a client can find the vehicle and see that it
signs), and reads that change nothing on the vehicle: PARAM_REQUEST_LIST,
PARAM_REQUEST_READ, MISSION_REQUEST_LIST, MISSION_REQUEST_INT,
MISSION_REQUEST, TIMESYNC, PING. Signing gives authenticity, not
secrecy (the telemetry goes out in clear), so these reads leak little that is
not streamed anyway. Everything else needs a valid signature: COMMAND_LONG and
COMMAND_INT (all commands, the read-only ones too: SET_MESSAGE_INTERVAL
changes the link), PARAM_SET, MISSION_COUNT / ITEM / ITEM_INT / CLEAR_ALL /
SET_CURRENT / ACK, SET_POSITION_TARGET_* and every other setpoint, SET_MODE,
and any id not listed. Rejected frames are dropped without an answer and
counted per reason in ``stats()["signing"]``. An unsigned HEARTBEAT does not
count as the ground station's (``commander.gcs_heartbeat``, the data-link-loss
failsafe), else anyone could hold the failsafe off. A datagram refreshes the
link's ``peer`` only when a frame of it was accepted; a signed one also
refreshes ``signed_peer``, which keeps getting the link's frames even when an
unsigned client writes to the port later.

The commander is called from this thread only (its methods are expected to
return promptly). Nothing here converts a frame inline: world/body vectors
and quaternions go through :mod:`protocols.frames`.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocols import frames, px4, signing
from protocols import mavlink as mav
from protocols.frames import PX4_HOME, Home
from protocols.ports import ports

from ..commander import MissionItem
from ..param_store import ParamStore

M = mav.mavlink
log = logging.getLogger("flightstack.gcs")

COMPONENT_ID = M.MAV_COMP_ID_AUTOPILOT1  # 1

MAX_WAIT_S = 0.05  # select timeout bound: stop() and text polling latency
TEXT_POLL_S = 0.05
TEXT_DEDUP_S = 1.0
SNAPSHOT_MAX_AGE_S = 0.02  # commander.snapshot() is fetched at most this often (and after commands)
STATE_FRESH_S = 1.0
DUPLICATE_WINDOW_S = 1.0
PARAM_RATE_HZ = 500.0  # PARAM_VALUE stream pace of PARAM_REQUEST_LIST
MAX_RATE_HZ = 500.0  # SET_MESSAGE_INTERVAL clamp
INTERVAL_MAX_US = 2**31 - 1  # MESSAGE_INTERVAL.interval_us is an int32: longer is DENIED
RX_BURST = 64  # datagrams read per socket per loop turn at most

#: with signing on, the messages accepted unsigned (see the module doc)
UNSIGNED_OK = frozenset((
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_RADIO_STATUS,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, M.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_TIMESYNC, M.MAVLINK_MSG_ID_PING,
))
SIGNING_LINK_IDS = {"gcs": 0, "api": 1}

FORCE_ARM_MAGIC = 21196

MISSION_MAX_ITEMS = 500
MISSION_ITEM_TIMEOUT_S = 1.5  # upload: re-request an item after this ...
MISSION_RETRIES = 5  # ... this many times, then cancel
MISSION_ALT_MAX_M = 1000.0  # above home
MISSION_DIST_MAX_M = 10000.0  # from home, horizontally

# MAV_RESULT
ACCEPTED = M.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = M.MAV_RESULT_DENIED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FAILED = M.MAV_RESULT_FAILED
IN_PROGRESS = M.MAV_RESULT_IN_PROGRESS

# --- messages and rates -------------------------------------------------------------------

HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = M.MAVLINK_MSG_ID_SYS_STATUS
GPS_RAW_INT = M.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
ATTITUDE_QUATERNION = M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
LOCAL_POSITION_NED = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
VFR_HUD = M.MAVLINK_MSG_ID_VFR_HUD
BATTERY_STATUS = M.MAVLINK_MSG_ID_BATTERY_STATUS
AUTOPILOT_VERSION = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
HOME_POSITION = M.MAVLINK_MSG_ID_HOME_POSITION
MESSAGE_INTERVAL = M.MAVLINK_MSG_ID_MESSAGE_INTERVAL
EXTENDED_SYS_STATE = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ODOMETRY = M.MAVLINK_MSG_ID_ODOMETRY
POSITION_TARGET_LOCAL_NED = M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
ACTUATOR_OUTPUT_STATUS = M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
MISSION_CURRENT = M.MAVLINK_MSG_ID_MISSION_CURRENT
PROTOCOL_VERSION = 300

#: PX4 "normal" (GCS) mode stream rates, Hz.
GCS_RATES_HZ = {
    HEARTBEAT: 1.0,
    ATTITUDE: 15.0,
    ATTITUDE_QUATERNION: 10.0,
    GLOBAL_POSITION_INT: 5.0,
    LOCAL_POSITION_NED: 1.0,
    GPS_RAW_INT: 5.0,
    SYS_STATUS: 1.0,
    EXTENDED_SYS_STATE: 1.0,
    HOME_POSITION: 0.5,
    MISSION_CURRENT: 1.0,
    VFR_HUD: 4.0,
    BATTERY_STATUS: 0.5,
    POSITION_TARGET_LOCAL_NED: 1.5,
    ACTUATOR_OUTPUT_STATUS: 2.0,
}

#: PX4 "onboard" (API / offboard) mode stream rates, Hz.
ONBOARD_RATES_HZ = {
    HEARTBEAT: 1.0,
    ATTITUDE: 100.0,
    ATTITUDE_QUATERNION: 50.0,
    GLOBAL_POSITION_INT: 50.0,
    LOCAL_POSITION_NED: 30.0,
    ODOMETRY: 30.0,
    GPS_RAW_INT: 5.0,
    SYS_STATUS: 5.0,
    EXTENDED_SYS_STATE: 5.0,
    HOME_POSITION: 0.5,
    MISSION_CURRENT: 1.0,
    VFR_HUD: 10.0,
    BATTERY_STATUS: 0.5,
    POSITION_TARGET_LOCAL_NED: 10.0,
    ACTUATOR_OUTPUT_STATUS: 10.0,
}

CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


def sw_version(major: int, minor: int, patch: int, kind: int = 255) -> int:
    """MAVLink/PX4 version word: major.minor.patch, type (255 = FIRMWARE_VERSION_TYPE_OFFICIAL)."""
    return (major << 24) | (minor << 16) | (patch << 8) | kind


FLIGHT_SW_VERSION = sw_version(1, 15, 0)  # the PX4 release whose behaviour is followed
MIDDLEWARE_SW_VERSION = sw_version(0, 1, 0)  # this project (pyproject version)
CUSTOM_VERSION = list(b"dcasitl\0")
VENDOR_ID = 0  # SITL: no hardware vendor/product (as PX4 SITL)
PRODUCT_ID = 0
UID_BASE = int.from_bytes(b"DCASITL\0", "big")

SENSOR_BITS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_AHRS
)
CONTROL_BITS = (
    M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
)
PREARM_BIT = M.MAV_SYS_STATUS_PREARM_CHECK  # 268435456

# A plausible constant battery: 4S LiPo at 3.9 V per cell, 80 % left.
BATTERY_CELLS_MV = [3900] * 4
BATTERY_REMAINING_PCT = 80
BATTERY_CURRENT_CA_ARMED = 1200  # 12 A, an X650-class hover
BATTERY_CURRENT_CA_IDLE = 50

GPS_EPH = 80  # HDOP 0.8 (x100)
GPS_EPV = 120
GPS_SATELLITES = 12
GPS_H_ACC_MM = 500
GPS_V_ACC_MM = 800
GPS_VEL_ACC_MM_S = 200

_I16 = 32767
#: MISSION_ACK for an invalid param1..4 of a mission item
_INVALID_PARAM_N = (M.MAV_MISSION_INVALID_PARAM1, M.MAV_MISSION_INVALID_PARAM2,
                    M.MAV_MISSION_INVALID_PARAM3, M.MAV_MISSION_INVALID_PARAM4)
#: names of _Cmd.p, for the reasons (COMMAND_INT x / y are int32: never infinite)
_LONG_PARAM_NAMES = tuple(f"param{k}" for k in range(1, 8))
_INT_PARAM_NAMES = ("param1", "param2", "param3", "param4", "x", "y", "z")
_I32_UNSET = (2**31 - 1, -(2**31), 0x7FF80000)  # INT32_MAX, INT32_MIN (NaN cast), NaN bits
_GLOBAL_FRAMES = {
    M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
_LOCAL_FRAMES = {M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_ENU}

# SET_POSITION_TARGET type_mask bits
_IGNORE_POS = 1 | 2 | 4
_IGNORE_VEL = 8 | 16 | 32
_IGNORE_YAW = 1024


class _ProtocolVersionMessage(M.MAVLink_message):
    """PROTOCOL_VERSION (300): in MAVLink's common.xml, not in pymavlink 2.4.50's dialect."""

    id = PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")

    def __init__(self, version=200, min_version=100, max_version=200,
                 spec_version_hash=b"\0" * 8, library_version_hash=b"\0" * 8):
        M.MAVLink_message.__init__(self, PROTOCOL_VERSION, self.msgname)
        self._fieldnames = ["version", "min_version", "max_version", "spec_version_hash",
                            "library_version_hash"]
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = spec_version_hash
        self.library_version_hash = library_version_hash

    def pack(self, mav_obj, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version,
                                     self.spec_version_hash, self.library_version_hash)
        return self._pack(mav_obj, self.crc_extra, payload, force_mavlink1=force_mavlink1)


# --- helpers ------------------------------------------------------------------------------


def _result(r) -> tuple[int, str]:
    """A commander CommandResult (result, text), a bare int, or None -> (result, text)."""
    if r is None:
        return ACCEPTED, ""
    if isinstance(r, int):
        return int(r), ""
    return int(r.result), str(getattr(r, "text", "") or "")


def _i16(x: float) -> int:
    return int(min(_I16, max(-_I16, round(x))))


def _i32(x: float) -> int:
    return int(min(2**31 - 1, max(-(2**31), round(x))))


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _infinite_param(cmd: _Cmd) -> str | None:
    """The name of the first ±inf parameter of ``cmd``, or None. NaN means "unset" in
    MAVLink (as INT32_MAX does in COMMAND_INT x / y); inf means nothing, so it is refused,
    never read as unset."""
    names = _INT_PARAM_NAMES if cmd.msg_id == M.MAVLINK_MSG_ID_COMMAND_INT else _LONG_PARAM_NAMES
    for name, v in zip(names, cmd.p, strict=True):
        if math.isinf(v):
            return name
    return None


def _euler_ned_frd(q) -> tuple[float, float, float]:
    """Roll, pitch, yaw (ZYX, rad) of a unit quaternion q_NED_FRD [w, x, y, z]."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _yaw_ned_to_enu(heading: float) -> float:
    """NED heading (from north towards east) -> ENU yaw (from east towards north)."""
    q_ned = [math.cos(heading / 2.0), 0.0, 0.0, math.sin(heading / 2.0)]
    q = frames.quat_ned_frd_to_enu_flu(q_ned)
    return math.atan2(2.0 * q[0] * q[3], 1.0 - 2.0 * q[3] * q[3])


def _text_chunks(text: str, msg_id: int) -> list[tuple[bytes, int, int]]:
    """(text bytes, id, chunk_seq) of a STATUSTEXT; texts over 50 bytes in chunks."""
    raw = text.encode("ascii", errors="replace")
    if len(raw) <= 50:
        return [(raw, 0, 0)]
    chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)]
    if len(chunks[-1]) == 50:
        chunks.append(b"")  # a terminating (empty) chunk: the last one must be < 50
    return [(c, msg_id, k) for k, c in enumerate(chunks)]


@dataclass
class _Wire:
    """One state sample in wire frames (computed once, shared by all messages)."""

    t: float
    boot_ms: int
    time_usec: int
    p_ned: list
    v_ned: list
    q_ned: list
    w_frd: list
    rpy: tuple
    lat: float
    lon: float
    alt: float  # AMSL
    z_W: float
    heading_rad: float  # 0..2pi
    ground_speed: float
    climb: float
    state: Any


@dataclass
class _Cmd:
    command: int
    p: list  # param1..7 as floats (COMMAND_INT: x/y scaled to deg or m, NaN = unset)
    frame: int | None  # None for COMMAND_LONG (PX4 reads it as MAV_FRAME_GLOBAL)
    src: tuple[int, int]
    raw: bytes  # params as bytes, for the duplicate check
    msg_id: int = M.MAVLINK_MSG_ID_COMMAND_LONG  # COMMAND_LONG or COMMAND_INT
    confirmation: int | None = None  # COMMAND_LONG's (0: first transmission); INT: None


@dataclass
class _Executed:
    """The last action command handled, for the duplicate check (see the module doc)."""

    src: tuple[int, int]
    msg_id: int
    command: int
    raw: bytes
    confirmation: int | None  # the highest seen of this command (COMMAND_LONG), else None
    t: float  # monotonic time of the execution
    result: int  # ACCEPTED or IN_PROGRESS (a refusal is not cached)
    vehicle: tuple  # (armed, custom_mode) as the command left them


@dataclass(frozen=True)
class _WireItem:
    """A mission item as it came in (MISSION_ITEM_INT fields; legacy x/y as 1e7 ints)."""

    seq: int
    frame: int
    command: int
    autocontinue: int
    params: tuple  # param1..4
    x: int
    y: int
    z: float
    xy_deg: tuple | None = None  # the legacy MISSION_ITEM's x, y as sent (float deg), else None


def _wire_key(w: _WireItem) -> tuple:
    """An uploaded item as compared for "the same mission": its wire fields, the floats as
    their bytes (NaN equals NaN); a legacy item equals the MISSION_ITEM_INT it scales to."""
    return (w.seq, w.frame, w.command, w.autocontinue, w.x, w.y,
            struct.pack("<5d", *w.params, w.z))


@dataclass
class _Upload:
    link: LinkState
    partner: tuple[int, int]
    count: int
    items: list = field(default_factory=list)
    last_tx: float = 0.0
    retries: int = 0


_NAV_POINT_CMDS = {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TURNS, M.MAV_CMD_NAV_LOITER_TIME,
                   M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF}
_MISSION_CMDS = _NAV_POINT_CMDS | {M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_CHANGE_SPEED,
                                   M.MAV_CMD_NAV_DELAY}
_NO_POINT_CMDS = {M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_NAV_DELAY}
_AMSL_FRAMES = {M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT}
_REL_FRAMES = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}


@dataclass
class LinkState:
    name: str
    local_port: int
    remote: tuple[str, int]
    defaults_hz: dict
    sock: socket.socket | None = None
    framer: mav.Link | None = None
    peer: tuple[str, int] | None = None
    signed_peer: tuple[str, int] | None = None  # the last address that sent a signed frame
    intervals: dict = field(default_factory=dict)  # msg id -> seconds
    next_due: dict = field(default_factory=dict)
    param_queue: deque = field(default_factory=deque)
    param_next_t: float = 0.0
    last_heartbeat_rx: float | None = None  # monotonic time of the last GCS heartbeat
    rx_messages: int = 0
    tx_messages: int = 0
    tx_errors: int = 0

    def destinations(self) -> list[tuple[str, int]]:
        out = [self.remote]
        for p in (self.signed_peer, self.peer):
            if p is not None and p not in out:
                out.append(p)
        return out


# --- the links ----------------------------------------------------------------------------


class GcsLinks:
    """PX4-style GCS and API MAVLink links of one vehicle (see the module doc)."""

    def __init__(
        self,
        sysid: int,
        commander,
        params: ParamStore,
        telemetry_source,
        *,
        gcs_remote: tuple[str, int] = ("127.0.0.1", ports(0).gcs_remote),
        gcs_local_port: int = ports(0).gcs_local,
        api_remote: tuple[str, int] = ("127.0.0.1", ports(0).api_remote),
        api_local_port: int = ports(0).api_local,
        home: Home = PX4_HOME,
        bind_host: str = "127.0.0.1",
        on_params=None,
        signing_key: signing.SigningKey | None = None,
    ):
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid must be 1..255, got {sysid}")
        self.sysid = sysid
        self.commander = commander
        self.params = params
        self.telemetry_source = telemetry_source
        self.home = home
        self.bind_host = bind_host
        self._signing_key = signing_key
        self.verifier: signing.Verifier | None = None
        if signing_key is not None:
            self._signing_clock = signing.SigningClock()
            self.verifier = signing.Verifier(signing_key, UNSIGNED_OK, self._signing_clock)
        #: called (link thread) with ``params.current()`` after each accepted PARAM_SET,
        #: e.g. ``lambda p: commander.set_params(p.commander)``
        self.on_params = on_params
        self.links = {
            "gcs": LinkState("gcs", gcs_local_port, tuple(gcs_remote), GCS_RATES_HZ),
            "api": LinkState("api", api_local_port, tuple(api_remote), ONBOARD_RATES_HZ),
        }
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._streamers = {
            HEARTBEAT: self._heartbeat,
            SYS_STATUS: self._sys_status,
            GPS_RAW_INT: self._gps_raw_int,
            ATTITUDE: self._attitude,
            ATTITUDE_QUATERNION: self._attitude_quaternion,
            LOCAL_POSITION_NED: self._local_position_ned,
            GLOBAL_POSITION_INT: self._global_position_int,
            VFR_HUD: self._vfr_hud,
            BATTERY_STATUS: self._battery_status,
            HOME_POSITION: self._home_position,
            EXTENDED_SYS_STATE: self._extended_sys_state,
            ODOMETRY: self._odometry,
            POSITION_TARGET_LOCAL_NED: self._position_target_local_ned,
            ACTUATOR_OUTPUT_STATUS: self._actuator_output_status,
            MISSION_CURRENT: self._mission_current,
        }
        self._commands = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self._cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_MISSION_START: self._cmd_mission_start,
            M.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            M.MAV_CMD_DO_ORBIT: self._cmd_orbit,
            M.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            M.MAV_CMD_REQUEST_PROTOCOL_VERSION: self._cmd_protocol_version,
            M.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
        }
        self._action_commands = {
            M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_MISSION_START,
            M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_ORBIT, M.MAV_CMD_DO_REPOSITION,
        }
        self._mission_handlers = {
            M.MAVLINK_MSG_ID_MISSION_COUNT: self._on_mission_count,
            M.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._on_mission_item,
            M.MAVLINK_MSG_ID_MISSION_ITEM: self._on_mission_item,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._on_mission_request,
            M.MAVLINK_MSG_ID_MISSION_REQUEST: self._on_mission_request,
            M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
            M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: self._on_mission_set_current,
            M.MAVLINK_MSG_ID_MISSION_ACK: lambda link, msg: None,  # end of a download
        }
        self._last_action: _Executed | None = None  # duplicate check (see the module doc)
        self._texts_sent: dict[str, float] = {}
        self._text_id = 0
        self._snap = None
        self._snap_t = -1.0
        self._armed_prev: bool | None = None
        self._home_announced = False
        self._wire: _Wire | None = None
        self._state_key = None
        self._state_rx_t = -math.inf
        self._next_text_poll = 0.0
        self._cpu = (time.process_time(), time.monotonic(), 0)
        self._mission: list[_WireItem] = []  # the stored mission, as uploaded
        self._upload: _Upload | None = None
        self._progress_key = None  # (run, current) last announced
        self._reached_sent = (None, 0)  # (run, items announced)
        self.counters = {
            "handler_errors": 0,
            "commands": 0,
            "commands_ignored": 0,
            "commands_duplicate": 0,
            "acks": 0,
            "params_sent": 0,
            "statustexts": 0,
            "setpoints": 0,
            "setpoints_dropped": 0,
            "unhandled_messages": 0,
            "mission_retries": 0,
        }

    # --- life cycle -----------------------------------------------------------------------

    def start(self) -> GcsLinks:
        if self._thread is not None:
            raise RuntimeError("GcsLinks already started")
        try:
            for link in self.links.values():
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                try:
                    s.bind((self.bind_host, link.local_port))
                except OSError:
                    s.close()
                    raise
                s.setblocking(False)
                link.sock = s
                link.local_port = s.getsockname()[1]
                signer = None
                if self._signing_key is not None:
                    signer = signing.Signer(self._signing_key, SIGNING_LINK_IDS[link.name],
                                            self._signing_clock)
                link.framer = mav.Link(self.sysid, COMPONENT_ID, signer=signer,
                                       verifier=self.verifier)
                now = time.monotonic()
                link.intervals = {k: 1.0 / hz for k, hz in link.defaults_hz.items()}
                link.next_due = {k: now for k in link.intervals}
        except OSError:
            self._close()
            raise
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"gcs-links-{self.sysid}",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout)
            if t.is_alive():
                log.warning("GCS link thread did not stop within %.1f s", timeout)
        self._thread = None
        self._close()

    def _close(self) -> None:
        for link in self.links.values():
            if link.sock is not None:
                try:
                    link.sock.close()
                except OSError:
                    pass
                link.sock = None

    def __enter__(self) -> GcsLinks:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def gcs_port(self) -> int:
        return self.links["gcs"].local_port

    @property
    def api_port(self) -> int:
        return self.links["api"].local_port

    def gcs_heartbeat_age_s(self) -> float | None:
        """Seconds since the last HEARTBEAT from a ground station/API on any link (None: never)."""
        ts = [lk.last_heartbeat_rx for lk in self.links.values() if lk.last_heartbeat_rx]
        return None if not ts else time.monotonic() - max(ts)

    def stats(self) -> dict:
        out = dict(self.counters)
        for name, lk in self.links.items():
            fr = lk.framer
            out[name] = {
                "rx_messages": lk.rx_messages,
                "tx_messages": lk.tx_messages,
                "tx_errors": lk.tx_errors,
                "bad_bytes": fr.bad_bytes if fr else 0,
                "bad_frames": fr.bad_frames if fr else 0,
                "peer": lk.peer,
                "intervals_s": dict(lk.intervals),
            }
        out["signing"] = self.signing_stats()
        return out

    def signing_stats(self) -> dict:
        """Signing counters (no key material): ``enabled`` and, when on, frames accepted /
        rejected per reason on both links and frames signed per link."""
        if self.verifier is None:
            return {"enabled": False}
        out = {"enabled": True, **self.verifier.counters}
        out["signed_sent"] = {name: (lk.framer.signer.signed if lk.framer else 0)
                              for name, lk in self.links.items()}
        return out

    # --- the loop -------------------------------------------------------------------------

    def _run(self) -> None:
        links = [lk for lk in self.links.values() if lk.sock is not None]
        by_sock = {lk.sock: lk for lk in links}
        while not self._stop.is_set():
            now = time.monotonic()
            wait = max(0.0, min(self._next_deadline(now) - now, MAX_WAIT_S))
            try:
                readable, _, _ = select.select(list(by_sock), [], [], wait)
            except (OSError, ValueError):
                if self._stop.is_set():
                    break
                time.sleep(0.01)
                continue
            for s in readable:
                self._receive(by_sock[s])
            try:
                self._tick(time.monotonic())
            except Exception:  # noqa: BLE001 - never let the loop die
                self.counters["handler_errors"] += 1
                log.exception("GCS link tick failed")

    def _next_deadline(self, now: float) -> float:
        t = now + MAX_WAIT_S
        for lk in self.links.values():
            if lk.next_due:
                t = min(t, min(lk.next_due.values()))
            if lk.param_queue:
                t = min(t, lk.param_next_t)
        return t

    def _receive(self, link: LinkState) -> None:
        for _ in range(RX_BURST):
            try:
                data, addr = link.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                return
            if not data:
                continue
            if self.verifier is None:
                link.peer = addr[:2]
                msgs = link.framer.feed(data)
            else:
                msgs = link.framer.feed(data)
                if msgs:
                    link.peer = addr[:2]
                    if any(m.get_signed() for m in msgs):
                        link.signed_peer = addr[:2]
            for msg in msgs:
                link.rx_messages += 1
                try:
                    self._dispatch(link, msg)
                except Exception:  # noqa: BLE001 - a bad message must not stop the link
                    self.counters["handler_errors"] += 1
                    log.exception("error handling %s on the %s link", msg.get_type(), link.name)

    def _tick(self, now: float) -> None:
        for link in self.links.values():
            if link.sock is None:
                continue
            for msg_id, due in list(link.next_due.items()):
                if due > now:
                    continue
                interval = link.intervals.get(msg_id)
                if interval is None:
                    link.next_due.pop(msg_id, None)
                    continue
                nxt = due + interval
                link.next_due[msg_id] = nxt if nxt > now else now + interval
                self._send_stream(link, msg_id)
            if link.param_queue and now >= link.param_next_t:
                self._pump_params(link, now)
        snap = self._snapshot()
        armed = bool(getattr(snap, "armed", False))
        if armed and self._armed_prev is False:
            self._announce_home()
        self._armed_prev = armed
        if not self._home_announced and getattr(snap, "home_W", None) is not None:
            self._announce_home()
        if now >= self._next_text_poll:
            self._next_text_poll = now + TEXT_POLL_S
            self._poll_texts(now)
            self._poll_mission()
        up = self._upload
        if up is not None and now - up.last_tx > MISSION_ITEM_TIMEOUT_S:
            if up.retries >= MISSION_RETRIES:
                self._upload = None
                self._mission_ack(up.link, up.partner, M.MAV_MISSION_OPERATION_CANCELLED)
                self.statustext(f"Mission upload timed out waiting for item {len(up.items)}",
                                M.MAV_SEVERITY_WARNING)
            else:
                up.retries += 1
                self.counters["mission_retries"] += 1
                self._request_item(up, now)

    def _announce_home(self) -> None:
        if self._home_W() is None:
            return
        self._home_announced = True
        self._send_all(self._home_position)

    def _send_stream(self, link: LinkState, msg_id: int) -> bool:
        try:
            msg = self._streamers[msg_id]()
        except Exception:  # noqa: BLE001
            self.counters["handler_errors"] += 1
            log.exception("building stream message %d failed", msg_id)
            return False
        if msg is None:
            return False
        self._send(link, msg)
        return True

    def _send(self, link: LinkState, msg) -> None:
        if link.sock is None:
            return
        try:
            buf = link.framer.encode(msg)
        except ValueError:
            self.counters["handler_errors"] += 1
            log.exception("cannot encode %s", msg.get_type())
            return
        for addr in link.destinations():
            try:
                link.sock.sendto(buf, addr)
                link.tx_messages += 1
            except OSError:
                link.tx_errors += 1

    def _send_all(self, make) -> None:
        for link in self.links.values():
            msg = make()
            if msg is not None:
                self._send(link, msg)

    # --- state ----------------------------------------------------------------------------

    def _snapshot(self, fresh: bool = False):
        now = time.monotonic()
        if fresh or self._snap is None or now - self._snap_t > SNAPSHOT_MAX_AGE_S:
            try:
                self._snap = self.commander.snapshot()
            except Exception:  # noqa: BLE001
                self.counters["handler_errors"] += 1
                log.exception("commander.snapshot() failed")
                self._snap = None
                return None
            self._snap_t = now
        return self._snap

    def _wire_state(self) -> _Wire | None:
        try:
            s = self.telemetry_source()
        except Exception:  # noqa: BLE001
            self.counters["handler_errors"] += 1
            log.exception("telemetry_source() failed")
            return None
        if s is None:
            return None
        key = float(s.t)  # a new sample is a new time
        if key == self._state_key and self._wire is not None:
            return self._wire
        self._state_key = key
        self._state_rx_t = time.monotonic()
        p_ned = frames.enu_to_ned(s.p_W).tolist()
        v_ned = frames.enu_to_ned(s.v_W).tolist()
        q = frames.quat_enu_flu_to_ned_frd(s.q_WB)
        q = (q / math.sqrt(float(q @ q))).tolist()
        w_frd = frames.flu_to_frd(s.omega_B).tolist()
        rpy = _euler_ned_frd(q)
        lat, lon, alt = frames.local_to_geodetic(s.p_W, self.home)
        t = float(s.t)
        self._wire = _Wire(
            t=t,
            boot_ms=int(t * 1000.0) & 0xFFFFFFFF,
            time_usec=max(0, int(t * 1e6)),
            p_ned=p_ned, v_ned=v_ned, q_ned=q, w_frd=w_frd, rpy=rpy,
            lat=lat, lon=lon, alt=alt, z_W=-p_ned[2],
            heading_rad=rpy[2] % (2.0 * math.pi),
            ground_speed=math.hypot(v_ned[0], v_ned[1]),
            climb=-v_ned[2],
            state=s,
        )
        return self._wire

    def _vehicle_time(self) -> float | None:
        """The commander's time base: its last update time, else the latest sample's."""
        t = getattr(self._snapshot(fresh=True), "t", None)
        if t is not None:
            return float(t)
        w = self._wire_state()
        return None if w is None else w.t

    def _state_fresh(self) -> bool:
        return self._wire_state() is not None and (
            time.monotonic() - self._state_rx_t < STATE_FRESH_S)

    def _home_W(self):
        snap = self._snapshot()
        h = getattr(snap, "home_W", None)
        return None if h is None else [float(x) for x in h]

    def _home_amsl(self) -> float:
        h = self._home_W()
        return self.home.alt_m + (h[2] if h is not None else 0.0)

    # --- stream messages ------------------------------------------------------------------

    def _heartbeat(self):
        snap = self._snapshot()
        base = int(getattr(snap, "base_mode", 0)) | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if getattr(snap, "armed", False):
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base & 0xFF,
            int(getattr(snap, "custom_mode", 0)) & 0xFFFFFFFF,
            int(getattr(snap, "system_status", M.MAV_STATE_STANDBY)), 3)

    def _armable(self, snap) -> bool:
        for name in ("armable", "prearm_ok"):
            v = getattr(snap, name, None)
            if v is not None:
                return bool(v)
        return self._state_fresh() and getattr(snap, "system_status", 0) != M.MAV_STATE_CRITICAL

    def _sys_status(self):
        snap = self._snapshot()
        armed = bool(getattr(snap, "armed", False))
        present = SENSOR_BITS | CONTROL_BITS | PREARM_BIT
        health = CONTROL_BITS
        if self._state_fresh():
            health |= SENSOR_BITS
        if self._armable(snap):
            health |= PREARM_BIT
        errors = sum(lk.framer.bad_frames for lk in self.links.values() if lk.framer)
        return M.MAVLink_sys_status_message(
            present, present, health, self._load_permille(),
            sum(BATTERY_CELLS_MV),
            BATTERY_CURRENT_CA_ARMED if armed else BATTERY_CURRENT_CA_IDLE,
            BATTERY_REMAINING_PCT, 0, min(errors, 65535), 0, 0, 0, 0, 0, 0, 0)

    def _load_permille(self) -> int:
        cpu0, wall0, last = self._cpu
        cpu1, wall1 = time.process_time(), time.monotonic()
        if wall1 - wall0 < 0.5:
            return last
        load = int(min(1000, max(0, 1000.0 * (cpu1 - cpu0) / (wall1 - wall0))))
        self._cpu = (cpu1, wall1, load)
        return load

    def _gps_raw_int(self):
        w = self._wire_state()
        if w is None:
            return None
        cog = int(round(math.degrees(math.atan2(w.v_ned[1], w.v_ned[0])) * 100)) % 36000
        return M.MAVLink_gps_raw_int_message(
            w.time_usec, M.GPS_FIX_TYPE_3D_FIX, _i32(w.lat * 1e7), _i32(w.lon * 1e7),
            _i32(w.alt * 1000), GPS_EPH, GPS_EPV, min(65534, int(round(w.ground_speed * 100))),
            cog if w.ground_speed > 0.1 else 65535, GPS_SATELLITES,
            _i32(w.alt * 1000), GPS_H_ACC_MM, GPS_V_ACC_MM, GPS_VEL_ACC_MM_S, 0, 0)

    def _attitude(self):
        w = self._wire_state()
        if w is None:
            return None
        return M.MAVLink_attitude_message(w.boot_ms, *w.rpy, *w.w_frd)

    def _attitude_quaternion(self):
        w = self._wire_state()
        if w is None:
            return None
        return M.MAVLink_attitude_quaternion_message(w.boot_ms, *w.q_ned, *w.w_frd,
                                                     [0.0, 0.0, 0.0, 0.0])

    def _local_position_ned(self):
        w = self._wire_state()
        if w is None:
            return None
        return M.MAVLink_local_position_ned_message(w.boot_ms, *w.p_ned, *w.v_ned)

    def _global_position_int(self):
        w = self._wire_state()
        if w is None:
            return None
        h = self._home_W()
        rel = w.z_W - (h[2] if h is not None else 0.0)
        return M.MAVLink_global_position_int_message(
            w.boot_ms, _i32(w.lat * 1e7), _i32(w.lon * 1e7), _i32(w.alt * 1000),
            _i32(rel * 1000), *(_i16(v * 100) for v in w.v_ned),
            int(round(math.degrees(w.heading_rad) * 100)) % 36000)

    def _vfr_hud(self):
        w = self._wire_state()
        if w is None:
            return None
        hdg = int(round(math.degrees(w.heading_rad))) % 360
        throttle = int(getattr(self._snapshot(), "throttle_pct", 0) or 0)
        return M.MAVLink_vfr_hud_message(w.ground_speed, w.ground_speed, hdg, throttle,
                                         w.alt, w.climb)

    def _battery_status(self):
        armed = bool(getattr(self._snapshot(), "armed", False))
        cells = BATTERY_CELLS_MV + [65535] * 6
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, _I16, cells,
            BATTERY_CURRENT_CA_ARMED if armed else BATTERY_CURRENT_CA_IDLE, -1, -1,
            BATTERY_REMAINING_PCT, 0, M.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)

    def _home_position(self):
        h = self._home_W()
        if h is None:
            return None
        lat, lon, alt = frames.local_to_geodetic(h, self.home)
        x, y, z = frames.enu_to_ned(h).tolist()
        w = self._wire
        t_us = w.time_usec if w is not None else 0
        return M.MAVLink_home_position_message(
            _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000), x, y, z,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)

    def _extended_sys_state(self):
        landed = int(getattr(self._snapshot(), "landed_state", M.MAV_LANDED_STATE_UNDEFINED))
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_MC, landed)

    def _odometry(self):
        w = self._wire_state()
        if w is None:
            return None
        s = w.state
        msg = mav.odometry(w.time_usec, s.p_W, s.q_WB, s.v_W, s.omega_B, velocity_frame="body")
        msg.estimator_type = M.MAV_ESTIMATOR_TYPE_AUTOPILOT
        return msg

    def _position_target_local_ned(self):
        """The reference the controller flies now (``p_ref_W``, ``v_ref_W`` of the source)."""
        w = self._wire_state()
        if w is None:
            return None
        p, v = getattr(w.state, "p_ref_W", None), getattr(w.state, "v_ref_W", None)
        if p is None or v is None:
            return None
        ignore = 0b110111000000  # accelerations, force, yaw, yaw rate: not set
        return M.MAVLink_position_target_local_ned_message(
            w.boot_ms, M.MAV_FRAME_LOCAL_NED, ignore, *frames.enu_to_ned(p).tolist(),
            *frames.enu_to_ned(v).tolist(), 0.0, 0.0, 0.0, 0.0, 0.0)

    def _actuator_output_status(self):
        """Rotor commands as fractions of the rotor's maximum thrust (``u_rotor_N``)."""
        w = self._wire_state()
        if w is None:
            return None
        u = getattr(w.state, "u_rotor_N", None)
        if u is None:
            return None
        f_max = self.params.current().vehicle.f_max_N
        out = [float(x) / f_max for x in u] + [0.0] * (32 - len(u))
        return M.MAVLink_actuator_output_status_message(w.time_usec, (1 << len(u)) - 1, out)

    def _autopilot_version(self):
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, MIDDLEWARE_SW_VERSION, 0, 0,
            CUSTOM_VERSION, CUSTOM_VERSION, [0] * 8, VENDOR_ID, PRODUCT_ID,
            UID_BASE | self.sysid, [0] * 18)

    # --- texts ----------------------------------------------------------------------------

    def _poll_texts(self, now: float) -> None:
        try:
            texts = self.commander.pop_texts()
        except Exception:  # noqa: BLE001
            self.counters["handler_errors"] += 1
            log.exception("commander.pop_texts() failed")
            return
        for item in texts or ():
            if hasattr(item, "text"):
                severity, text = getattr(item, "severity", M.MAV_SEVERITY_INFO), item.text
            else:
                severity, text = item
            self.statustext(text, severity, now=now)

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO, *,
                   now: float | None = None) -> None:
        """Send a STATUSTEXT on both links (call from the link thread only)."""
        now = time.monotonic() if now is None else now
        text = str(text)
        sent = self._texts_sent.get(text)
        if sent is not None and now - sent < TEXT_DEDUP_S:
            return
        self._texts_sent[text] = now
        if len(self._texts_sent) > 64:
            self._texts_sent = {k: v for k, v in self._texts_sent.items()
                                if now - v < TEXT_DEDUP_S}
        self._text_id = self._text_id % 65535 + 1
        for raw, tid, seq in _text_chunks(text, self._text_id):
            self.counters["statustexts"] += 1
            self._send_all(lambda r=raw, i=tid, q=seq: M.MAVLink_statustext_message(
                int(severity), r, i, q))

    # --- dispatch -------------------------------------------------------------------------

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, COMPONENT_ID)

    def _dispatch(self, link: LinkState, msg) -> None:
        mid = msg.get_msgId()
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == COMPONENT_ID:
            return  # our own echo
        if mid == HEARTBEAT:
            if msg.type != M.MAV_TYPE_GCS and msg.autopilot != M.MAV_AUTOPILOT_INVALID:
                return  # another vehicle
            if self.verifier is not None and not msg.get_signed():
                return  # unsigned: does not hold the data-link-loss failsafe off
            link.last_heartbeat_rx = time.monotonic()
            notify = getattr(self.commander, "gcs_heartbeat", None)
            t = self._vehicle_time()
            if callable(notify) and t is not None:
                notify(t)
        elif mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            self._on_command(link, msg)
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_us(msg.target_system, msg.target_component):
                link.param_queue = deque(range(self.params.count))
                link.param_next_t = time.monotonic()
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            self._on_param_read(link, msg)
        elif mid == M.MAVLINK_MSG_ID_PARAM_SET:
            self._on_param_set(link, msg)
        elif mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            self._on_setpoint(msg)
        elif mid == M.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                now_ns = time.monotonic_ns()
                self._send(link, M.MAVLink_timesync_message(now_ns, msg.ts1))
        elif mid == M.MAVLINK_MSG_ID_PING:
            if msg.target_system == 0 and msg.target_component == 0:
                self._send(link, M.MAVLink_ping_message(msg.time_usec, msg.seq,
                                                        msg.get_srcSystem(),
                                                        msg.get_srcComponent()))
        elif mid == M.MAVLINK_MSG_ID_COMMAND_ACK:
            pass
        elif mid in self._mission_handlers:
            if self._for_us(msg.target_system, msg.target_component):
                self._mission_handlers[mid](link, msg)
        else:
            self.counters["unhandled_messages"] += 1

    # --- missions -------------------------------------------------------------------------

    @property
    def mission_items(self) -> list:
        """The stored mission as uploaded (wire items)."""
        return list(self._mission)

    def _mission_ack(self, link: LinkState, partner, kind: int, mission_type: int = 0) -> None:
        self._send(link, M.MAVLink_mission_ack_message(partner[0], partner[1], int(kind),
                                                       mission_type))

    def _not_mission_type(self, link, msg) -> bool:
        mt = int(getattr(msg, "mission_type", 0))
        if mt == M.MAV_MISSION_TYPE_MISSION:
            return False
        self._mission_ack(link, (msg.get_srcSystem(), msg.get_srcComponent()),
                          M.MAV_MISSION_UNSUPPORTED, mt)
        return True

    def _request_item(self, up: _Upload, now: float) -> None:
        up.last_tx = now
        self._send(up.link, M.MAVLink_mission_request_int_message(
            up.partner[0], up.partner[1], len(up.items), M.MAV_MISSION_TYPE_MISSION))

    def _store_mission(self, wire: list) -> tuple[int, str]:
        """Convert and hand to the commander; (MAV_MISSION_RESULT, reason). The mission
        stored already, uploaded again (a second ground station syncing, a retry after a
        lost MISSION_ACK), changes nothing: the one being flown goes on where it is (PX4
        re-plans only a changed mission, its mission_id), not stopped for a hold."""
        if [_wire_key(w) for w in wire] == [_wire_key(w) for w in self._mission]:
            return M.MAV_MISSION_ACCEPTED, ""
        try:
            items = [self._to_mission_item(w) for w in wire]
        except ValueError as exc:
            return M.MAV_MISSION_INVALID, str(exc)
        setter = getattr(self.commander, "set_mission", None)
        if callable(setter):
            result, text = _result(setter(items))
            self._snap = None
            if result != ACCEPTED:
                return M.MAV_MISSION_ERROR, text or "mission refused"
        self._mission = list(wire)
        self._progress_key = None
        self._last_action = None  # a new mission supersedes the last command (MISSION_START)
        return M.MAV_MISSION_ACCEPTED, ""

    def _on_mission_count(self, link, msg) -> None:
        if self._not_mission_type(link, msg):
            return
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        self._upload = None
        count = int(msg.count)
        if count > MISSION_MAX_ITEMS:
            self._mission_ack(link, partner, M.MAV_MISSION_NO_SPACE)
            self.statustext(f"Mission refused: {count} items, at most {MISSION_MAX_ITEMS}",
                            M.MAV_SEVERITY_WARNING)
            return
        if count == 0:
            kind, text = self._store_mission([])
            self._mission_ack(link, partner, kind)
            return
        self._upload = _Upload(link, partner, count)
        self._request_item(self._upload, time.monotonic())

    def _on_mission_item(self, link, msg) -> None:
        up = self._upload
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if int(getattr(msg, "mission_type", 0)) != M.MAV_MISSION_TYPE_MISSION:
            return
        if up is None or up.partner != partner:
            self.counters["unhandled_messages"] += 1
            return
        seq, expected = int(msg.seq), len(up.items)
        if seq != expected:
            if seq != expected - 1:  # not just a repeat of the last one
                self._mission_ack(link, partner, M.MAV_MISSION_INVALID_SEQUENCE)
            self._request_item(up, time.monotonic())
            return
        wire = self._wire_item(msg)
        kind, text = self._check_item(wire, up.items)
        if kind != M.MAV_MISSION_ACCEPTED:
            self._upload = None
            self._mission_ack(link, partner, kind)
            self.statustext(f"Mission item {seq} refused: {text}"[:200], M.MAV_SEVERITY_WARNING)
            return
        up.items.append(wire)
        up.retries = 0
        if len(up.items) < up.count:
            self._request_item(up, time.monotonic())
            return
        self._upload = None
        kind, text = self._store_mission(up.items)
        self._mission_ack(link, partner, kind)
        if kind != M.MAV_MISSION_ACCEPTED:
            self.statustext(f"Mission refused: {text}"[:200], M.MAV_SEVERITY_WARNING)

    @staticmethod
    def _wire_item(msg) -> _WireItem:
        params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4))
        xy_deg = None
        if msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM_INT:
            x, y = int(msg.x), int(msg.y)
        else:  # legacy float degrees: NaN -> INT32_MAX (unset); inf and range: _check_item
            xy_deg = (float(msg.x), float(msg.y))
            x, y = (_I32_UNSET[0] if not math.isfinite(v) else _i32(v * 1e7) for v in xy_deg)
        return _WireItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.autocontinue),
                         params, x, y, float(msg.z), xy_deg)

    def _latlon(self, w: _WireItem) -> tuple[float, float]:
        """Degrees; NaN for "the current position" (0/0, INT32_MAX, ...)."""
        if (w.x, w.y) == (0, 0) or w.x in _I32_UNSET or w.y in _I32_UNSET:
            return math.nan, math.nan
        return w.x * 1e-7, w.y * 1e-7

    def _height_W(self, w: _WireItem) -> float:
        """The item's altitude as local ENU z (m)."""
        if w.frame in _AMSL_FRAMES:
            return w.z - self.home.alt_m
        h = self._home_W()
        return (h[2] if h is not None else 0.0) + w.z

    def _check_item(self, w: _WireItem, before: list) -> tuple[int, str]:
        """(MAV_MISSION_RESULT, reason) of one item (before: the items accepted so far)."""
        cmd, (p1, p2, p3, _p4) = w.command, w.params
        if cmd not in _MISSION_CMDS:
            return M.MAV_MISSION_UNSUPPORTED, f"command {cmd} is not supported"
        frames_ok = _AMSL_FRAMES | _REL_FRAMES
        if cmd in _NO_POINT_CMDS:
            frames_ok = frames_ok | {M.MAV_FRAME_MISSION}
        if w.frame not in frames_ok:
            return M.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {w.frame} is not supported"
        # ±inf anywhere: refused (NaN may mean "unset" or "default"; inf never does)
        for k, v in enumerate(w.params):
            if math.isinf(v):
                return _INVALID_PARAM_N[k], f"param{k + 1} is {v:g}"
        if w.xy_deg is not None:  # legacy MISSION_ITEM: float degrees as sent
            if math.isinf(w.xy_deg[0]):
                return M.MAV_MISSION_INVALID_PARAM5_X, f"latitude {w.xy_deg[0]:g}"
            if math.isinf(w.xy_deg[1]):
                return M.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {w.xy_deg[1]:g}"
        if math.isinf(w.z):
            return M.MAV_MISSION_INVALID_PARAM7, f"altitude {w.z:g}"
        cp = self.params.current().commander
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if not math.isfinite(p1) or int(p1) != p1 or int(p1) not in (0, 1):
                return M.MAV_MISSION_INVALID_PARAM1, f"speed type {p1:g} (0 or 1 only)"
            if not (p2 in (-1.0, -2.0) or 0.0 < p2 <= cp.mpc_xy_vel_max):
                return M.MAV_MISSION_INVALID_PARAM2, (
                    f"speed {p2:g} m/s outside (0, MPC_XY_VEL_MAX {cp.mpc_xy_vel_max:g}]")
            return M.MAV_MISSION_ACCEPTED, ""
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return M.MAV_MISSION_ACCEPTED, ""
        if cmd == M.MAV_CMD_NAV_DELAY:  # param1 s; -1 (a time of day) is not supported
            if not (math.isfinite(p1) and p1 >= 0.0):
                return M.MAV_MISSION_INVALID_PARAM1, f"delay {p1:g} s"
            return M.MAV_MISSION_ACCEPTED, ""
        if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
            if not (math.isfinite(p1) and p1 >= 0.0):
                return M.MAV_MISSION_INVALID_PARAM1, f"hold time {p1:g} s"
            if cmd == M.MAV_CMD_NAV_WAYPOINT and not (math.isnan(p2) or p2 >= 0.0):
                return M.MAV_MISSION_INVALID_PARAM2, f"acceptance radius {p2:g} m"
        if cmd == M.MAV_CMD_NAV_LOITER_TURNS:
            if not (math.isfinite(p1) and p1 > 0.0):
                return M.MAV_MISSION_INVALID_PARAM1, f"turns {p1:g}"
            if not (math.isfinite(p3) and 1.0 <= abs(p3) <= cp.mc_orbit_rad_max):
                return M.MAV_MISSION_INVALID_PARAM3, (
                    f"radius {p3:g} m: |r| outside [1, MC_ORBIT_RAD_MAX {cp.mc_orbit_rad_max:g}]")
        if w.xy_deg is not None:
            # legacy: the range as sent (scaled to 1e7 deg it clamps at INT32_MIN / INT32_MAX,
            # which would read as unset)
            lat, lon = w.xy_deg
            if abs(lat) > 90.0:  # False for NaN (unset)
                return M.MAV_MISSION_INVALID_PARAM5_X, f"latitude {lat:g}"
            if abs(lon) > 180.0:
                return M.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {lon:g}"
        unset_x, unset_y = w.x in _I32_UNSET, w.y in _I32_UNSET
        if unset_x != unset_y:  # one coordinate of a point is not "the current position"
            return ((M.MAV_MISSION_INVALID_PARAM5_X if unset_x else M.MAV_MISSION_INVALID_PARAM6_Y),
                    "latitude and longitude must both be set or both unset")
        lat, lon = self._latlon(w)
        if math.isfinite(lat):
            if not -90.0 <= lat <= 90.0:
                return M.MAV_MISSION_INVALID_PARAM5_X, f"latitude {lat:g}"
            if not -180.0 <= lon <= 180.0:
                return M.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {lon:g}"
            e, n, _ = frames.geodetic_to_local(lat, lon, self.home.alt_m, self.home).tolist()
            h = self._home_W() or [0.0, 0.0, 0.0]
            if math.hypot(e - h[0], n - h[1]) > MISSION_DIST_MAX_M:
                return M.MAV_MISSION_INVALID, (
                    f"{math.hypot(e - h[0], n - h[1]):.0f} m from home (at most "
                    f"{MISSION_DIST_MAX_M:g})")
        if cmd != M.MAV_CMD_NAV_LAND:
            h = self._home_W() or [0.0, 0.0, 0.0]
            up = self._height_W(w) - h[2]
            low = 0.0 if cmd != M.MAV_CMD_NAV_TAKEOFF else 1e-3
            if not (math.isfinite(up) and low <= up <= MISSION_ALT_MAX_M):
                return M.MAV_MISSION_INVALID_PARAM7, f"altitude {up:g} m above home"
        return M.MAV_MISSION_ACCEPTED, ""

    def _to_mission_item(self, w: _WireItem) -> MissionItem:
        p = None
        if w.command in _NAV_POINT_CMDS:
            lat, lon = self._latlon(w)
            if math.isfinite(lat):
                e, n, _ = frames.geodetic_to_local(lat, lon, self.home.alt_m, self.home).tolist()
            else:
                e = n = math.nan
            up = math.nan if w.command == M.MAV_CMD_NAV_LAND else self._height_W(w)
            p = [e, n, up]
        return MissionItem(w.seq, w.command, w.params, None if p is None else np.array(p))

    def _on_mission_request_list(self, link, msg) -> None:
        if self._not_mission_type(link, msg):
            return
        self._send(link, M.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), len(self._mission),
            M.MAV_MISSION_TYPE_MISSION))

    def _on_mission_request(self, link, msg) -> None:
        if self._not_mission_type(link, msg):
            return
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = int(msg.seq)
        if not 0 <= seq < len(self._mission):
            self._mission_ack(link, partner, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        w = self._mission[seq]
        cur = int(self._progress_current() == seq)
        if msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_REQUEST_INT:
            out = M.MAVLink_mission_item_int_message(
                partner[0], partner[1], seq, w.frame, w.command, cur, w.autocontinue,
                *w.params, w.x, w.y, w.z, M.MAV_MISSION_TYPE_MISSION)
        else:
            x, y = (math.nan if v in _I32_UNSET else v * 1e-7 for v in (w.x, w.y))
            out = M.MAVLink_mission_item_message(
                partner[0], partner[1], seq, w.frame, w.command, cur, w.autocontinue,
                *w.params, x, y, w.z, M.MAV_MISSION_TYPE_MISSION)
        self._send(link, out)

    def _on_mission_clear_all(self, link, msg) -> None:
        if self._not_mission_type(link, msg):
            return
        self._upload = None
        kind, _ = self._store_mission([])
        self._mission_ack(link, (msg.get_srcSystem(), msg.get_srcComponent()), kind)

    def _on_mission_set_current(self, link, msg) -> None:
        seq = int(msg.seq)
        setter = getattr(self.commander, "set_mission_current", None)
        if not 0 <= seq < len(self._mission):
            self.statustext(f"Mission: no item {seq} to make current", M.MAV_SEVERITY_WARNING)
        elif callable(setter):
            result, text = _result(setter(seq))
            if result != ACCEPTED and text:
                self.statustext(text, M.MAV_SEVERITY_WARNING)
            self._last_action = None  # supersedes the last command (MISSION_START)
        self._snap = None
        self._progress_key = None
        self._send_all(self._mission_current)

    def _progress(self):
        get = getattr(self.commander, "mission_progress", None)
        if not callable(get):
            return None
        try:
            return get()
        except Exception:  # noqa: BLE001
            self.counters["handler_errors"] += 1
            log.exception("commander.mission_progress() failed")
            return None

    def _progress_current(self) -> int:
        pg = self._progress()
        return int(getattr(pg, "current", 0)) if pg is not None else 0

    def _mission_current(self):
        pg = self._progress()
        n = len(self._mission)
        if n == 0:
            state = M.MISSION_STATE_NO_MISSION
        elif pg is None or not (pg.active or pg.finished or pg.reached):
            state = M.MISSION_STATE_NOT_STARTED
        elif pg.finished:
            state = M.MISSION_STATE_COMPLETE
        else:
            state = M.MISSION_STATE_ACTIVE if pg.active else M.MISSION_STATE_PAUSED
        cur = int(getattr(pg, "current", 0)) if pg is not None else 0
        return M.MAVLink_mission_current_message(cur, n, state, 0)

    def _poll_mission(self) -> None:
        pg = self._progress()
        if pg is None:
            return
        key = (pg.run, pg.current, pg.finished)
        if key != self._progress_key:
            self._progress_key = key
            self._send_all(self._mission_current)
        run, sent = self._reached_sent
        if run != pg.run:
            sent = 0
        for seq in pg.reached[sent:]:
            self._send_all(lambda s=seq: M.MAVLink_mission_item_reached_message(int(s)))
        self._reached_sent = (pg.run, len(pg.reached))

    # --- parameters -----------------------------------------------------------------------

    def _param_value(self, index: int):
        info = self.params.at(index)
        value, ptype = self.params.to_wire(info.name)
        return M.MAVLink_param_value_message(info.name.encode("ascii"), value, ptype,
                                             self.params.count, index)

    def _pump_params(self, link: LinkState, now: float) -> None:
        """Send the PARAM_VALUEs now due of a PARAM_REQUEST_LIST (PARAM_RATE_HZ on average)."""
        due = int((now - link.param_next_t) * PARAM_RATE_HZ) + 1
        k = min(due, len(link.param_queue), 32)
        for _ in range(k):
            self._send(link, self._param_value(link.param_queue.popleft()))
            self.counters["params_sent"] += 1
        link.param_next_t = max(link.param_next_t + k / PARAM_RATE_HZ, now - 0.05)

    def _on_param_read(self, link: LinkState, msg) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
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
        self._send(link, self._param_value(index))
        self.counters["params_sent"] += 1

    def _on_param_set(self, link: LinkState, msg) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = msg.param_id
        info = self.params.find(name)
        if info is None:
            self.statustext(f"param set: unknown parameter {name}", M.MAV_SEVERITY_WARNING)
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
        self._send_all(lambda: self._param_value(info.index))
        self.counters["params_sent"] += 1
        if not ok:
            self.statustext(f"param {reason}"[:200], M.MAV_SEVERITY_WARNING)

    # --- offboard -------------------------------------------------------------------------

    def _on_setpoint(self, msg) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        w = self._wire_state()
        if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED or w is None:
            self.counters["setpoints_dropped"] += 1
            return
        mask = int(msg.type_mask)
        p = None if mask & _IGNORE_POS else frames.ned_to_enu([msg.x, msg.y, msg.z])
        v = None if (mask & _IGNORE_VEL) == _IGNORE_VEL else frames.ned_to_enu(
            [0.0 if mask & 8 else msg.vx, 0.0 if mask & 16 else msg.vy,
             0.0 if mask & 32 else msg.vz])
        yaw_unset = mask & _IGNORE_YAW or math.isnan(msg.yaw)  # NaN: keep the yaw
        for arr in (p, v, None if yaw_unset else [msg.yaw]):  # inf: dropped, not "unset"
            if arr is not None and not all(math.isfinite(x) for x in arr):
                self.counters["setpoints_dropped"] += 1
                return
        yaw = None if yaw_unset else _yaw_ned_to_enu(msg.yaw)
        self.counters["setpoints"] += 1
        self.commander.offboard_setpoint(self._vehicle_time(), p, v, yaw)

    # --- commands -------------------------------------------------------------------------

    def _parse_command(self, msg) -> _Cmd:
        if msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_LONG:
            p = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                 float(msg.param5), float(msg.param6), float(msg.param7)]
            frame = None
            raw = struct.pack("<7f", *p)
        else:
            frame = int(msg.frame)
            x, y = int(msg.x), int(msg.y)
            raw = struct.pack("<4fiifB", msg.param1, msg.param2, msg.param3, msg.param4,
                              x, y, msg.z, frame)
            if frame in _GLOBAL_FRAMES:
                scale = 1e-7
            elif frame in _LOCAL_FRAMES:
                scale = 1e-4
            else:
                scale = 1.0
            px = math.nan if x in _I32_UNSET else x * scale
            py = math.nan if y in _I32_UNSET else y * scale
            p = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                 px, py, float(msg.z)]
        mid = msg.get_msgId()
        conf = int(msg.confirmation) if mid == M.MAVLINK_MSG_ID_COMMAND_LONG else None
        return _Cmd(int(msg.command), p, frame, (msg.get_srcSystem(), msg.get_srcComponent()),
                    raw, mid, conf)

    def _on_command(self, link: LinkState, msg) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self.counters["commands_ignored"] += 1
            return
        cmd = self._parse_command(msg)
        self.counters["commands"] += 1
        now = time.monotonic()
        action = cmd.command in self._action_commands
        if action:
            prev = self._last_action
            if self._retransmission_of(prev, cmd, now):
                if cmd.confirmation is not None:
                    prev.confirmation = cmd.confirmation
                self.counters["commands_duplicate"] += 1
                self._ack(link, cmd, prev.result)
                return
            self._last_action = None  # this one supersedes it, whatever its result
        handler = self._commands.get(cmd.command)
        inf_name = _infinite_param(cmd) if action else None
        if handler is None:
            result, text = UNSUPPORTED, ""
        elif inf_name is not None:  # never "unset" (only NaN is): refused, nothing called
            result, text = DENIED, f"Command {cmd.command} denied: {inf_name} is infinite"
        else:
            try:
                result, text = _result(handler(link, cmd))
            except Exception as exc:  # noqa: BLE001
                self.counters["handler_errors"] += 1
                log.exception("command %d failed", cmd.command)
                result, text = FAILED, f"command {cmd.command} failed: {exc}"
            self._snap = None  # the command may have changed the state
        if action and result in (ACCEPTED, IN_PROGRESS):
            self._last_action = _Executed(cmd.src, cmd.msg_id, cmd.command, cmd.raw,
                                          cmd.confirmation, now, result, self._vehicle_key())
        self._ack(link, cmd, result)
        if text and result not in (ACCEPTED, IN_PROGRESS):
            self.statustext(text, M.MAV_SEVERITY_WARNING)

    def _vehicle_key(self) -> tuple:
        """(armed, custom_mode) now: what a command leaves and a failsafe changes."""
        snap = self._snapshot(fresh=True)
        return bool(getattr(snap, "armed", False)), int(getattr(snap, "custom_mode", 0))

    def _retransmission_of(self, prev: _Executed | None, cmd: _Cmd, now: float) -> bool:
        """Is ``cmd`` a retransmission of ``prev``, the last action command handled, that
        nothing has superseded? (The rules: the module doc, "Duplicates".)"""
        if prev is None or now - prev.t >= DUPLICATE_WINDOW_S:
            return False
        if (prev.src, prev.msg_id, prev.command, prev.raw) != (cmd.src, cmd.msg_id,
                                                               cmd.command, cmd.raw):
            return False
        # COMMAND_LONG: confirmation 0 is a first transmission; a retransmission counts up
        if cmd.confirmation is not None and not cmd.confirmation > prev.confirmation:
            return False
        return self._vehicle_key() == prev.vehicle

    def _ack(self, link: LinkState, cmd: _Cmd, result: int) -> None:
        self.counters["acks"] += 1
        self._send(link, M.MAVLink_command_ack_message(cmd.command, int(result), 0, 0,
                                                       cmd.src[0], cmd.src[1]))

    # position arguments

    def _target_W(self, cmd: _Cmd) -> tuple[list | None, str]:
        """param5..7 (or x, y, z) -> ENU point; unset parts stay NaN (the commander keeps
        the current coordinate, or the current orbit's centre)."""
        x, y, z = cmd.p[4], cmd.p[5], cmd.p[6]
        frame = cmd.frame
        if frame is not None and frame not in _GLOBAL_FRAMES | _LOCAL_FRAMES:
            return None, f"MAV_FRAME {frame} is not supported"
        for v in (x, y, z):
            if math.isinf(v):
                return None, "infinite coordinate"
        if frame == M.MAV_FRAME_LOCAL_NED:
            return frames.ned_to_enu([x, y, z]).tolist(), ""
        if frame == M.MAV_FRAME_LOCAL_ENU:
            return [x, y, z], ""
        # global: lat/lon deg, altitude AMSL (see the module doc)
        nan = math.nan
        if _finite(x, y):
            if not (-90.0 <= x <= 90.0 and -180.0 <= y <= 180.0):
                return None, f"latitude/longitude {x}, {y} out of range"
            e, n, _ = frames.geodetic_to_local(x, y, self.home.alt_m, self.home).tolist()
        elif math.isfinite(x) or math.isfinite(y):
            return None, "latitude and longitude must both be set or both unset"
        else:
            e, n = nan, nan
        up = z - self.home.alt_m if math.isfinite(z) else nan
        return [e, n, up], ""

    # handlers: each returns a CommandResult-like value or (result, text)

    def _cmd_arm(self, link, cmd):
        p1 = cmd.p[0]
        if p1 not in (0.0, 1.0):
            return _R(DENIED, f"arm/disarm: param1 must be 0 or 1, got {p1}")
        force = abs(cmd.p[1] - FORCE_ARM_MAGIC) < 0.5
        return self.commander.arm(p1 == 1.0, force=force)

    def _cmd_takeoff(self, link, cmd):
        z = cmd.p[6]
        if math.isnan(z):  # unset (MAVSDK): MIS_TAKEOFF_ALT; inf was refused in _on_command
            return self.commander.takeoff(None)
        if cmd.frame is not None and cmd.frame not in _GLOBAL_FRAMES:
            return _R(DENIED, f"takeoff: MAV_FRAME {cmd.frame} is not supported")
        home_amsl = self._home_amsl()
        alt = z - home_amsl
        if alt <= 0.0:
            return _R(DENIED, f"takeoff altitude {z:.1f} m AMSL is not above home "
                              f"({home_amsl:.1f} m)")
        return self.commander.takeoff(alt)

    def _cmd_land(self, link, cmd):
        return self.commander.land()

    def _cmd_rtl(self, link, cmd):
        return self.commander.rtl()

    def _cmd_set_mode(self, link, cmd):
        base, main, sub = cmd.p[0], cmd.p[1], cmd.p[2]
        if not math.isfinite(base) or not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _R(DENIED, "set mode: only PX4 custom modes (param1 with "
                              "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) are supported")
        if not math.isfinite(main) or main != int(main) or main < 0:
            return _R(DENIED, f"set mode: invalid main mode {main}")
        sub = 0.0 if math.isnan(sub) else sub  # unset: the main mode's default sub mode
        if not math.isfinite(sub) or sub != int(sub) or sub < 0:
            return _R(DENIED, f"set mode: invalid sub mode {sub}")
        return self.commander.set_mode(int(main), int(sub))

    def _cmd_mission_start(self, link, cmd):
        start = getattr(self.commander, "mission_start", None)
        if callable(start):
            return start()
        return self.commander.set_mode(px4.MAIN_AUTO, px4.SUB_AUTO_MISSION)

    def _cmd_change_speed(self, link, cmd):
        kind, speed = cmd.p[0], cmd.p[1]
        if math.isfinite(kind) and int(kind) in (2, 3):
            return _R(UNSUPPORTED, "change speed: climb/descent speed is not supported")
        if not math.isfinite(speed):
            return _R(DENIED, "Change speed denied: the speed (param2) is NaN")
        if speed <= 0.0 and speed not in (-1.0, -2.0):
            return _R(DENIED, f"Change speed denied: {speed:g} m/s is not positive")
        return self.commander.change_speed(float(speed))  # -1 no change, -2 default

    def _cmd_orbit(self, link, cmd):
        radius, speed = cmd.p[0], cmd.p[1]
        if math.isinf(radius) or radius == 0.0 or math.isinf(speed):
            return _R(DENIED, f"Orbit denied: radius {radius:g} m, speed {speed:g} m/s")
        center, why = self._target_W(cmd)
        if center is None:
            return _R(DENIED, f"Orbit denied: {why}")
        return self.commander.orbit(center, float(radius), float(speed))

    def _cmd_reposition(self, link, cmd):
        speed = cmd.p[0]
        target, why = self._target_W(cmd)
        if target is None:
            return _R(DENIED, f"Reposition denied: {why}")
        # NaN (unset) or <= 0 (-1: "no change"): the cruise speed; inf: refused before
        spd = None if math.isnan(speed) or speed <= 0.0 else float(speed)
        return self.commander.reposition(target, spd)

    def _reply_message(self, link, msg_id: int, cmd: _Cmd):
        """Send message ``msg_id`` once on ``link``; the MAV_RESULT of the request."""
        if msg_id == AUTOPILOT_VERSION:
            msg = self._autopilot_version()
        elif msg_id == PROTOCOL_VERSION:
            msg = _ProtocolVersionMessage()
        elif msg_id == MESSAGE_INTERVAL:
            return self._cmd_get_message_interval(link, _Cmd(
                cmd.command, [cmd.p[1]] + [math.nan] * 6, cmd.frame, cmd.src, cmd.raw))
        elif msg_id in self._streamers:
            msg = self._streamers[msg_id]()
            if msg is None:
                return _R(TEMPORARILY_REJECTED, "")
        else:
            return _R(UNSUPPORTED, "")
        self._send(link, msg)
        return _R(ACCEPTED, "")

    def _cmd_request_message(self, link, cmd):
        mid = cmd.p[0]
        if not math.isfinite(mid) or mid != int(mid) or mid < 0:
            return _R(DENIED, f"request message: invalid message id {mid}")
        return self._reply_message(link, int(mid), cmd)

    def _cmd_capabilities(self, link, cmd):
        return self._reply_message(link, AUTOPILOT_VERSION, cmd)

    def _cmd_protocol_version(self, link, cmd):
        return self._reply_message(link, PROTOCOL_VERSION, cmd)

    def _cmd_get_home(self, link, cmd):
        return self._reply_message(link, HOME_POSITION, cmd)

    def _cmd_set_message_interval(self, link, cmd):
        mid, interval_us = cmd.p[0], cmd.p[1]
        if not _finite(mid, interval_us) or mid != int(mid):
            return _R(DENIED, "set message interval: NaN or invalid message id")
        mid = int(mid)
        if mid not in self._streamers:
            return _R(UNSUPPORTED, "")
        now = time.monotonic()
        if interval_us == 0.0:
            hz = link.defaults_hz.get(mid)
            if hz is None:
                link.intervals.pop(mid, None)
                link.next_due.pop(mid, None)
            else:
                link.intervals[mid] = 1.0 / hz
                link.next_due[mid] = now
        elif interval_us == -1.0:
            link.intervals.pop(mid, None)
            link.next_due.pop(mid, None)
        elif 0.0 < interval_us <= INTERVAL_MAX_US:
            link.intervals[mid] = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
            link.next_due[mid] = now
        else:
            return _R(DENIED, f"set message interval: invalid interval {interval_us} us")
        return _R(ACCEPTED, "")

    def _cmd_get_message_interval(self, link, cmd):
        mid = cmd.p[0]
        if not math.isfinite(mid) or mid != int(mid) or mid < 0:
            return _R(DENIED, "get message interval: invalid message id")
        mid = int(mid)
        if mid not in self._streamers:
            interval_us = 0  # not available
        elif mid in link.intervals:
            interval_us = int(round(link.intervals[mid] * 1e6))
        else:
            interval_us = -1  # disabled
        self._send(link, M.MAVLink_message_interval_message(mid, interval_us))
        return _R(ACCEPTED, "")


@dataclass(frozen=True)
class _R:
    """A local command result (the commander's CommandResult shape)."""

    result: int
    text: str
