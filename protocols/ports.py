"""The ports and the system id of instance *i*: one scheme for every process.

As PX4 SITL (``px4-rc.mavlink``, ``px4-rc.simulator``), instance *i* adds *i*
to every port and flies as system id ``1 + i``:

=====================  ==============  ==========================================
port                   instance *i*    who listens
=====================  ==============  ==========================================
HIL (TCP)              4560 + i        the simulator (the flight stack connects)
GCS link, remote       14550 + i       the ground station (QGroundControl's port)
GCS link, local        18570 + i       the vehicle's GCS-link socket
API link, remote       14540 + i       MAVSDK and scripts
API link, local        14580 + i       the vehicle's API-link socket
zenoh (TCP), role *r*  7450 + 10i + r  r = 0 sitl, 1 flightstack, 2 groundstation
=====================  ==============  ==========================================

For i in 0..254 the zenoh ports are 7450..9992: clear of zenohd's own 7447, of
every MAVLink port above and below the Linux ephemeral range (32768 and up).
:func:`ports` is the one place these numbers are computed; ``zenoh_link``
re-exports :func:`zenoh_port` and :func:`sysid_of`.
"""

from __future__ import annotations

from dataclasses import dataclass

MAX_INSTANCE = 254  # system id 1 + i <= 255

HIL_BASE = 4560
GCS_REMOTE_BASE = 14550
GCS_LOCAL_BASE = 18570
API_REMOTE_BASE = 14540
API_LOCAL_BASE = 14580
ZENOH_BASE_PORT = 7450
INSTANCE_STRIDE = 10  # zenoh ports per instance
ROLES = {"sitl": 0, "flightstack": 1, "groundstation": 2}  # zenoh role offsets


@dataclass(frozen=True)
class InstancePorts:
    """Everything instance ``instance`` listens on or sends to (see the module docstring)."""

    instance: int
    sysid: int
    hil: int
    gcs_remote: int
    gcs_local: int
    api_remote: int
    api_local: int
    zenoh_sitl: int
    zenoh_flightstack: int
    zenoh_groundstation: int

    def zenoh(self, role: str) -> int:
        if role not in ROLES:
            raise ValueError(f"role must be one of {sorted(ROLES)}, got {role!r}")
        return getattr(self, f"zenoh_{role}")


def check_instance(instance: int) -> int:
    """``instance`` if it is an integer in 0..MAX_INSTANCE, else ValueError."""
    if isinstance(instance, bool) or not isinstance(instance, int) or not (
            0 <= instance <= MAX_INSTANCE):
        raise ValueError(f"instance must be an integer in 0..{MAX_INSTANCE}, got {instance!r}")
    return instance


def ports(instance: int = 0) -> InstancePorts:
    """The ports and the system id of ``instance``."""
    i = check_instance(instance)
    z = ZENOH_BASE_PORT + INSTANCE_STRIDE * i
    return InstancePorts(
        instance=i, sysid=1 + i, hil=HIL_BASE + i,
        gcs_remote=GCS_REMOTE_BASE + i, gcs_local=GCS_LOCAL_BASE + i,
        api_remote=API_REMOTE_BASE + i, api_local=API_LOCAL_BASE + i,
        zenoh_sitl=z + ROLES["sitl"], zenoh_flightstack=z + ROLES["flightstack"],
        zenoh_groundstation=z + ROLES["groundstation"])


def sysid_of(instance: int) -> int:
    return ports(instance).sysid


def zenoh_port(role: str, instance: int = 0) -> int:
    """Loopback TCP port ``role`` of ``instance`` listens on."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {sorted(ROLES)}, got {role!r}")
    return ports(instance).zenoh(role)
