"""Offboard setpoints.

SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED ->
``commander.offboard_setpoint(t, p_W, v_W, yaw)`` with ENU values (None for the parts
the type_mask ignores; yaw ENU, from east towards north; a NaN yaw: keep it, None);
other frames, a ±inf anywhere (inf is not "ignored") or no state sample yet are counted
(``setpoints_dropped``) and dropped. ``t`` is the vehicle's time base
(:meth:`flightstack.mavlink.vehicle.VehicleView.time`).
"""

from __future__ import annotations

import math

from protocols import frames
from protocols import mavlink as mav

from ..commander_api import CommanderApi
from .vehicle import VehicleView, yaw_ned_to_enu

M = mav.mavlink

# SET_POSITION_TARGET type_mask bits
_IGNORE_X, _IGNORE_Y, _IGNORE_Z = (M.POSITION_TARGET_TYPEMASK_X_IGNORE,
                                   M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
                                   M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_IGNORE_VX, _IGNORE_VY, _IGNORE_VZ = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE,
                                      M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
                                      M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_IGNORE_POS = _IGNORE_X | _IGNORE_Y | _IGNORE_Z
_IGNORE_VEL = _IGNORE_VX | _IGNORE_VY | _IGNORE_VZ
_IGNORE_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE


class OffboardManager:
    def __init__(self, commander: CommanderApi, vehicle: VehicleView, counters: dict):
        self.commander = commander
        self.vehicle = vehicle
        self.counters = counters

    def on_set_position_target_local_ned(self, link, msg) -> None:
        w = self.vehicle.wire()
        if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED or w is None:
            self.counters["setpoints_dropped"] += 1
            return
        mask = int(msg.type_mask)
        p = None if mask & _IGNORE_POS else frames.ned_to_enu([msg.x, msg.y, msg.z])
        v = None if (mask & _IGNORE_VEL) == _IGNORE_VEL else frames.ned_to_enu(
            [0.0 if mask & _IGNORE_VX else msg.vx, 0.0 if mask & _IGNORE_VY else msg.vy,
             0.0 if mask & _IGNORE_VZ else msg.vz])
        yaw_unset = mask & _IGNORE_YAW or math.isnan(msg.yaw)  # NaN: keep the yaw
        for arr in (p, v, None if yaw_unset else [msg.yaw]):  # inf: dropped, not "unset"
            if arr is not None and not all(math.isfinite(x) for x in arr):
                self.counters["setpoints_dropped"] += 1
                return
        yaw = None if yaw_unset else yaw_ned_to_enu(msg.yaw)
        self.counters["setpoints"] += 1
        self.commander.offboard_setpoint(self.vehicle.time(), p, v, yaw)
