"""PX4's flight modes on the MAVLink wire (``px4_custom_mode.h``).

HEARTBEAT ``custom_mode = main << 16 | sub << 24``; the vehicle
(flightstack) encodes it, ground stations decode it, so the table lives
here, in what both sides agree on.
"""

from __future__ import annotations

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = (
    1, 2, 3, 4, 5, 6, 7)
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_MISSION, SUB_AUTO_RTL, SUB_AUTO_LAND = (
    1, 2, 3, 4, 5, 6)
SUB_POSCTL_POSCTL, SUB_POSCTL_ORBIT = 0, 1

MODE_NAMES = {
    (MAIN_MANUAL, 0): "MANUAL", (MAIN_ALTCTL, 0): "ALTCTL",
    (MAIN_POSCTL, SUB_POSCTL_POSCTL): "POSCTL", (MAIN_POSCTL, SUB_POSCTL_ORBIT): "ORBIT",
    (MAIN_AUTO, SUB_AUTO_READY): "AUTO.READY", (MAIN_AUTO, SUB_AUTO_TAKEOFF): "AUTO.TAKEOFF",
    (MAIN_AUTO, SUB_AUTO_LOITER): "AUTO.LOITER", (MAIN_AUTO, SUB_AUTO_MISSION): "AUTO.MISSION",
    (MAIN_AUTO, SUB_AUTO_RTL): "AUTO.RTL", (MAIN_AUTO, SUB_AUTO_LAND): "AUTO.LAND",
    (MAIN_ACRO, 0): "ACRO", (MAIN_OFFBOARD, 0): "OFFBOARD", (MAIN_STABILIZED, 0): "STABILIZED",
}


def custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of PX4 main mode ``main``, sub mode ``sub``."""
    return (int(main) << 16) | (int(sub) << 24)


def split_custom_mode(cm: int) -> tuple[int, int]:
    """(main, sub) of a HEARTBEAT.custom_mode."""
    return (int(cm) >> 16) & 0xFF, (int(cm) >> 24) & 0xFF


def mode_name(cm: int) -> str:
    """"AUTO.MISSION" etc. for a HEARTBEAT.custom_mode; "main.sub" when unknown."""
    main, sub = split_custom_mode(cm)
    return MODE_NAMES.get((main, sub), f"{main}.{sub}")
