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
  :mod:`gcs.core.frames`) and thrust normalised with the vehicle's hover thrust,
  ``T = U1 / (m g) * MPC_THR_HOVER`` (PX4 hovers at MPC_THR_HOVER, 0.496 +/- 0.009 measured).

Accelerations and attitudes do not depend on where a local origin is, so the same values go to
every vehicle's own local frame; only positions need :mod:`gcs.placement`.

Velocity setpoints are clipped to PX4's own limits (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN), as PX4
would clip them. Setpoints are made for the fleet at once, as one
:class:`gcs.mavlink.packer.Batch` (one row per vehicle, the payload as the wire carries it).
Whatever made them, :func:`refusals` checks the encoded rows last: every field finite, thrust
in [0, 1], a unit quaternion, accelerations, velocities and positions within bounds. A refused
setpoint is never sent; :func:`hold` is sent in its place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs import inputs
from gcs.core import frames, law
from gcs.core.jit import jit
from gcs.core.mission import Limits
from gcs.mavlink import packer, px4
from gcs.mavlink.packer import Batch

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
# What the last check lets through: accelerations up to what any multirotor can produce (PX4
# clips to its own tilt and thrust limits anyway), velocities up to PX4's largest velocity limit
# (MPC_XY_VEL_MAX's upper bound is 20 m/s), positions within the plausible local frame.
MAX_ACCEL_SETPOINT_MPS2 = 100.0
MAX_VELOCITY_SETPOINT_MPS = 20.0
QUATERNION_NORM_TOLERANCE = 1e-3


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
    def from_mission(cls, limits: Limits) -> SafetyLimits:
        return cls(
            max_tilt_rad=float(np.radians(limits.max_tilt_deg)),
            min_thrust_to_weight=float(limits.min_thrust_to_weight),
            max_thrust_to_weight=float(limits.max_thrust_to_weight),
            fence_min=np.asarray(limits.geofence_min_m, dtype=float),
            fence_max=np.asarray(limits.geofence_max_m, dtype=float),
            min_separation_m=float(limits.min_separation_m),
            hold_on_separation=bool(limits.hold_on_separation),
        )


class Safe(NamedTuple):
    """The fleet's accelerations after the safety layer, and what it did, per vehicle."""

    accel: np.ndarray  # (3, N) ENU, gravity excluded
    changed: np.ndarray  # (N,) the law's command was replaced or clipped
    outside_fence: np.ndarray  # (N,)
    too_close: np.ndarray  # (N,)
    min_distance_m: float


_DEFAULT = {name: px4.PARAM_DEFAULTS[name][1] for name in px4.READ_PARAMS}


class VehicleParams(NamedTuple):
    """The PX4 parameters the setpoints depend on, one value per vehicle (N,), as each vehicle
    reported them (px4.READ_PARAMS; PX4's defaults until read)."""

    hover: np.ndarray  # MPC_THR_HOVER
    xy_vel_p: np.ndarray  # MPC_XY_VEL_P_ACC
    z_vel_p: np.ndarray  # MPC_Z_VEL_P_ACC
    xy_vel_max: np.ndarray  # MPC_XY_VEL_MAX
    z_vel_max_up: np.ndarray  # MPC_Z_VEL_MAX_UP
    z_vel_max_dn: np.ndarray  # MPC_Z_VEL_MAX_DN

    @classmethod
    def of(cls, values: list[dict[str, float]]) -> VehicleParams:
        """From each vehicle's {name: value} (missing names: PX4's defaults)."""
        return cls(*(np.array([v.get(n, _DEFAULT[n]) for v in values]) for n in _PARAM_NAMES))

    @classmethod
    def of_table(cls, table: dict[str, np.ndarray], which: np.ndarray) -> VehicleParams:
        """The vehicles ``which`` (a mask or indices) of a fleet's ``{name: value per slot}``
        (:meth:`gcs.fleet.Fleet.param_table`)."""
        return cls(*(table[n][which] for n in _PARAM_NAMES))


# VehicleParams' fields, in order.
_PARAM_NAMES = (
    "MPC_THR_HOVER",
    "MPC_XY_VEL_P_ACC",
    "MPC_Z_VEL_P_ACC",
    "MPC_XY_VEL_MAX",
    "MPC_Z_VEL_MAX_UP",
    "MPC_Z_VEL_MAX_DN",
)


def separation(p: np.ndarray, active: np.ndarray, min_sep: float) -> tuple[np.ndarray, float]:
    """(too_close (N,), smallest distance between active vehicles) for positions (3, N)."""
    close, d2min = _separation(np.ascontiguousarray(p, dtype=np.float64), active, float(min_sep))
    return close, float(np.sqrt(d2min))


@jit
def _separation(p: np.ndarray, active: np.ndarray, min_sep: float) -> tuple[np.ndarray, float]:
    # Every pair once, compiled, no (3, N, N) temporaries: 254 vehicles are 32,000 pairs, about
    # 0.1 ms; numpy's broadcast took 2 ms. MAVLink's 254 system ids bound N, so a cell list
    # would not pay for itself (docs/architecture.md). Returns the squared smallest distance.
    n = p.shape[1]
    close = np.zeros(n, dtype=np.bool_)
    d2min = np.inf
    s2 = min_sep * min_sep
    for i in range(n):
        if not active[i]:
            continue
        for j in range(i + 1, n):
            if not active[j]:
                continue
            dx = p[0, i] - p[0, j]
            dy = p[1, i] - p[1, j]
            dz = p[2, i] - p[2, j]
            d2 = dx * dx + dy * dy + dz * dz
            d2min = min(d2min, d2)
            if d2 < s2:
                close[i] = close[j] = True
    return close, d2min


def make_safe(
    accel: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    active: np.ndarray,
    g: float,
    lim: SafetyLimits,
    xy_margin: float = _DEFAULT["MPC_THR_XY_MARG"],
    tilt_max_rad: float | None = None,
    blind: np.ndarray | None = None,
) -> Safe:
    """The safety layer over the fleet (shared ENU frame): fence, separation, tilt and thrust,
    in one compiled call (it was a chain of numpy calls, each costing more than its work at
    8 vehicles); ``tilt_max_rad``: a tilt limit in place of ``lim``'s; the ``blind`` vehicles
    (commanded, their state just gone stale) brake on their last velocity instead.

    Tilt and thrust: PX4's allocation (PositionControl, MPC_THR_XY_MARG = ``xy_margin``),
    vertical first, but up to a margin of the maximum thrust stays reserved for the horizontal
    part, so a saturated climb still steers (:func:`gcs.core.law.limit_thrust`)."""
    f64 = np.float64
    n = np.shape(accel)[1]
    limited, changed, outside, close, d2min = _make_safe(
        np.ascontiguousarray(accel, dtype=f64),
        np.ascontiguousarray(p, dtype=f64),
        np.ascontiguousarray(v, dtype=f64),
        np.ascontiguousarray(active, dtype=np.bool_),
        np.zeros(n, dtype=np.bool_) if blind is None else np.ascontiguousarray(blind, np.bool_),
        np.ascontiguousarray(lim.fence_min, dtype=f64),
        np.ascontiguousarray(lim.fence_max, dtype=f64),
        float(lim.min_separation_m),
        bool(lim.hold_on_separation),
        float(g),
        lim.min_thrust_to_weight * g,
        lim.max_thrust_to_weight * g,
        float(lim.max_tilt_rad if tilt_max_rad is None else tilt_max_rad),
        float(xy_margin),
    )
    return Safe(limited, changed, outside, close, float(np.sqrt(d2min)))


@jit
def _make_safe(
    accel: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    active: np.ndarray,
    blind: np.ndarray,
    fence_min: np.ndarray,
    fence_max: np.ndarray,
    min_sep: float,
    hold_on_separation: bool,
    g: float,
    f_min: float,
    f_max: float,
    tilt_max: float,
    xy_margin: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    # Per vehicle: a blind one brakes on its last velocity; an active one outside the fence is
    # steered back in (PD towards the nearest point inside), one too close to another and
    # inside the fence brakes (if the mission holds on separation); then every column's thrust
    # and tilt are limited (law.limit_thrust).
    n = accel.shape[1]
    close, d2min = _separation(p, active, min_sep)
    outside = np.zeros(n, dtype=np.bool_)
    changed = np.zeros(n, dtype=np.bool_)
    limited = np.empty((3, n))
    inside = np.empty(3)
    for i in range(n):
        a0, a1, a2 = accel[0, i], accel[1, i], accel[2, i]
        if active[i]:
            for k in range(3):
                x = p[k, i]
                c = fence_min[k] if x < fence_min[k] else x  # NaN stays NaN, as np.clip
                inside[k] = fence_max[k] if c > fence_max[k] else c
                outside[i] |= abs(inside[k] - x) > 0.0
        brake = blind[i] or (hold_on_separation and close[i] and not outside[i])
        if brake:
            a0, a1, a2 = -BRAKE_KD * v[0, i], -BRAKE_KD * v[1, i], -BRAKE_KD * v[2, i]
        elif outside[i]:
            a0 = FENCE_KP * (inside[0] - p[0, i]) - FENCE_KD * v[0, i]
            a1 = FENCE_KP * (inside[1] - p[1, i]) - FENCE_KD * v[1, i]
            a2 = FENCE_KP * (inside[2] - p[2, i]) - FENCE_KD * v[2, i]
        x0, x1, x2 = law.limit_thrust(a0, a1, a2, g, f_min, f_max, tilt_max, xy_margin)
        limited[0, i], limited[1, i], limited[2, i] = x0, x1, x2
        changed[i] = (
            brake
            or outside[i]
            or (close[i] and hold_on_separation)
            or abs(x0 - accel[0, i]) > 1e-9
            or abs(x1 - accel[1, i]) > 1e-9
            or abs(x2 - accel[2, i]) > 1e-9
        )
    return limited, changed, outside, close, d2min


class Guarded(NamedTuple):
    """What the safety layer lets out in one tick: per vehicle in ``mask`` its acceleration,
    attitude and thrust U1 (ENU, FLU; shared frame), and the operator's alarm lines."""

    accel: np.ndarray  # (3, N)
    attitude: np.ndarray  # (3, N)
    thrust_n: np.ndarray  # (N,)
    mask: np.ndarray  # (N,) who gets a setpoint: the active and the braking blind
    alarms: list[str]


@dataclass
class Guard:
    """The safety layer over a flight, with the state its alarms need: whether the separation
    alarm is raised, who is outside the fence now, and who ever was (the outcome reads it)."""

    limits: SafetyLimits
    mass: float
    g: float
    close: bool = False
    outside: set[int] = field(default_factory=set)
    breached: set[int] = field(default_factory=set)

    def apply(
        self,
        accel: np.ndarray,
        p: np.ndarray,
        v: np.ndarray,
        active: np.ndarray,
        blind: np.ndarray,
        law: tuple[np.ndarray, np.ndarray] | None,
        yaw: np.ndarray,
        tilt_max_rad: float | None = None,
        xy_margin: float = _DEFAULT["MPC_THR_XY_MARG"],
    ) -> Guarded:
        """The law's ``accel`` (3, N) made safe (fence, separation, tilt and thrust) for the
        ``active`` vehicles at states ``p``, ``v`` (finite); the ``blind`` ones (commanded, state
        just gone stale) brake on their last velocity instead. The attitude and thrust sent are
        the law's own ``law`` = (attitude (3, N), U1 (N,)) where the safety layer left its
        command alone, else the inversion of the acceleration at ``yaw``. ``tilt_max_rad`` and
        ``xy_margin`` are the vehicles' own MPC_TILTMAX_AIR and MPC_THR_XY_MARG: the tilt
        commanded never exceeds what PX4 would fly."""
        limits = self.limits
        tilt = limits.max_tilt_rad
        if tilt_max_rad is not None and tilt_max_rad < tilt:  # NaN: the mission's
            tilt = tilt_max_rad
        safe = make_safe(accel, p, v, active, self.g, limits, xy_margin, tilt, blind)
        alarms: list[str] = []
        close = bool((safe.too_close & active).any())
        if close != self.close:
            self.close = close
            hold = " (holding)" if self.limits.hold_on_separation else ""
            alarms.append(
                f"SEPARATION ALARM: {safe.min_distance_m:.2f} m < "
                f"{self.limits.min_separation_m:g} m{hold}"
                if close
                else "separation restored"
            )
        outside_now = safe.outside_fence & active
        if self.outside or outside_now.any():
            outside = set(np.flatnonzero(outside_now).tolist())
            alarms += [
                f"GEOFENCE: slot {k} outside the box, pulling it back"
                for k in sorted(outside - self.outside)
            ]
            alarms += [
                f"GEOFENCE: slot {k} back inside the box" for k in sorted(self.outside - outside)
            ]
            self.outside = outside
            self.breached |= outside
        n = safe.accel.shape[1]
        law_attitude, law_u1 = (np.full((3, n), np.nan), np.full(n, np.nan)) if law is None else law
        attitude, thrust = _attitude_and_thrust(
            safe.accel,
            safe.changed,
            _yaws(yaw, n),
            np.ascontiguousarray(law_attitude, dtype=np.float64),
            np.ascontiguousarray(law_u1, dtype=np.float64),
            float(self.mass),
            float(self.g),
        )
        return Guarded(safe.accel, attitude, thrust, active | blind, alarms)


@jit
def _attitude_and_thrust(
    accel: np.ndarray,
    changed: np.ndarray,
    yaw: np.ndarray,
    law_attitude: np.ndarray,
    law_u1: np.ndarray,
    mass: float,
    g: float,
) -> tuple[np.ndarray, np.ndarray]:
    # Each column inverted to attitude and thrust; where the safety layer left the law's
    # command alone, the law's own finite attitude and U1 are kept instead.
    n = accel.shape[1]
    attitude = np.empty((3, n))
    thrust = np.empty(n)
    for i in range(n):
        phi, theta, u1 = _inverted(accel[0, i], accel[1, i], accel[2, i], yaw[i], mass, g)
        for k, value in enumerate((phi, theta, yaw[i])):
            own = law_attitude[k, i]
            attitude[k, i] = own if not changed[i] and np.isfinite(own) else value
        thrust[i] = law_u1[i] if not changed[i] and np.isfinite(law_u1[i]) else u1
    return attitude, thrust


def accel_to_attitude(
    accel: np.ndarray, yaw: np.ndarray, mass: float, g: float
) -> tuple[np.ndarray, np.ndarray]:
    """Attitude (3, N) ENU/FLU ZYX and thrust U1 (N,) realising accelerations (3, N) at yaw psi:
    the thrust vector f = m (a + g e_z) inverted by :func:`gcs.core.law.tilt_angles` (Eqs.
    20-21 for a unit thrust direction), the one inversion of the project (:func:`_inverted`)."""
    a = np.ascontiguousarray(accel, dtype=np.float64)
    n = a.shape[1]
    none = np.full((3, n), np.nan)  # no law's own attitude: every column inverted
    return _attitude_and_thrust(
        a, np.ones(n, dtype=np.bool_), _yaws(yaw, n), none, none[0], float(mass), float(g)
    )


def _yaws(yaw: np.ndarray | float, n: int) -> np.ndarray:
    """``yaw`` (N,) or one for all as a new writable array: the kernels' one signature (a
    read-only view, as broadcast_to gives, would compile them again mid-flight)."""
    out = np.empty(n)
    out[:] = yaw
    return out


@jit
def _inverted(
    a0: float, a1: float, a2: float, yaw: float, mass: float, g: float
) -> tuple[float, float, float]:
    # (roll, pitch, |f|) of f = m (a + g e_z). "+ 0.0" as numpy's broadcast sum adds it: a -0.0
    # becomes +0.0, and atan2(-0.0, x < 0) is -pi where atan2(+0.0, x < 0) is pi.
    f0, f1, f2 = mass * (a0 + 0.0), mass * (a1 + 0.0), mass * (a2 + g)
    phi, theta = law.tilt_angles(f0, f1, f2, yaw)
    return phi, theta, math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)


def normalised_thrust(thrust_n: np.ndarray, mass: float, g: float, hover: np.ndarray) -> np.ndarray:
    """PX4's normalised collective thrust: T = U1 / (m g) * MPC_THR_HOVER, within [0, 1]."""
    return np.clip(np.asarray(thrust_n) / (mass * g) * np.asarray(hover), 0.0, 1.0)


def limit_velocity(
    velocity: np.ndarray,
    xy_max: np.ndarray | float = _DEFAULT["MPC_XY_VEL_MAX"],
    up: np.ndarray | float = _DEFAULT["MPC_Z_VEL_MAX_UP"],
    down: np.ndarray | float = _DEFAULT["MPC_Z_VEL_MAX_DN"],
) -> np.ndarray:
    """Velocities (3, N) ENU within MPC_XY_VEL_MAX (horizontal norm) and MPC_Z_VEL_MAX_UP /
    MPC_Z_VEL_MAX_DN (vertical), per vehicle ((N,) or one for all), as PX4 limits its velocity
    setpoints."""
    out = np.array(velocity, dtype=float, copy=True)
    speed = np.linalg.norm(out[:2], axis=0)
    out[:2] *= np.minimum(1.0, xy_max / np.where(speed > 0, speed, 1.0))
    out[2] = np.clip(out[2], -down, up)
    return out


def velocity_gains(
    xy: np.ndarray | float = _DEFAULT["MPC_XY_VEL_P_ACC"],
    z: np.ndarray | float = _DEFAULT["MPC_Z_VEL_P_ACC"],
) -> np.ndarray:
    """PX4's velocity-loop P gains MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC on the ENU axes, (3, N) or
    (3, 1): acceleration per m/s of velocity error."""
    xy, z = np.atleast_1d(xy), np.atleast_1d(z)
    return np.stack([xy, xy, z]).astype(float)


SET_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
SET_ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET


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
    params: VehicleParams | None = None,
) -> Batch:
    """One setpoint per vehicle of the chosen kind, as one :class:`gcs.mavlink.packer.Batch`;
    inputs (3, N) / (N,) ENU, FLU; ``params`` the vehicles' own velocity gains and limits (PX4's
    defaults without). Frame conversions run once for the fleet (:mod:`gcs.core.frames`)."""
    euler_ned = frames.euler_enu_ned(attitude.T)
    if kind == "attitude":
        return _attitude_target(
            sysids,
            time_boot_ms,
            frames.euler_to_quaternion(euler_ned),
            normalised_thrust(thrust_n, mass, g, hover),
        )
    zeros = np.zeros((len(sysids), 3))
    if kind == "velocity":
        if params is None:
            v_sp = limit_velocity(velocity + accel / velocity_gains())
        else:
            gains = velocity_gains(params.xy_vel_p, params.z_vel_p)
            v_sp = limit_velocity(
                velocity + accel / gains,
                params.xy_vel_max,
                params.z_vel_max_up,
                params.z_vel_max_dn,
            )
        return _position_target(
            sysids,
            time_boot_ms,
            px4.TYPEMASK_VELOCITY_ONLY,
            zeros,
            frames.enu_ned(v_sp.T),
            zeros,
            euler_ned[:, 2],
        )
    return _position_target(
        sysids,
        time_boot_ms,
        px4.TYPEMASK_ACCEL_ONLY,
        zeros,
        zeros,
        frames.enu_ned(accel.T),
        euler_ned[:, 2],
    )


def _attitude_target(
    sysids: list[int] | np.ndarray, time_boot_ms: int, q: np.ndarray, thrust: np.ndarray
) -> Batch:
    """SET_ATTITUDE_TARGET rows: quaternions (N, 4) FRD in NED, normalised thrusts (N,)."""
    rows = packer.rows(SET_ATTITUDE_TARGET, len(sysids))
    rows["time_boot_ms"] = time_boot_ms
    rows["target_system"] = sysids
    rows["target_component"] = px4.MAV_COMP_ID_AUTOPILOT1
    rows["type_mask"] = px4.ATTITUDE_TARGET_IGNORE_RATES
    with np.errstate(over="ignore", invalid="ignore"):  # beyond float32: inf, refused as sent
        rows["q"] = q
        rows["thrust"] = thrust
    return Batch(SET_ATTITUDE_TARGET, rows)


def _position_target(
    sysids: list[int] | np.ndarray,
    time_boot_ms: int,
    type_mask: int,
    position: np.ndarray,
    velocity: np.ndarray,
    accel: np.ndarray,
    yaw: np.ndarray,
) -> Batch:
    """SET_POSITION_TARGET_LOCAL_NED rows in MAV_FRAME_LOCAL_NED: (N, 3) NED positions,
    velocities and accelerations, (N,) yaws; ``type_mask`` says which PX4 flies."""
    rows = packer.rows(SET_POSITION_TARGET_LOCAL_NED, len(sysids))
    rows["time_boot_ms"] = time_boot_ms
    rows["target_system"] = sysids
    rows["target_component"] = px4.MAV_COMP_ID_AUTOPILOT1
    rows["coordinate_frame"] = px4.MAV_FRAME_LOCAL_NED
    rows["type_mask"] = type_mask
    with np.errstate(over="ignore", invalid="ignore"):  # beyond float32: inf, refused as sent
        for names, values in (
            (("x", "y", "z"), position),
            (("vx", "vy", "vz"), velocity),
            (("afx", "afy", "afz"), accel),
        ):
            for axis, name in enumerate(names):
                rows[name] = values[:, axis]
        rows["yaw"] = yaw
    return Batch(SET_POSITION_TARGET_LOCAL_NED, rows)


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


def position_setpoints(
    sysids: list[int],
    time_boot_ms: int,
    position_ned: np.ndarray,
    velocity_ned: np.ndarray,
    yaw_ned: np.ndarray,
) -> Batch:
    """SET_POSITION_TARGET_LOCAL_NED with positions, their velocity feed-forward and yaws (N, 3)
    / (N,), each in its vehicle's own local frame (type_mask 2496: PX4 runs its position and
    velocity loops)."""
    zeros = np.zeros((len(sysids), 3))
    return _position_target(
        sysids,
        time_boot_ms,
        px4.TYPEMASK_POSITION_VELOCITY,
        position_ned,
        velocity_ned,
        zeros,
        yaw_ned,
    )


def ground_idle_accel(g: float) -> np.ndarray:
    """ENU acceleration asking for GROUND_IDLE_FRACTION of the weight (no take-off intent)."""
    return np.array([0.0, 0.0, (GROUND_IDLE_FRACTION - 1.0) * g])


# Why a setpoint is refused, by code (0: it is not).
REFUSALS: tuple[str | None, ...] = (
    None,
    "non-finite attitude setpoint",
    "attitude quaternion not of unit norm",
    "thrust outside [0, 1]",
    "non-finite position setpoint",
    "position setpoint out of range",
    "velocity setpoint out of range",
    "acceleration setpoint out of range",
    "yaw setpoint out of range",
)


def refusals(batch: Batch) -> np.ndarray:
    """Per row of ``batch``, as encoded (float32), the code in :data:`REFUSALS` of why it must
    not go out (the first check it fails, in that order), 0 if it may: every field finite,
    thrust in [0, 1], a unit quaternion, what PX4 is to fly within bounds. One compiled pass
    over the packed rows as they are (it was some forty numpy calls a tick)."""
    if batch.msgid == SET_ATTITUDE_TARGET:
        return _attitude_refusals(batch.rows)
    if batch.msgid == SET_POSITION_TARGET_LOCAL_NED:
        return _position_refusals(
            batch.rows,
            inputs.MAX_POSITION_M,
            MAX_VELOCITY_SETPOINT_MPS,
            MAX_ACCEL_SETPOINT_MPS2,
            _TWO_PI_F32,
        )
    return np.zeros(len(batch.rows), dtype=np.int64)


# The yaw bound as float32 holds it: the check compares the float32 field with it, as sent.
_TWO_PI_F32 = float(np.float32(2 * math.pi))


@jit
def _attitude_refusals(rows: np.ndarray) -> np.ndarray:
    # Codes 1-3 of REFUSALS; every value widened to float64 first (numba's float() of a float32
    # stays float32: a norm in single precision differed from numpy's at the tolerance).
    codes = np.zeros(rows.shape[0], dtype=np.int64)
    for i in range(rows.shape[0]):
        row = rows[i]
        q = row["q"]
        q0, q1, q2, q3 = np.float64(q[0]), np.float64(q[1]), np.float64(q[2]), np.float64(q[3])
        thrust = np.float64(row["thrust"])
        finite = (
            np.isfinite(q0)
            and np.isfinite(q1)
            and np.isfinite(q2)
            and np.isfinite(q3)
            and np.isfinite(np.float64(row["body_roll_rate"]))
            and np.isfinite(np.float64(row["body_pitch_rate"]))
            and np.isfinite(np.float64(row["body_yaw_rate"]))
            and np.isfinite(thrust)
        )
        if not finite:
            codes[i] = 1
        elif (
            abs(math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3) - 1.0) > QUATERNION_NORM_TOLERANCE
        ):
            codes[i] = 2
        elif not (thrust >= 0.0 and thrust <= 1.0):
            codes[i] = 3
    return codes


@jit
def _position_refusals(
    rows: np.ndarray, max_position: float, max_velocity: float, max_accel: float, max_yaw: float
) -> np.ndarray:
    # Codes 4-8 of REFUSALS: a bound is checked only where type_mask says PX4 flies the field.
    codes = np.zeros(rows.shape[0], dtype=np.int64)
    for i in range(rows.shape[0]):
        row = rows[i]
        x, y, z = np.float64(row["x"]), np.float64(row["y"]), np.float64(row["z"])
        vx, vy, vz = np.float64(row["vx"]), np.float64(row["vy"]), np.float64(row["vz"])
        ax, ay, az = np.float64(row["afx"]), np.float64(row["afy"]), np.float64(row["afz"])
        yaw = np.float64(row["yaw"])
        mask = int(row["type_mask"])
        finite = True
        for value in (x, y, z, vx, vy, vz, ax, ay, az, yaw):
            finite = finite and np.isfinite(value)
        if not finite:
            codes[i] = 4
        elif mask & px4.TYPEMASK_POSITION == 0 and max(abs(x), abs(y), abs(z)) > max_position:
            codes[i] = 5
        elif (
            mask & px4.TYPEMASK_VELOCITY == 0
            and math.sqrt(vx * vx + vy * vy + vz * vz) > max_velocity
        ):
            codes[i] = 6
        elif (
            mask & px4.TYPEMASK_ACCELERATION == 0
            and math.sqrt(ax * ax + ay * ay + az * az) > max_accel
        ):
            codes[i] = 7
        elif abs(yaw) > max_yaw:
            codes[i] = 8
    return codes


def refusal(msg: mavlink.MAVLink_message) -> str | None:
    """Why an encoded setpoint must not go out (:func:`refusals` of one message), or None."""
    return REFUSALS[int(refusals(packer.batch_of(msg))[0])]


def hold(
    kind: CommandKind, sysids: list[int], time_boot_ms: int, hover: np.ndarray | float
) -> Batch:
    """What vehicles get instead of refused setpoints: level at their hover thrust (attitude),
    zero acceleration (PX4 hovers on its thrust estimate) or zero velocity (PX4 brakes)."""
    n = len(sysids)
    if kind == "attitude":
        level = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        return _attitude_target(sysids, time_boot_ms, level, np.broadcast_to(hover, (n,)))
    mask = px4.TYPEMASK_VELOCITY_ONLY if kind == "velocity" else px4.TYPEMASK_ACCEL_ONLY
    zeros = np.zeros((n, 3))
    return _position_target(sysids, time_boot_ms, mask, zeros, zeros, zeros, np.zeros(n))
