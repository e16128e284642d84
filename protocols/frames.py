"""Frame conversions between the project's frames and the MAVLink wire frames.

Inside the project the world frame W is ENU-like (x, y horizontal, z up) and
the body frame B is FLU (x forward, y left, z up); quaternions are
``[w, x, y, z]``, Hamilton, and ``q_WB`` maps body vectors into the world.
On the MAVLink wire (PX4) the local frame is NED and the body frame FRD.
This module is the one place where the two meet.

World vectors:  ``[x, y, z]_ENU -> [y, x, -z]_NED`` (its own inverse).
Body vectors:   ``[x, y, z]_FLU -> [x, -y, -z]_FRD`` (its own inverse).
Attitude:       ``q_NED_FRD = q_NED_ENU * q_ENU_FLU * q_FLU_FRD`` with
``q_NED_ENU = [0, 1/sqrt2, 1/sqrt2, 0]`` (180 deg about the NE diagonal) and
``q_FLU_FRD = [0, 1, 0, 0]`` (180 deg about x). Written out, the map is
linear, ``q' = [w + z, x + y, x - y, w - z] / sqrt2``, and it is its own
inverse, so :func:`quat_enu_flu_to_ned_frd` and :func:`quat_ned_frd_to_enu_flu`
are the same function. A yaw ``psi`` about ENU z (from east towards north)
becomes the NED heading ``pi/2 - psi`` (from north towards east).

All functions take one vector/quaternion or a stack of them (last axis 3 or 4)
and return float64 arrays. No quaternion sign is canonicalised: the map is
linear, so round trips are exact.

Geodetic: :func:`local_to_geodetic` / :func:`geodetic_to_local` project ENU
positions around a home point with the azimuthal equidistant projection PX4
uses (``lib/geo`` MapProjection, spherical earth R = 6 371 000 m). Altitude is
``home.alt_m + z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_S = math.sqrt(0.5)

#: q_NED_ENU: maps ENU vectors into NED (rotation of pi about (1, 1, 0)/sqrt2).
Q_NED_ENU = np.array([0.0, _S, _S, 0.0])
#: q_FLU_FRD: maps FRD vectors into FLU (rotation of pi about x).
Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])
#: Rotation matrix of Q_NED_ENU (a permutation with a sign; symmetric, own inverse).
R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: Rotation matrix of Q_FLU_FRD.
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def _vec(v) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"expected a 3-vector (last axis 3), got shape {a.shape}")
    return a


def _quat(q) -> np.ndarray:
    a = np.asarray(q, dtype=float)
    if a.shape[-1:] != (4,):
        raise ValueError(f"expected a quaternion [w, x, y, z] (last axis 4), got shape {a.shape}")
    return a


def enu_to_ned(v) -> np.ndarray:
    """World vector(s) ``[x, y, z]_ENU -> [y, x, -z]_NED``."""
    a = _vec(v)
    out = np.empty_like(a)
    out[..., 0] = a[..., 1]
    out[..., 1] = a[..., 0]
    out[..., 2] = -a[..., 2]
    return out


def ned_to_enu(v) -> np.ndarray:
    """World vector(s) ``[n, e, d]_NED -> [e, n, -d]_ENU`` (the same swap-and-negate map)."""
    return enu_to_ned(v)


def flu_to_frd(v) -> np.ndarray:
    """Body vector(s) ``[x, y, z]_FLU -> [x, -y, -z]_FRD``."""
    a = _vec(v)
    out = a.copy()
    out[..., 1:] *= -1.0
    return out


def frd_to_flu(v) -> np.ndarray:
    """Body vector(s) ``[x, y, z]_FRD -> [x, -y, -z]_FLU`` (the same map)."""
    return flu_to_frd(v)


def quat_mul(p, q) -> np.ndarray:
    """Hamilton product ``p * q`` of ``[w, x, y, z]`` quaternions (broadcasts)."""
    p, q = _quat(p), _quat(q)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_to_rot(q) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of unit quaternion(s) ``[w, x, y, z]``."""
    q = _quat(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def quat_enu_flu_to_ned_frd(q_WB) -> np.ndarray:
    """``q_ENU_FLU -> q_NED_FRD = q_NED_ENU * q_ENU_FLU * q_FLU_FRD``.

    Closed form ``[w + z, x + y, x - y, w - z] / sqrt2`` (the product above up
    to an overall sign, which does not change the rotation). Its own inverse.
    """
    q = _quat(q_WB)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([w + z, x + y, x - y, w - z], axis=-1) * _S


def quat_ned_frd_to_enu_flu(q_NED_FRD) -> np.ndarray:
    """``q_NED_FRD -> q_ENU_FLU``: the same linear map (it is an involution)."""
    return quat_enu_flu_to_ned_frd(q_NED_FRD)


# --- flat earth around a home point -------------------------------------------------------

EARTH_RADIUS_M = 6_371_000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH


@dataclass(frozen=True, slots=True)
class Home:
    lat_deg: float
    lon_deg: float
    alt_m: float  # above mean sea level


#: PX4 SITL's default home (Zurich, PX4_HOME_LAT/LON/ALT).
PX4_HOME = Home(47.397742, 8.545594, 488.0)


def local_to_geodetic(p_ENU, home: Home = PX4_HOME) -> tuple[float, float, float]:
    """ENU position (m) around ``home`` -> (lat_deg, lon_deg, alt_m MSL).

    Azimuthal equidistant reprojection, as PX4's ``MapProjection::reproject``.
    """
    p = _vec(p_ENU)
    if p.ndim != 1:
        raise ValueError("local_to_geodetic takes one position")
    east, north, up = float(p[0]), float(p[1]), float(p[2])
    lat0, lon0 = math.radians(home.lat_deg), math.radians(home.lon_deg)
    x_rad, y_rad = north / EARTH_RADIUS_M, east / EARTH_RADIUS_M
    c = math.hypot(x_rad, y_rad)
    if c > 1e-15:
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(lat0) + x_rad * sin_c * math.cos(lat0) / c)
        lon = lon0 + math.atan2(
            y_rad * sin_c, c * math.cos(lat0) * cos_c - x_rad * math.sin(lat0) * sin_c
        )
    else:
        lat, lon = lat0, lon0
    return math.degrees(lat), math.degrees(lon), home.alt_m + up


def geodetic_to_local(lat_deg: float, lon_deg: float, alt_m: float,
                      home: Home = PX4_HOME) -> np.ndarray:
    """(lat_deg, lon_deg, alt_m MSL) -> ENU position (m) around ``home``.

    Azimuthal equidistant projection, as PX4's ``MapProjection::project``.
    """
    lat0, lon0 = math.radians(home.lat_deg), math.radians(home.lon_deg)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    cos_dlon = math.cos(lon - lon0)
    arg = min(1.0, max(-1.0, math.sin(lat0) * sin_lat + math.cos(lat0) * cos_lat * cos_dlon))
    c = math.acos(arg)
    k = 1.0 if abs(c) < 1e-15 else c / math.sin(c)
    north = k * (math.cos(lat0) * sin_lat - math.sin(lat0) * cos_lat * cos_dlon) * EARTH_RADIUS_M
    east = k * cos_lat * math.sin(lon - lon0) * EARTH_RADIUS_M
    return np.array([east, north, alt_m - home.alt_m])
