"""The paper's quadrotor model (Eq. 4), integrated with classical RK4 at a fixed step.

State layout, component-major so every row is one quantity for all N vehicles: ``x`` has shape
(12, N) with rows

    0-2   position x, y, z          (m, ENU world, z up: the paper's frame)
    3-5   velocity                  (m/s)
    6-8   Euler angles phi, theta, psi (rad, ZYX, FLU body)
    9-11  Euler-angle rates         (rad/s)

Inputs ``u`` have shape (4, N): U1 total thrust (N), U2 and U3 roll/pitch inputs (N, applied
through the arm length l as in Eq. 4), U4 yaw moment (N m).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs.jit import jit

STATE_SIZE = 12


class Airframe(NamedTuple):
    """Table 1 of the paper, plus J_r from Section 5."""

    m: float = 0.5
    l: float = 0.2  # noqa: E741 - the paper's symbol
    g: float = 9.81
    ix: float = 4.85e-3
    iy: float = 4.85e-3
    iz: float = 8.81e-3
    jr: float = 3.357e-5


@jit
def derivative(
    x: np.ndarray, u: np.ndarray, af: Airframe, omega_r: np.ndarray, accel_ext: np.ndarray
) -> np.ndarray:
    """Eq. 4: state derivative for all vehicles.

    ``omega_r`` (N,) is the rotor-speed sum omega_2 + omega_4 - omega_1 - omega_3 (the paper gives
    it no model; 0 is exact for its results, since the attitude law cancels the J_r terms).
    ``accel_ext`` (3, N) is an external acceleration (wind, drag) added to the translational rows.
    """
    phi, theta, psi = x[6], x[7], x[8]
    dphi, dtheta, dpsi = x[9], x[10], x[11]
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    u1_m = u[0] / af.m
    ux = cphi * sth * cpsi + sphi * spsi
    uy = cphi * sth * spsi - sphi * cpsi
    dx = np.empty_like(x)
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = ux * u1_m + accel_ext[0]
    dx[4] = uy * u1_m + accel_ext[1]
    dx[5] = cphi * cth * u1_m - af.g + accel_ext[2]
    dx[6] = dphi
    dx[7] = dtheta
    dx[8] = dpsi
    dx[9] = (
        dtheta * dpsi * (af.iy - af.iz) / af.ix
        - af.jr / af.ix * dtheta * omega_r
        + af.l / af.ix * u[1]
    )
    dx[10] = (
        dphi * dpsi * (af.iz - af.ix) / af.iy + af.jr / af.iy * dphi * omega_r + af.l / af.iy * u[2]
    )
    dx[11] = dphi * dtheta * (af.ix - af.iy) / af.iz + u[3] / af.iz
    return dx


@jit
def rk4_step(
    x: np.ndarray,
    u: np.ndarray,
    af: Airframe,
    dt: float,
    omega_r: np.ndarray,
    accel_ext: np.ndarray,
) -> np.ndarray:
    """One classical Runge-Kutta 4 step of Eq. 4, inputs held constant over the step."""
    k1 = derivative(x, u, af, omega_r, accel_ext)
    k2 = derivative(x + 0.5 * dt * k1, u, af, omega_r, accel_ext)
    k3 = derivative(x + 0.5 * dt * k2, u, af, omega_r, accel_ext)
    k4 = derivative(x + dt * k3, u, af, omega_r, accel_ext)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def initial_state(positions: np.ndarray, attitudes: np.ndarray) -> np.ndarray:
    """(12, N) state at rest from (N, 3) positions and (N, 3) Euler angles."""
    n = positions.shape[0]
    x = np.zeros((STATE_SIZE, n))
    x[0:3] = positions.T
    x[6:9] = attitudes.T
    return x
