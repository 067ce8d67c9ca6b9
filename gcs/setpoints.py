"""Formation commands -> safe PX4 offboard setpoints, one vehicle's own local NED frame each.

The safety layer runs on the whole fleet in the shared ENU frame before anything is encoded:

* **geofence box**: a vehicle outside the mission's box gets a PD pull back to the nearest point
  inside it instead of the law's command;
* **minimum separation**: two active vehicles closer than ``min_separation_m`` raise an alarm and,
  with ``hold_on_separation``, both brake to a stop (a = -k_d v);
* **tilt and thrust**: the thrust vector f = a + g e_z keeps its vertical part within
  [min, max] thrust-to-weight and its horizontal part within f_z tan(max_tilt) (vertical first,
  with PX4's MPC_THR_XY_MARG share of the maximum thrust kept for the horizontal part).

Encoding (PX4 1.17, FACTS.md):

* ``acceleration``: SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, type_mask 2111 (accel and
  yaw only). PX4 flies it as pure feed-forward: thrust and tilt from the acceleration, no position
  or velocity loop of its own, so the GCS law closes every loop.
* ``velocity``: the same message with type_mask 2503 and v_sp = v + a / K_vel, K_vel PX4's
  velocity-loop P gains (MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC): PX4's own PID then produces about the
  law's acceleration.
* ``attitude``: SET_ATTITUDE_TARGET with the desired attitude as an FRD-in-NED quaternion (via
  :mod:`gcs.frames`) and thrust normalised with the vehicle's hover thrust,
  ``T = U1 / (m g) * MPC_THR_HOVER`` (PX4 hovers at MPC_THR_HOVER, 0.496 +/- 0.009 measured).

Accelerations and attitudes do not depend on where a local origin is, so the same values go to
every vehicle's own local frame; only positions need :mod:`gcs.placement`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs import frames, law, px4

CommandKind = Literal["attitude", "acceleration", "velocity"]
COMMAND_KINDS: tuple[CommandKind, ...] = ("attitude", "acceleration", "velocity")

# PD gains of the fence pull-back and of the separation brake (1/s^2, 1/s): critically damped
# with a 1 s time constant, gentle enough for any multirotor.
FENCE_KP = 1.0
FENCE_KD = 2.0
BRAKE_KD = 2.0
# On the ground, before and after take-off: ask for half the weight, so PX4's land detector keeps
# the vehicle landed (no take-off intent) while it accepts the stream.
GROUND_IDLE_FRACTION = 0.5


@dataclass(frozen=True)
class SafetyLimits:
    """The mission's ``[limits]`` as the safety layer uses them."""

    max_tilt_rad: float
    min_thrust_to_weight: float
    max_thrust_to_weight: float
    fence_min: np.ndarray
    fence_max: np.ndarray
    min_separation_m: float
    hold_on_separation: bool

    @classmethod
    def from_mission(cls, limits: object) -> SafetyLimits:
        return cls(
            max_tilt_rad=float(np.radians(limits.max_tilt_deg)),  # type: ignore[attr-defined]
            min_thrust_to_weight=float(limits.min_thrust_to_weight),  # type: ignore[attr-defined]
            max_thrust_to_weight=float(limits.max_thrust_to_weight),  # type: ignore[attr-defined]
            fence_min=np.asarray(limits.geofence_min_m, dtype=float),  # type: ignore[attr-defined]
            fence_max=np.asarray(limits.geofence_max_m, dtype=float),  # type: ignore[attr-defined]
            min_separation_m=float(limits.min_separation_m),  # type: ignore[attr-defined]
            hold_on_separation=bool(limits.hold_on_separation),  # type: ignore[attr-defined]
        )


class Safe(NamedTuple):
    """The fleet's accelerations after the safety layer, and what it did, per vehicle."""

    accel: np.ndarray  # (3, N) ENU, gravity excluded
    changed: np.ndarray  # (N,) the law's command was replaced or clipped
    outside_fence: np.ndarray  # (N,)
    too_close: np.ndarray  # (N,)
    min_distance_m: float


def limit_thrust_vector(accel: np.ndarray, g: float, lim: SafetyLimits) -> np.ndarray:
    """Clip accelerations (3, N) so thrust and tilt stay within the limits.

    PX4's allocation (PositionControl, MPC_THR_XY_MARG): vertical first, but up to a margin of
    the maximum thrust stays reserved for the horizontal part, so a saturated climb still steers.
    """
    return law.limit_thrust_vectors(
        np.ascontiguousarray(accel, dtype=float),
        g,
        lim.min_thrust_to_weight * g,
        lim.max_thrust_to_weight * g,
        lim.max_tilt_rad,
        px4.PARAM_DEFAULTS["MPC_THR_XY_MARG"][1],
    )


def separation(p: np.ndarray, active: np.ndarray, min_sep: float) -> tuple[np.ndarray, float]:
    """(too_close (N,), smallest distance between active vehicles) for positions (3, N)."""
    n = p.shape[1]
    d = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=0)
    mask = np.outer(active, active) & ~np.eye(n, dtype=bool)
    d = np.where(mask, d, np.inf)
    close = np.any(d < min_sep, axis=1)
    return close, float(d.min()) if n > 1 else float("inf")


def make_safe(
    accel: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    active: np.ndarray,
    g: float,
    lim: SafetyLimits,
) -> Safe:
    """The safety layer over the fleet (shared ENU frame): fence, separation, tilt and thrust."""
    a = np.array(accel, dtype=float, copy=True)
    inside = np.clip(p, lim.fence_min[:, None], lim.fence_max[:, None])
    outside = np.any(np.abs(inside - p) > 0.0, axis=0) & active
    a[:, outside] = FENCE_KP * (inside - p)[:, outside] - FENCE_KD * v[:, outside]
    close, dmin = separation(p, active, lim.min_separation_m)
    if lim.hold_on_separation:
        hold = close & ~outside
        a[:, hold] = -BRAKE_KD * v[:, hold]
    limited = limit_thrust_vector(a, g, lim)
    changed = (
        outside | (close & lim.hold_on_separation) | np.any(np.abs(limited - accel) > 1e-9, axis=0)
    )
    return Safe(limited, changed, outside, close, dmin)


def accel_to_attitude(
    accel: np.ndarray, yaw: np.ndarray, mass: float, g: float
) -> tuple[np.ndarray, np.ndarray]:
    """Attitude (3, N) ENU/FLU ZYX and thrust U1 (N,) realising accelerations (3, N) at yaw psi.

    Inverts the paper's Eq. 4 translational rows: with u = f / |f|, f = m (a + g e_z),
    ``sin phi = u_x sin psi - u_y cos psi`` and ``tan theta = (u_x cos psi + u_y sin psi) / u_z``.
    """
    f = mass * (accel + np.array([[0.0], [0.0], [g]]))
    u1 = np.linalg.norm(f, axis=0)
    u = f / np.where(u1 > 0, u1, 1.0)
    s, c = np.sin(yaw), np.cos(yaw)
    phi = np.arcsin(np.clip(u[0] * s - u[1] * c, -1.0, 1.0))
    theta = np.arctan2(u[0] * c + u[1] * s, u[2])
    return np.stack([phi, theta, yaw]), u1


def normalised_thrust(thrust_n: np.ndarray, mass: float, g: float, hover: np.ndarray) -> np.ndarray:
    """PX4's normalised collective thrust: T = U1 / (m g) * MPC_THR_HOVER, within [0, 1]."""
    return np.clip(np.asarray(thrust_n) / (mass * g) * np.asarray(hover), 0.0, 1.0)


def velocity_gains() -> np.ndarray:
    """PX4's velocity-loop P gains (ENU axes, (3, 1)): acceleration per m/s of velocity error."""
    xy = px4.PARAM_DEFAULTS["MPC_XY_VEL_P_ACC"][1]
    z = px4.PARAM_DEFAULTS["MPC_Z_VEL_P_ACC"][1]
    return np.array([[xy], [xy], [z]])


def encode(
    kind: CommandKind,
    sysids: list[int],
    time_boot_ms: int,
    accel: np.ndarray,
    velocity: np.ndarray,
    attitude: np.ndarray,
    thrust_n: np.ndarray,
    mass: float,
    g: float,
    hover: np.ndarray,
) -> list[mavlink.MAVLink_message]:
    """One setpoint message per vehicle of the chosen kind; inputs (3, N) / (N,) ENU, FLU.

    Frame conversions run once for the fleet (:mod:`gcs.frames`); the loop only builds messages.
    """
    comp = px4.MAV_COMP_ID_AUTOPILOT1
    euler_ned = frames.euler_enu_ned(attitude.T)
    if kind == "attitude":
        q = frames.euler_to_quaternion(euler_ned).tolist()
        thrust = normalised_thrust(thrust_n, mass, g, hover).tolist()
        return [
            mavlink.MAVLink_set_attitude_target_message(
                time_boot_ms,
                sysid,
                comp,
                px4.ATTITUDE_TARGET_IGNORE_RATES,
                q[k],
                0.0,
                0.0,
                0.0,
                thrust[k],
            )
            for k, sysid in enumerate(sysids)
        ]
    zeros = np.zeros((len(sysids), 3))
    if kind == "velocity":
        mask = px4.TYPEMASK_VELOCITY_ONLY
        vel, acc = frames.enu_ned((velocity + accel / velocity_gains()).T), zeros
    else:
        mask = px4.TYPEMASK_ACCEL_ONLY
        vel, acc = zeros, frames.enu_ned(accel.T)
    rows = np.concatenate([vel, acc, euler_ned[:, 2:]], axis=1).tolist()
    return [
        mavlink.MAVLink_set_position_target_local_ned_message(
            time_boot_ms, sysid, comp, px4.MAV_FRAME_LOCAL_NED, mask, 0.0, 0.0, 0.0, *rows[k], 0.0
        )
        for k, sysid in enumerate(sysids)
    ]


def ramp(
    start: np.ndarray, goal: np.ndarray, elapsed: float, speed: float
) -> tuple[np.ndarray, np.ndarray]:
    """(positions, velocities) (3, N) of points moving from ``start`` to ``goal`` in a straight
    line at ``speed``, ``elapsed`` seconds after leaving; they stop at the goal."""
    delta = goal - start
    dist = np.linalg.norm(delta, axis=0)
    unit = delta / np.where(dist > 0, dist, 1.0)
    travelled = np.minimum(elapsed * speed, dist)
    moving = travelled < dist
    return start + unit * travelled, unit * np.where(moving, speed, 0.0)


def position_setpoint(
    sysid: int,
    time_boot_ms: int,
    position_ned: np.ndarray,
    velocity_ned: np.ndarray,
    yaw_ned: float,
) -> mavlink.MAVLink_message:
    """SET_POSITION_TARGET_LOCAL_NED with a position, its velocity feed-forward and yaw, in the
    vehicle's own local frame (type_mask 2496: PX4 runs its position and velocity loops)."""
    p, v = position_ned.tolist(), velocity_ned.tolist()
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms,
        sysid,
        px4.MAV_COMP_ID_AUTOPILOT1,
        px4.MAV_FRAME_LOCAL_NED,
        px4.TYPEMASK_POSITION_VELOCITY,
        *p,
        *v,
        0.0,
        0.0,
        0.0,
        yaw_ned,
        0.0,
    )


def ground_idle_accel(g: float) -> np.ndarray:
    """ENU acceleration asking for GROUND_IDLE_FRACTION of the weight (no take-off intent)."""
    return np.array([0.0, 0.0, (GROUND_IDLE_FRACTION - 1.0) * g])
