"""Frames: the one home for every frame convention in the project.

* The paper's frame (the formation core's, the study's and the emulator physics'): a z-up world
  frame that we fix as **ENU** (x east, y north, z up, REP 103) with a **FLU** body (x forward,
  y left, z up) and ZYX Euler angles (phi, theta, psi), psi measured from east counter-clockwise.
* MAVLink local frames (LOCAL_POSITION_NED, SET_POSITION_TARGET_LOCAL_NED): **NED** (x north,
  y east, z down) with an **FRD** body; ATTITUDE angles are ZYX Euler of FRD in NED, yaw from
  north clockwise.

ENU <-> NED swaps x and y and negates z; FLU <-> FRD negates y and z. Then for Euler angles
phi_ned = phi_enu, theta_ned = -theta_enu, psi_ned = pi/2 - psi_enu, and for Euler-angle rates
the same signs. Each mapping is an involution, so one function serves both directions.

Geodetic positions go to a local NED offset with PX4's azimuthal-equidistant projection
(``map_projection_project`` in PX4's geo library), so a GCS places vehicles with their own local
origins in one shared frame the way PX4 itself would.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

EARTH_RADIUS_M = 6371000.0

FloatArray = NDArray[np.float64]


def enu_ned(v: ArrayLike) -> FloatArray:
    """ENU <-> NED for positions, velocities, accelerations (..., 3): (x, y, z) -> (y, x, -z)."""
    a = np.asarray(v, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def wrap_pi(angle: FloatArray) -> FloatArray:
    """Angle(s) wrapped to [-pi, pi): the one definition (compiled code uses it compiled, as
    ``sim.model.attitude.wrap``)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def euler_enu_ned(euler: ArrayLike) -> FloatArray:
    """ZYX Euler (phi, theta, psi) of FLU-in-ENU <-> FRD-in-NED, (..., 3)."""
    e = np.asarray(euler, dtype=float)
    return np.stack([e[..., 0], -e[..., 1], wrap_pi(np.pi / 2 - e[..., 2])], axis=-1)


def body_rates_flu_frd(rates: ArrayLike) -> FloatArray:
    """Body angular rates (p, q, r) FLU <-> FRD, (..., 3)."""
    r = np.asarray(rates, dtype=float)
    return np.stack([r[..., 0], -r[..., 1], -r[..., 2]], axis=-1)


def euler_to_quaternion(euler: ArrayLike) -> FloatArray:
    """ZYX Euler (phi, theta, psi) -> unit quaternion (w, x, y, z), (..., 4), same frame pair."""
    e = np.asarray(euler, dtype=float)
    cr, sr = np.cos(e[..., 0] / 2), np.sin(e[..., 0] / 2)
    cp, sp = np.cos(e[..., 1] / 2), np.sin(e[..., 1] / 2)
    cy, sy = np.cos(e[..., 2] / 2), np.sin(e[..., 2] / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quaternion_to_euler(q: ArrayLike) -> FloatArray:
    """Unit quaternion (w, x, y, z) -> ZYX Euler (phi, theta, psi), (..., 3)."""
    a = np.asarray(q, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    w, x, y, z = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([phi, theta, psi], axis=-1)


def geodetic_to_ned(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, ref: tuple[float, float, float]
) -> FloatArray:
    """(lat, lon, alt) -> NED offset (m) from ``ref`` = (lat, lon, alt), PX4's projection."""
    lat0, lon0 = np.radians(ref[0]), np.radians(ref[1])
    lat, lon = np.radians(np.asarray(lat_deg, float)), np.radians(np.asarray(lon_deg, float))
    cos_c = np.clip(
        np.sin(lat0) * np.sin(lat) + np.cos(lat0) * np.cos(lat) * np.cos(lon - lon0), -1.0, 1.0
    )
    c = np.arccos(cos_c)
    k = np.where(c > 0, c / np.where(np.sin(c) == 0, 1.0, np.sin(c)), 1.0)
    north = k * (np.cos(lat0) * np.sin(lat) - np.sin(lat0) * np.cos(lat) * np.cos(lon - lon0))
    east = k * np.cos(lat) * np.sin(lon - lon0)
    down = ref[2] - np.asarray(alt_m, float)
    return np.stack([north * EARTH_RADIUS_M, east * EARTH_RADIUS_M, down], axis=-1)


def ned_to_geodetic(
    ned: ArrayLike, ref: tuple[float, float, float]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """NED offset (m) from ``ref`` -> (lat, lon, alt), inverse of :func:`geodetic_to_ned`."""
    n = np.asarray(ned, float)
    x, y = n[..., 0] / EARTH_RADIUS_M, n[..., 1] / EARTH_RADIUS_M
    lat0, lon0 = np.radians(ref[0]), np.radians(ref[1])
    c = np.hypot(x, y)
    sin_c, cos_c = np.sin(c), np.cos(c)
    safe_c = np.where(c > 0, c, 1.0)
    lat = np.where(c > 0, np.arcsin(cos_c * np.sin(lat0) + x * sin_c * np.cos(lat0) / safe_c), lat0)
    lon = np.where(
        c > 0,
        lon0 + np.arctan2(y * sin_c, c * np.cos(lat0) * cos_c - x * np.sin(lat0) * sin_c),
        lon0,
    )
    return np.degrees(lat), np.degrees(lon), ref[2] - n[..., 2]


def euler_rates_to_body_rates(euler: ArrayLike, rates: ArrayLike) -> FloatArray:
    """ZYX Euler-angle rates -> body angular rates (p, q, r) in the same frame pair, (..., 3):
    p = phi' - psi' sin(theta), q = theta' cos(phi) + psi' sin(phi) cos(theta),
    r = -theta' sin(phi) + psi' cos(phi) cos(theta)."""
    e = np.asarray(euler, dtype=float)
    d = np.asarray(rates, dtype=float)
    sphi, cphi = np.sin(e[..., 0]), np.cos(e[..., 0])
    sth, cth = np.sin(e[..., 1]), np.cos(e[..., 1])
    return np.stack(
        [
            d[..., 0] - d[..., 2] * sth,
            d[..., 1] * cphi + d[..., 2] * sphi * cth,
            -d[..., 1] * sphi + d[..., 2] * cphi * cth,
        ],
        axis=-1,
    )
