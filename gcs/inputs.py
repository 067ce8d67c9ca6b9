"""What the ground station takes from the wire: the bounds every value it reads must meet.

A MAVLink packet that parses and passes its CRC (and its signature, on a signed link) can still
carry anything: NaN, 1e30, a latitude of 214 degrees, a position 90 m from the last one 20 ms
ago. Nothing from a vehicle is used before it passes these checks; a value that fails is counted
per vehicle and kind (:class:`gcs.vehicle.Vehicle` ``rejected``) and dropped, the message with it.
The bounds are generous for any multirotor PX4 flies and tight enough that nothing past them can
drive the law or the safety layer into overflow. docs/security.md lists them.

Each check returns None for a plausible value, else the rejection kind (a short fixed string:
the counters stay bounded whatever arrives). A burst of hot states is screened by the same
checks compiled (gcs.states.StateTable.take); what that screen refuses comes here, one value
at a time, to be named.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from gcs.mavlink import px4

# Local positions: any vehicle of a formation is within this of its own local origin (the
# largest geofence the mission schema takes is 1e5 m, and EKF origins sit where a vehicle booted).
# A flight bounds them tighter: its geofence plus FENCE_MARGIN_M (position_bound).
MAX_POSITION_M = 2.0e5
FENCE_MARGIN_M = 1000.0
# Speeds: PX4's MPC_XY_VEL_MAX is 12 m/s by default, 20 m/s is its upper bound; racing quads reach
# 40 m/s. Past this a velocity is not a multirotor's.
MAX_SPEED_MPS = 50.0
# Between two samples a vehicle moves at most MAX_SPEED_MPS times the gap, plus what an EKF reset
# moves its estimate by (PX4 resets on a GPS glitch by metres).
MAX_RESET_M = 5.0
# A jump that persists: after this many consecutive samples that agree with each other but not
# with the last accepted state, the estimate really moved (an EKF reset); the new one is taken.
JUMP_CONFIRM_SAMPLES = 10
# Euler angles: roll and yaw within [-pi, pi], pitch within [-pi/2, pi/2] (MAVLink's ATTITUDE),
# with room for float rounding.
ANGLE_SLACK_RAD = 1e-3
# PX4's documented range of MPC_THR_HOVER (mc_pos_control_params.c: min 0.1, max 0.8).
HOVER_THRUST_RANGE = px4.READ_PARAMS["MPC_THR_HOVER"]
# Geodetic altitudes of a local origin: below the Dead Sea shore to above any multirotor's ceiling.
ALTITUDE_RANGE_M = (-1000.0, 10000.0)
# STATUSTEXT lines a vehicle keeps (the last ones are what a failure message quotes).
STATUSTEXTS_KEPT = 32


def _finite(values: Iterable[float]) -> bool:
    return all(map(math.isfinite, values))


def position_bound(fence_min: Iterable[float], fence_max: Iterable[float]) -> float:
    """The largest local coordinate a vehicle of a mission with this geofence may report: the
    fence's reach plus FENCE_MARGIN_M (local origins sit inside the fence, where vehicles boot)."""
    reach = max(abs(x) for x in (*fence_min, *fence_max))
    return min(MAX_POSITION_M, reach + FENCE_MARGIN_M)


def local_state(
    position: tuple[float, float, float],
    velocity: tuple[float, float, float],
    bound_m: float = MAX_POSITION_M,
) -> str | None:
    """LOCAL_POSITION_NED's x, y, z and vx, vy, vz; coordinates within ``bound_m``."""
    if not _finite(position) or not _finite(velocity):
        return "non-finite local position"
    x, y, z = position
    if abs(x) > bound_m or abs(y) > bound_m or abs(z) > bound_m:
        return "local position out of range"
    if math.hypot(*velocity) > MAX_SPEED_MPS:
        return "speed out of range"
    return None


def reachable(
    previous: tuple[float, ...], position: tuple[float, ...], elapsed_s: float
) -> str | None:
    """A new position given the last accepted one ``elapsed_s`` earlier: no further than a
    multirotor can fly in the time, plus an estimator reset."""
    distance = math.dist(previous, position)
    if distance > MAX_SPEED_MPS * max(elapsed_s, 0.0) + MAX_RESET_M:
        return "implausible jump"
    return None


def attitude(roll: float, pitch: float, yaw: float) -> str | None:
    """ATTITUDE's Euler angles (rad)."""
    if not _finite((roll, pitch, yaw)):
        return "non-finite attitude"
    half = math.pi / 2 + ANGLE_SLACK_RAD
    if abs(roll) > math.pi + ANGLE_SLACK_RAD or abs(yaw) > math.pi + ANGLE_SLACK_RAD:
        return "attitude out of range"
    if abs(pitch) > half:
        return "attitude out of range"
    return None


def geodetic(lat_deg: float, lon_deg: float, alt_m: float) -> str | None:
    """A latitude, longitude and altitude (degrees, metres)."""
    if not _finite((lat_deg, lon_deg, alt_m)):
        return "non-finite geodetic position"
    low, high = ALTITUDE_RANGE_M
    if abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0 or not low <= alt_m <= high:
        return "geodetic position out of range"
    return None


def hover_thrust(value: float) -> str | None:
    """MPC_THR_HOVER as a vehicle reports it."""
    low, high = HOVER_THRUST_RANGE
    if not math.isfinite(value) or not low <= value <= high:
        return "hover thrust out of range"
    return None


def parameter(name: str, value: float) -> str | None:
    """One of px4.READ_PARAMS as a vehicle reports it: within PX4's documented bounds."""
    if name == "MPC_THR_HOVER":
        return hover_thrust(value)
    low, high = px4.READ_PARAMS[name]
    if not math.isfinite(value) or not low <= value <= high:
        return f"{name} out of range"
    return None
