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

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from gcs.core.jit import jit

if TYPE_CHECKING:
    from gcs.core.mission import Mission, VehicleModel

STATE_SIZE = 12


class Airframe(NamedTuple):
    """Table 1 of the paper, plus J_r from Section 5 (their values live in the mission schema,
    ``gcs.core.mission.VehicleModel``: :func:`paper_airframe` is the paper's model).

    The last four extend Eq. 4 towards a real multirotor (PX4's SIH airframe, docs/emulator.md):
    linear drag, angular damping, a first-order lag of the collective thrust and its ceiling.
    Their defaults (0, 0, 0, no ceiling) give Eq. 4 exactly.
    """

    m: float
    l: float  # noqa: E741 - the paper's symbol
    g: float
    ix: float
    iy: float
    iz: float
    jr: float
    drag: float = 0.0  # linear drag: deceleration per m/s of airspeed (1/s), SIH_KDV / SIH_MASS
    angular_drag: float = 0.0  # angular damping: deceleration per rad/s (1/s), SIH_KDW / I
    thrust_tau: float = 0.0  # time constant of the collective thrust (s), SIH_T_TAU
    thrust_max: float = np.inf  # ceiling of U1 (N)


def vehicle_airframe(v: VehicleModel, real: bool = False) -> Airframe:
    """Eq. 4's parameters from a ``[vehicle]`` table; with ``real``, also its drag, angular
    damping, thrust lag and ceiling (the emulator's default; the study's ``--conditions px4``)."""
    ix, iy, iz = v.inertia_kgm2
    paper = Airframe(v.mass_kg, v.arm_length_m, v.gravity_mps2, ix, iy, iz, v.rotor_inertia_kgm2)
    if not real:
        return paper
    return paper._replace(
        drag=v.drag_per_s,
        angular_drag=v.angular_drag_per_s,
        thrust_tau=v.thrust_time_constant_s,
        thrust_max=v.mass_kg * v.gravity_mps2 / v.hover_thrust,
    )


def airframe(mission: Mission, real: bool = False) -> Airframe:
    """:func:`vehicle_airframe` of a mission's ``[vehicle]``."""
    return vehicle_airframe(mission.vehicle, real)


def paper_airframe() -> Airframe:
    """The default ``[vehicle]`` as Eq. 4 has it: Table 1, no drag, no lag."""
    from gcs.core.mission import VehicleModel

    return vehicle_airframe(VehicleModel())


def real_airframe() -> Airframe:
    """The default ``[vehicle]`` with PX4 SIH's drag, damping and thrust: what the emulator
    flies when no mission says otherwise."""
    from gcs.core.mission import VehicleModel

    return vehicle_airframe(VehicleModel(), real=True)


@jit
def derivative(
    x: np.ndarray, u: np.ndarray, af: Airframe, omega_r: np.ndarray, accel_ext: np.ndarray
) -> np.ndarray:
    """Eq. 4: state derivative for all vehicles.

    ``omega_r`` (N,) is the rotor-speed sum omega_2 + omega_4 - omega_1 - omega_3 (the paper gives
    it no model; 0 is exact for its results, since the attitude law cancels the J_r terms).
    ``accel_ext`` (3, N) is an external acceleration (gusts) added to the translational rows;
    ``af.drag`` and ``af.angular_drag`` (0 in the paper's model) damp the velocity and the
    Euler-angle rates (near level, the body rates).
    The loop over vehicles is compiled; it keeps the step free of temporary arrays.
    """
    dx = np.empty_like(x)
    for i in range(x.shape[1]):
        cphi, sphi = np.cos(x[6, i]), np.sin(x[6, i])
        cth, sth = np.cos(x[7, i]), np.sin(x[7, i])
        cpsi, spsi = np.cos(x[8, i]), np.sin(x[8, i])
        dphi, dtheta, dpsi = x[9, i], x[10, i], x[11, i]
        u1_m = u[0, i] / af.m
        dx[0, i] = x[3, i]
        dx[1, i] = x[4, i]
        dx[2, i] = x[5, i]
        ux = (cphi * sth * cpsi + sphi * spsi) * u1_m  # U_x U_1 / m
        uy = (cphi * sth * spsi - sphi * cpsi) * u1_m  # U_y U_1 / m
        dx[3, i] = ux - af.drag * x[3, i] + accel_ext[0, i]
        dx[4, i] = uy - af.drag * x[4, i] + accel_ext[1, i]
        dx[5, i] = cphi * cth * u1_m - af.g - af.drag * x[5, i] + accel_ext[2, i]
        dx[6, i] = dphi
        dx[7, i] = dtheta
        dx[8, i] = dpsi
        dx[9, i] = (
            dtheta * dpsi * (af.iy - af.iz) / af.ix
            - af.jr / af.ix * dtheta * omega_r[i]
            + af.l / af.ix * u[1, i]
            - af.angular_drag * dphi
        )
        dx[10, i] = (
            dphi * dpsi * (af.iz - af.ix) / af.iy
            + af.jr / af.iy * dphi * omega_r[i]
            + af.l / af.iy * u[2, i]
            - af.angular_drag * dtheta
        )
        dx[11, i] = (
            dphi * dtheta * (af.ix - af.iy) / af.iz + u[3, i] / af.iz - af.angular_drag * dpsi
        )
    return dx


@jit
def thrust_lag(af: Airframe, dt: float) -> float:
    """Fraction of the gap to the commanded thrust the rotors close in ``dt`` (exact first-order
    step of time constant ``af.thrust_tau``; 1 without a lag)."""
    return 1.0 - np.exp(-dt / af.thrust_tau) if af.thrust_tau > 0.0 else 1.0


@jit
def _axpy(x: np.ndarray, a: float, k: np.ndarray) -> np.ndarray:
    """x + a k, in one pass."""
    out = np.empty_like(x)
    flat_x, flat_k, flat_o = x.ravel(), k.ravel(), out.ravel()
    for j in range(flat_x.size):
        flat_o[j] = flat_x[j] + a * flat_k[j]
    return out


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
    k2 = derivative(_axpy(x, 0.5 * dt, k1), u, af, omega_r, accel_ext)
    k3 = derivative(_axpy(x, 0.5 * dt, k2), u, af, omega_r, accel_ext)
    k4 = derivative(_axpy(x, dt, k3), u, af, omega_r, accel_ext)
    out = np.empty_like(x)
    fx, f1, f2, f3, f4, fo = x.ravel(), k1.ravel(), k2.ravel(), k3.ravel(), k4.ravel(), out.ravel()
    for j in range(fx.size):
        fo[j] = fx[j] + (dt / 6.0) * (f1[j] + 2.0 * f2[j] + 2.0 * f3[j] + f4[j])
    return out


def initial_state(positions: np.ndarray, attitudes: np.ndarray) -> np.ndarray:
    """(12, N) state at rest from (N, 3) positions and (N, 3) Euler angles."""
    n = positions.shape[0]
    x = np.zeros((STATE_SIZE, n))
    x[0:3] = positions.T
    x[6:9] = attitudes.T
    return x
