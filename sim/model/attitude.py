"""The paper's attitude law (Eqs. 24-36): the emulated autopilot's inner loop.

Per angle (phi, theta, psi), with e1 = angle - desired (Eq. 25), the virtual rate
alpha = desired_dot - k1 e1 (Eq. 27), e2 = rate - alpha (Eq. 26), the input (Eqs. 30, 35, 36)

    U = (I / l) (-k0 e1 + desired_ddot - k1 e1_dot - gyroscopic terms - k2 sat(e2 / phi_b))

cancels Eq. 4's coupling terms and leaves e1'' + k1 e1' + k0 e1 = -k2 sat(e2 / phi_b). The paper
has k0 = 1 and sat = sgn (phi_b = 0); with V = k0 e1^2 / 2 + e2^2 / 2 its proof (Eqs. 31-34) goes
through for any k0 > 0: V' = -k0 k1 e1^2 - k2 e2 sat(e2 / phi_b) <= 0. ``k0`` lets the emulator
and the improved law run the same structure at PX4-like bandwidth (see docs/laws.md).

The desired-angle derivatives come from :mod:`sim.model.reference`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs.core import frames
from gcs.core.jit import jit
from sim.model.dynamics import Airframe


class AttitudeGains(NamedTuple):
    """Gains per angle (phi, theta, psi), each shape (3,)."""

    k0: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    boundary: float  # width of the boundary layer replacing sgn(e2); 0 = the paper's sgn


def paper_attitude_gains() -> AttitudeGains:
    """Section 5: k_phi1 = k_theta1 = k_psi1 = 2, k_phi2 = k_theta2 = k_psi2 = 0.001, k0 = 1."""
    return AttitudeGains(np.ones(3), np.full(3, 2.0), np.full(3, 0.001), 0.0)


def bandwidth_attitude_gains(
    omega: float, zeta: float, k2: float = 0.001, boundary: float = 0.05
) -> AttitudeGains:
    """Gains placing e1'' + k1 e1' + k0 e1 = 0 at frequency ``omega``, damping ``zeta``."""
    return AttitudeGains(
        np.full(3, omega * omega), np.full(3, 2.0 * zeta * omega), np.full(3, k2), boundary
    )


@jit
def switching(s: np.ndarray, boundary: float) -> np.ndarray:
    """sgn(s) when ``boundary`` is 0 (the paper), else the boundary-layer sat(s / boundary)."""
    if boundary <= 0.0:
        return np.sign(s)
    return np.clip(s / boundary, -1.0, 1.0)


# gcs.core.frames.wrap_pi compiled, for angles and arrays of them inside compiled code.
wrap = jit(frames.wrap_pi)


@jit
def attitude_inputs(
    x: np.ndarray,
    eta_d: np.ndarray,
    eta_d_dot: np.ndarray,
    eta_d_ddot: np.ndarray,
    af: Airframe,
    gains: AttitudeGains,
    omega_r: np.ndarray,
) -> np.ndarray:
    """Eqs. 30, 35, 36: U2, U3, U4 (shape (3, N)) from the state ``x`` (12, N) and the desired
    angles with their first and second derivatives (each (3, N))."""
    eta = x[6:9]
    rate = x[9:12]
    e1 = np.empty_like(eta_d)
    for a in range(3):
        e1[a] = wrap(eta[a] - eta_d[a])  # Eq. 25
    e1_dot = rate - eta_d_dot  # Eq. 28: e2 - k1 e1
    k0 = gains.k0.reshape(3, 1)
    k1 = gains.k1.reshape(3, 1)
    k2 = gains.k2.reshape(3, 1)
    e2 = e1_dot + k1 * e1  # Eq. 26 with Eq. 27
    v = -k0 * e1 + eta_d_ddot - k1 * e1_dot - k2 * switching(e2, gains.boundary)
    dphi, dtheta, dpsi = rate[0], rate[1], rate[2]
    u = np.empty_like(eta_d)
    u[0] = (
        af.ix
        / af.l
        * (v[0] - dtheta * dpsi * (af.iy - af.iz) / af.ix + af.jr / af.ix * dtheta * omega_r)
    )  # Eq. 35
    u[1] = (
        af.iy
        / af.l
        * (v[1] - dphi * dpsi * (af.iz - af.ix) / af.iy - af.jr / af.iy * dphi * omega_r)
    )  # Eq. 30
    u[2] = af.iz * (v[2] - dphi * dtheta * (af.ix - af.iy) / af.iz)  # Eq. 36
    return u
