"""The emulated airframes between two control ticks: inner loop + Eq. 4, for all vehicles.

Each 1 ms step runs the vehicle's attitude loop (:mod:`sim.model.inner`: the desired-angle reference
and the paper's attitude law, Eqs. 24-36, PX4-like or the mission's own), the rotors' thrust
lag towards the commanded U1 under the airframe's ceiling (first order, exact step), and one RK4
step of Eq. 4 (:mod:`sim.model.dynamics`), then ground contact: vehicles rest on z = 0 (ENU), where
the
velocity is zeroed while the thrust cannot lift the weight. Compiled as one kernel so the
per-step cost is a few microseconds whatever the fleet size.
"""

from __future__ import annotations

import numpy as np

from gcs.core.jit import jit
from sim.model.attitude import attitude_inputs
from sim.model.dynamics import Airframe, rk4_step, thrust_lag
from sim.model.inner import InnerLoop, reference_step


@jit
def step(
    x: np.ndarray,
    ref: np.ndarray,
    thrust: np.ndarray,
    eta_cmd: np.ndarray,
    target: np.ndarray,
    lag: float,
    af: Airframe,
    inner: InnerLoop,
    dt: float,
    accel_ext: np.ndarray,
    u: np.ndarray,
    omega_r: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One ``dt`` of the airframes under their inner loop, the closed-loop step the emulator and
    the offline study share: the desired-angle reference towards ``eta_cmd`` (3, N), the rotors'
    thrust lag (factor ``lag``) towards ``target`` (N,), the attitude law's torques, one RK4
    step of Eq. 4. Returns the state, the reference and the thrust; ``u`` is scratch (4, N)."""
    ref = reference_step(inner, ref, eta_cmd, dt)
    thrust = thrust + lag * (target - thrust)
    u[0] = thrust
    u[1:4] = attitude_inputs(x, ref[0], ref[1], ref[2], af, inner.gains, omega_r)
    return rk4_step(x, u, af, dt, omega_r, accel_ext), ref, thrust


@jit
def advance(
    x: np.ndarray,
    ref: np.ndarray,
    thrust: np.ndarray,
    eta_cmd: np.ndarray,
    u1: np.ndarray,
    af: Airframe,
    inner: InnerLoop,
    dt: float,
    steps: int,
    accel_ext: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``steps`` steps of ``dt``: returns the state (12, N), the reference (3, 3, N), the rotors'
    thrust (N,) and which vehicles rest on the ground (N,) after the last step. ``eta_cmd``
    (3, N) are the commanded ENU Euler angles and ``u1`` (N,) the commanded thrust (N), both
    held over the interval; ``thrust`` is the rotors' thrust at its start."""
    n = x.shape[1]
    omega_r = np.zeros(n)
    u = np.empty((4, n))
    contact = np.zeros(n, dtype=np.bool_)
    target = np.minimum(u1, af.thrust_max)
    lag = thrust_lag(af, dt)
    for _ in range(steps):
        x, ref, thrust = step(
            x, ref, thrust, eta_cmd, target, lag, af, inner, dt, accel_ext, u, omega_r
        )
        for i in range(n):
            contact[i] = False
            if x[2, i] <= 0.0:
                x[2, i] = 0.0
                if x[5, i] < 0.0:
                    x[5, i] = 0.0
                lift = thrust[i] * np.cos(x[6, i]) * np.cos(x[7, i]) / af.m + accel_ext[2, i] - af.g
                if lift <= 0.0:
                    # Resting on its legs: friction holds it, no sinking into the ground.
                    x[3, i] = 0.0
                    x[4, i] = 0.0
                    x[5, i] = 0.0
                    contact[i] = True
    return x, ref, thrust, contact
