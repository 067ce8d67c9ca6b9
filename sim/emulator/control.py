"""PX4's multicopter position control (PositionControl.cpp), vectorised over vehicles.

All arrays are (3, N) in each vehicle's local NED frame; NaN in a setpoint axis means "not
controlled", exactly as PX4's trajectory_setpoint:

* position loop: vel_sp += MPC_XY_P / MPC_Z_P * (pos_sp - pos) where the position is set
  (``addIfNotNan``), vertical speed limited to MPC_Z_VEL_MAX_UP / _DN, horizontal to
  MPC_XY_VEL_MAX;
* velocity loop: acc_sp += P (vel_sp - vel) + I - D vel_dot where the velocity is set, so an
  acceleration-only setpoint passes through untouched (a pure feed-forward command, measured:
  POSITION_TARGET_LOCAL_NED echoes the acceleration as sent, no position or integral loop);
* acceleration to thrust: body_z = (-a_x, -a_y, g) normalised, tilt limited to MPC_TILTMAX_AIR,
  collective = (a_z hover / g - hover) / cos(tilt), at least MPC_THR_MIN; vertical thrust first
  with an MPC_THR_XY_MARG horizontal margin, total at most MPC_THR_MAX; tracking anti-windup.

The normalised thrust vector ``thr`` maps to physics through the hover thrust (the fleet does
it): |thr| = MPC_THR_HOVER is a force of m g.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from gcs.core.jit import jit
from gcs.mavlink.px4 import DEG
from gcs.mavlink.px4 import ONE_G as G


class PositionGains(NamedTuple):
    """PX4 MPC_* parameters as used by PositionControl, per axis where PX4 has them."""

    pos_p: np.ndarray  # (3, 1)
    vel_p: np.ndarray  # (3, 1)
    vel_i: np.ndarray  # (3, 1)
    vel_d: np.ndarray  # (3, 1)
    vel_max_xy: float
    vel_max_up: float
    vel_max_dn: float
    tilt_max: float  # rad
    thr_min: float
    thr_max: float
    thr_hover: float
    thr_xy_marg: float


class ParamStore(Protocol):
    """A parameter store: ``sim.emulator.params.Params`` or a dict of MPC_* values."""

    def __getitem__(self, name: str, /) -> float: ...


def gains_from_params(p: ParamStore) -> PositionGains:
    """Gains from a parameter store (``sim.emulator.params.Params`` or a dict of MPC_* values)."""
    get = p.__getitem__

    def axes(xy: str, z: str) -> np.ndarray:
        return np.array([[get(xy)], [get(xy)], [get(z)]])

    return PositionGains(
        pos_p=axes("MPC_XY_P", "MPC_Z_P"),
        vel_p=axes("MPC_XY_VEL_P_ACC", "MPC_Z_VEL_P_ACC"),
        vel_i=axes("MPC_XY_VEL_I_ACC", "MPC_Z_VEL_I_ACC"),
        vel_d=axes("MPC_XY_VEL_D_ACC", "MPC_Z_VEL_D_ACC"),
        vel_max_xy=get("MPC_XY_VEL_MAX"),
        vel_max_up=get("MPC_Z_VEL_MAX_UP"),
        vel_max_dn=get("MPC_Z_VEL_MAX_DN"),
        tilt_max=get("MPC_TILTMAX_AIR") * DEG,
        thr_min=get("MPC_THR_MIN"),
        thr_max=get("MPC_THR_MAX"),
        thr_hover=get("MPC_THR_HOVER"),
        thr_xy_marg=get("MPC_THR_XY_MARG"),
    )


@jit
def _add_if_not_nan(setpoint: np.ndarray, addition: np.ndarray) -> np.ndarray:
    """PX4 ControlMath::addIfNotNan: a NaN setpoint takes the addition, a NaN addition leaves
    the setpoint, else both add."""
    return np.where(
        np.isnan(setpoint), addition, np.where(np.isnan(addition), setpoint, setpoint + addition)
    )


@jit
def position_control(
    pos: np.ndarray,
    vel: np.ndarray,
    vel_dot: np.ndarray,
    pos_sp: np.ndarray,
    vel_sp: np.ndarray,
    acc_sp: np.ndarray,
    vel_int: np.ndarray,
    dt: float,
    g: PositionGains,
) -> tuple[np.ndarray, np.ndarray]:
    """One PositionControl::update for all vehicles: (thrust setpoint (3, N), new integral)."""
    # Position loop (P) into the velocity setpoint.
    vel_sp = _add_if_not_nan(vel_sp, g.pos_p * (pos_sp - pos))
    vxy = np.hypot(vel_sp[0], vel_sp[1])
    scale = np.where(vxy > g.vel_max_xy, g.vel_max_xy / np.maximum(vxy, 1e-9), 1.0)
    vel_sp = np.stack(
        (vel_sp[0] * scale, vel_sp[1] * scale, np.clip(vel_sp[2], -g.vel_max_up, g.vel_max_dn))
    )
    # Velocity loop (PID) into the acceleration setpoint.
    vel_err = vel_sp - vel
    acc_sp = _add_if_not_nan(acc_sp, g.vel_p * vel_err + vel_int - g.vel_d * vel_dot)
    acc_sp = np.where(np.isnan(acc_sp), 0.0, acc_sp)
    thr = _acceleration_to_thrust(acc_sp, g)
    # Integrator anti-windup: vertical stops at the thrust limits, horizontal tracks what the
    # saturated thrust really produces (PX4's arw_gain = 2 / P).
    at_min = (thr[2] >= -g.thr_min) & (vel_err[2] >= 0.0)
    at_max = (thr[2] <= -g.thr_max) & (vel_err[2] <= 0.0)
    vel_err[2] = np.where(at_min | at_max, 0.0, vel_err[2])
    produced = thr[:2] * (G / g.thr_hover)
    wanted = acc_sp[:2]
    limited = np.where(
        (wanted * wanted).sum(axis=0) > (produced * produced).sum(axis=0), produced, wanted
    )
    vel_err[:2] = vel_err[:2] - (2.0 / g.vel_p[:2]) * (wanted - limited)
    vel_err = np.where(np.isnan(vel_err), 0.0, vel_err)
    return thr, vel_int + g.vel_i * vel_err * dt


@jit
def _acceleration_to_thrust(acc_sp: np.ndarray, g: PositionGains) -> np.ndarray:
    """PositionControl::_accelerationControl plus the thrust saturation of _velocityControl."""
    body_z = np.stack((-acc_sp[0], -acc_sp[1], np.full(acc_sp.shape[1], G)))
    body_z = body_z / np.sqrt((body_z * body_z).sum(axis=0))
    # ControlMath::limitTilt about the world up axis.
    tilt = np.arccos(np.clip(body_z[2], -1.0, 1.0))
    over = tilt > g.tilt_max
    horiz = np.hypot(body_z[0], body_z[1])
    k = np.where(over, np.sin(g.tilt_max) / np.maximum(horiz, 1e-9), 1.0)
    body_z = np.where(
        over, np.stack((body_z[0] * k, body_z[1] * k, np.full_like(k, np.cos(g.tilt_max)))), body_z
    )
    collective = (acc_sp[2] * (g.thr_hover / G) - g.thr_hover) / body_z[2]
    collective = np.minimum(collective, -g.thr_min)
    thr = body_z * collective
    # Vertical priority with a horizontal margin, then the remaining horizontal budget.
    thr_xy = np.hypot(thr[0], thr[1])
    allocated = np.minimum(thr_xy, g.thr_xy_marg)
    thr[2] = np.maximum(thr[2], -np.sqrt(g.thr_max**2 - allocated**2))
    xy_max = np.sqrt(np.maximum(g.thr_max**2 - thr[2] ** 2, 0.0))
    s = np.where(thr_xy > xy_max, xy_max / np.maximum(thr_xy, 1e-9), 1.0)
    thr[0] *= s
    thr[1] *= s
    return thr
