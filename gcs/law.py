"""The positional formation law (Eqs. 6-19) and the desired roll and pitch (Eqs. 20-23).

Pure and vectorised: every array is component-major, (3, N) for x/y/z (or phi/theta/psi) of all N
vehicles, in the paper's z-up frame (ENU, see gcs.frames). The law returns the commanded
acceleration (excluding gravity), the commanded thrust U1 and the desired Euler angles, so the
ground station can send either an acceleration or an attitude-and-thrust setpoint.

Two structures and four printed readings (docs/laws.md derives each, docs/paper.md says why):

``PAPER``    Eqs. 6-19 applied per axis. Each point where the text is wrong or ambiguous is a
             reading flag in :class:`Readings`; the default is the one the paper's own proof
             supports, and ``law = "literal"`` sets every flag to the text as printed.
``IMPROVED`` the paper's structure (same sliding variable, same graph coupling, Lyapunov reaching)
             with a sqrt-shaped surface that respects an acceleration budget, a proportional
             reaching term, a boundary layer instead of sgn, and tilt / thrust limits.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs.jit import jit

PAPER = 0
IMPROVED = 2


class Readings(NamedTuple):
    """How the PAPER structure reads each printed equation (True = as printed)."""

    eq11_absolute: bool  # e_d = |z_i - z_j| - delta_ij instead of the signed difference
    eq18_sgn_of_e_dot: bool  # Eqs. 18-19 switch on sgn(e_dot_x) instead of sgn(e_hat_x)
    eq22_velocity_error: bool  # U_ex, U_ey from the velocity error instead of Eqs. 18-19
    eq21_printed: bool  # theta_d by Eq. 21's asin with 1/cos(psi) instead of the atan2 inversion


RECOMMENDED = Readings(False, False, False, False)
PRINTED = Readings(True, True, True, True)


class LawParams(NamedTuple):
    """Gains and limits of the position law; arrays are per axis (x, y, z)."""

    variant: int  # PAPER or IMPROVED
    readings: Readings
    k1: np.ndarray  # Eq. 9 backstepping gains
    k2: np.ndarray  # Eqs. 13, 18, 19 switching gains
    psi_d: float  # constant desired yaw (rad, ENU)
    m: float
    g: float
    reaching_gain: float  # IMPROVED: proportional reaching term
    boundary: float  # IMPROVED: boundary layer width of sat() replacing sgn() (m/s)
    accel_limit: float  # IMPROVED: deceleration the sqrt-shaped surface plans with (m/s^2)
    tilt_max: float  # IMPROVED: maximum tilt (rad)
    thrust_min: float  # IMPROVED: thrust range (N)
    thrust_max: float


@jit
def coupling(
    p: np.ndarray, v: np.ndarray, pd: np.ndarray, vd: np.ndarray, a: np.ndarray, absolute: bool
) -> tuple[np.ndarray, np.ndarray]:
    """sum_j a_ij e_d_ij (Eqs. 11-12) and sum_j a_ij e_d_ij_dot (Eq. 13), each (3, N).

    delta_ij = p_d,i - p_d,j is the desired displacement; ``absolute`` selects Eq. 11 as printed,
    |p_i - p_j| - delta_ij, whose derivative is sgn(p_i - p_j)(v_i - v_j) - delta_ij_dot.
    """
    n = p.shape[1]
    c = np.zeros((3, n))
    cd = np.zeros((3, n))
    if not absolute:  # sum_j a_ij (e_i - e_j) = d_i e_i - sum_j a_ij e_j, with e = p - p_d
        e = p - pd
        ed = v - vd
        for i in range(n):
            d = 0.0
            for j in range(n):
                d += a[i, j]
            for k in range(3):
                s = 0.0
                sd = 0.0
                for j in range(n):
                    s += a[i, j] * e[k, j]
                    sd += a[i, j] * ed[k, j]
                c[k, i] = d * e[k, i] - s
                cd[k, i] = d * ed[k, i] - sd
        return c, cd
    for i in range(n):
        for j in range(n):
            aij = a[i, j]
            if aij == 0.0:
                continue
            for k in range(3):
                rel = p[k, i] - p[k, j]
                c[k, i] += aij * (abs(rel) - (pd[k, i] - pd[k, j]))
                cd[k, i] += aij * (np.sign(rel) * (v[k, i] - v[k, j]) - (vd[k, i] - vd[k, j]))
    return c, cd


@jit
def sqrt_surface(xi: np.ndarray, xi0: float) -> tuple[np.ndarray, np.ndarray]:
    """f(xi) and f'(xi): identity for |xi| <= xi0, sgn(xi) sqrt(2 xi0 |xi| - xi0^2) beyond.

    On the surface e_dot = -f(xi) with xi ~ c e, braking needs c * xi0 of deceleration wherever the
    root branch is active (the sqrt controller of ArduPilot's position loops).
    """
    if xi0 <= 0.0:
        return xi.copy(), np.ones_like(xi)
    mag = np.abs(xi)
    root = np.sqrt(np.maximum(2.0 * xi0 * mag - xi0 * xi0, 1e-12))
    lin = mag <= xi0
    f = np.where(lin, xi, np.sign(xi) * root)
    fp = np.where(lin, 1.0, xi0 / root)
    return f, fp


@jit
def limit_acceleration(acc: np.ndarray, params: LawParams) -> np.ndarray:
    """Clip the commanded acceleration to the thrust range and tilt limit, vertical first."""
    out = acc.copy()
    lo = params.thrust_min / params.m
    hi = params.thrust_max / params.m
    fz = np.clip(acc[2] + params.g, lo, hi)
    out[2] = fz - params.g
    h_max = np.minimum(fz * np.tan(params.tilt_max), np.sqrt(np.maximum(hi * hi - fz * fz, 0.0)))
    h = np.sqrt(acc[0] * acc[0] + acc[1] * acc[1])
    scale = np.where(h > h_max, h_max / np.maximum(h, 1e-12), 1.0)
    out[0] = acc[0] * scale
    out[1] = acc[1] * scale
    return out


@jit
def thrust_to_attitude(f: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch that point the body z axis along ``f`` (3, N) at yaw ``psi`` (Eqs. 20-21).

    With R = Rz(psi) Ry(theta) Rx(phi), R e3 = (c_phi s_theta c_psi + s_phi s_psi,
    c_phi s_theta s_psi - s_phi c_psi, c_phi c_theta) (the U_x, U_y of Eq. 4). Rotating f by
    -psi gives (c_phi s_theta, -s_phi, c_phi c_theta) |f|, so phi = asin(b_x s_psi - b_y c_psi)
    (Eq. 20 exactly) and theta = atan2(b_x c_psi + b_y s_psi, b_z): Eq. 21 without its 1/cos(psi)
    singularity, equal to it wherever Eq. 21 is defined.
    """
    norm = np.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    norm = np.maximum(norm, 1e-12)
    bx, by, bz = f[0] / norm, f[1] / norm, f[2] / norm
    cpsi, spsi = np.cos(psi), np.sin(psi)
    phi = np.arcsin(np.clip(bx * spsi - by * cpsi, -1.0, 1.0))
    theta = np.arctan2(bx * cpsi + by * spsi, bz)
    return phi, theta


@jit
def position_law(
    p: np.ndarray,
    v: np.ndarray,
    eta: np.ndarray,
    pd: np.ndarray,
    vd: np.ndarray,
    ad: np.ndarray,
    a: np.ndarray,
    params: LawParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Commanded acceleration (3, N), thrust U1 (N,) and desired angles (3, N) for all vehicles.

    ``p, v`` are positions and velocities, ``eta`` the Euler angles, ``pd, vd, ad`` the desired
    positions, velocities and accelerations (target plus offsets), ``a`` the adjacency (N, N).
    """
    k1 = params.k1.reshape(3, 1)
    k2 = params.k2.reshape(3, 1)
    e1 = p - pd  # Eq. 6
    e1_dot = v - vd  # Eq. 10: e_2 - k_1 e_1
    rd = params.readings
    c, cd = coupling(p, v, pd, vd, a, rd.eq11_absolute and params.variant == PAPER)
    phi, theta, psi = eta[0], eta[1], eta[2]
    if params.variant == IMPROVED:
        xi = (1.0 + k1) * e1 + c  # the position part of e_hat (Eq. 12)
        xi_dot = (1.0 + k1) * e1_dot + cd
        f = np.empty_like(xi)
        fp = np.empty_like(xi)
        for k in range(
            3
        ):  # xi ~ c e with c = 1 + k1, so xi0 = accel_limit / c brakes at the budget
            f[k], fp[k] = sqrt_surface(xi[k], params.accel_limit / (1.0 + params.k1[k]))
        s = e1_dot + f
        sw = np.clip(s / max(params.boundary, 1e-9), -1.0, 1.0)
        acc = ad - fp * xi_dot - params.reaching_gain * s - k2 * sw
        acc = limit_acceleration(acc, params)
        thrust_vec = acc.copy()
        thrust_vec[2] = acc[2] + params.g
        u1 = params.m * np.sqrt(thrust_vec[0] ** 2 + thrust_vec[1] ** 2 + thrust_vec[2] ** 2)
        phi_d, theta_d = thrust_to_attitude(thrust_vec, psi)
    else:
        e2 = e1_dot + k1 * e1  # Eqs. 7, 9
        e_hat = e2 + e1 + c  # Eq. 12
        sw = np.sign(e_hat)
        if rd.eq18_sgn_of_e_dot:
            sw[0] = np.sign(e1_dot[0])
            sw[1] = np.sign(e1_dot[1])
        # Eq. 13 (and 18-19): -e1_dot + z_d2_dot - k2 sgn - sum a e_d_dot, z_d2_dot = ad - k1 e1_dot
        acc = -e1_dot + (ad - k1 * e1_dot) - k2 * sw - cd
        cc = np.maximum(np.cos(phi) * np.cos(theta), 1e-3)
        u1 = params.m * (acc[2] + params.g) / cc
        safe_u1 = np.where(np.abs(u1) < 1e-9, 1e-9, u1)
        if rd.eq22_velocity_error:
            uex = (vd[0] - v[0]) * params.m / safe_u1  # Eq. 22
            uey = (vd[1] - v[1]) * params.m / safe_u1  # Eq. 23
        else:
            uex = params.m * acc[0] / safe_u1  # U_x of Eq. 18
            uey = params.m * acc[1] / safe_u1  # U_y of Eq. 19
        if rd.eq21_printed:
            phi_d = np.arcsin(np.clip(uex * np.sin(psi) - uey * np.cos(psi), -1.0, 1.0))  # Eq. 20
            den = np.cos(phi) * np.cos(psi)
            den = np.where(np.abs(den) < 1e-9, 1e-9, den)
            theta_d = np.arcsin(np.clip(uex / den - np.sin(psi) * np.sin(phi) / den, -1.0, 1.0))
        else:  # (U_x, U_y, cos(phi) cos(theta)) is the thrust direction F / U_1 of Eqs. 13, 18-19
            b = np.empty_like(acc)
            b[0] = uex
            b[1] = uey
            b[2] = cc
            phi_d, theta_d = thrust_to_attitude(b, psi)
    eta_d = np.empty_like(eta)
    eta_d[0] = phi_d
    eta_d[1] = theta_d
    eta_d[2] = params.psi_d
    return acc, u1, eta_d
