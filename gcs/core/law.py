"""The positional formation law (Eqs. 6-19) and the desired roll and pitch (Eqs. 20-23).

Pure and vectorised: every array is component-major, (3, N) for x/y/z (or phi/theta/psi) of all N
vehicles, in the paper's z-up frame (ENU, see gcs.core.frames). The law returns the commanded
acceleration (excluding gravity), the commanded thrust U1 and the desired Euler angles, so the
ground station can send either an acceleration or an attitude-and-thrust setpoint.

Two structures and four printed readings (docs/laws.md derives each, docs/paper.md says why):

``PAPER``    Eqs. 6-19 applied per axis. Each point where the text is wrong or ambiguous is a
             reading flag in :class:`Readings`; the default is the one the paper's own proof
             supports, and ``law = "literal"`` sets every flag to the text as printed.
``IMPROVED`` the paper's structure (same sliding variable, same graph coupling, Lyapunov reaching)
             with a sqrt-shaped surface that respects an acceleration budget, a proportional
             reaching term, a boundary layer instead of sgn, and tilt / thrust limits; its
             position part scaled to a position bandwidth and normalised by each vehicle's
             coupling weight (so a loop delay of 0.2 s, PX4's, leaves it stable), and the
             disturbance estimate of :mod:`gcs.core.observer` subtracted.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs.core.jit import jit

PAPER = 0
IMPROVED = 2


class Readings(NamedTuple):
    """How the PAPER structure reads each printed equation (True = as printed)."""

    eq11_absolute: bool  # e_d = |z_i - z_j| - delta_ij instead of the signed difference
    eq18_sgn_of_e_dot: bool  # Eqs. 18-19 switch on sgn(e_dot_x) instead of sgn(e_hat_x)
    eq22_input: int  # U_ex, U_ey: POSITION_LAW (Eqs. 18-19), or a velocity error, see below
    eq21_printed: bool  # theta_d by Eq. 21's asin with 1/cos(psi) instead of the atan2 inversion


# Readings of Eqs. 22-23's U_ex = m (x_d_dot - x_dot) / U_1: the U_x of Eqs. 18-19 (ours), the
# printed x_d_dot taken as the desired velocity, or as the virtual velocity x_d2 of Eq. 9.
POSITION_LAW = 0
DESIRED_VELOCITY_ERROR = 1
VIRTUAL_VELOCITY_ERROR = 2

PRINTED = Readings(True, True, DESIRED_VELOCITY_ERROR, True)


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
    position_gain: float  # IMPROVED: lambda, bandwidth of the position part (rad/s)
    normalise: bool  # IMPROVED: divide the position part by 1 + k1 + d_i (d_i: in-degree)


@jit
def coupling(
    p: np.ndarray, v: np.ndarray, pd: np.ndarray, vd: np.ndarray, a: np.ndarray, absolute: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """sum_j a_ij e_d_ij (Eqs. 11-12) and sum_j a_ij e_d_ij_dot (Eq. 13), each (3, N), and the
    in-degrees d_i = sum_j a_ij (Eq. 2), (N,), from one pass over A.

    delta_ij = p_d,i - p_d,j is the desired displacement; ``absolute`` selects Eq. 11 as printed,
    |p_i - p_j| - delta_ij, whose derivative is sgn(p_i - p_j)(v_i - v_j) - delta_ij_dot.
    The sums skip the zeros of A (most of it: a ring of 254 vehicles has 254 edges of 64,516
    entries), which leaves every sum of finite terms as it was to the bit (adding 0 * e
    changes none).
    """
    n = p.shape[1]
    c = np.zeros((3, n))
    cd = np.zeros((3, n))
    degree = np.zeros(n)
    if not absolute:  # sum_j a_ij (e_i - e_j) = d_i e_i - sum_j a_ij e_j, with e = p - p_d
        e = p - pd
        ed = v - vd
        for i in range(n):
            d = sx = sy = sz = sdx = sdy = sdz = 0.0
            for j in range(n):  # one pass over row i of A
                aij = a[i, j]
                if aij == 0.0:
                    continue
                d += aij
                sx += aij * e[0, j]
                sy += aij * e[1, j]
                sz += aij * e[2, j]
                sdx += aij * ed[0, j]
                sdy += aij * ed[1, j]
                sdz += aij * ed[2, j]
            c[0, i], c[1, i], c[2, i] = d * e[0, i] - sx, d * e[1, i] - sy, d * e[2, i] - sz
            cd[0, i] = d * ed[0, i] - sdx
            cd[1, i] = d * ed[1, i] - sdy
            cd[2, i] = d * ed[2, i] - sdz
            degree[i] = d
        return c, cd, degree
    for i in range(n):
        for j in range(n):
            aij = a[i, j]
            if aij == 0.0:
                continue
            degree[i] += aij
            for k in range(3):
                rel = p[k, i] - p[k, j]
                c[k, i] += aij * (abs(rel) - (pd[k, i] - pd[k, j]))
                cd[k, i] += aij * (np.sign(rel) * (v[k, i] - v[k, j]) - (vd[k, i] - vd[k, j]))
    return c, cd, degree


@jit
def sqrt_surface(xi: float, xi0: float) -> tuple[float, float]:
    """f(xi) and f'(xi): identity for |xi| <= xi0, sgn(xi) sqrt(2 xi0 |xi| - xi0^2) beyond.

    On the surface e_dot = -f(xi) with xi ~ c e, braking needs c * xi0 of deceleration wherever the
    root branch is active (the sqrt controller of ArduPilot's position loops).
    """
    mag = abs(xi)
    if xi0 <= 0.0 or mag <= xi0:
        return xi, 1.0
    root = np.sqrt(2.0 * xi0 * mag - xi0 * xi0)
    return np.sign(xi) * root, xi0 / root


@jit
def limit_thrust(
    ax: float,
    ay: float,
    az: float,
    g: float,
    f_min: float,
    f_max: float,
    tilt_max: float,
    xy_margin: float,
) -> tuple[float, float, float]:
    """Clip a commanded acceleration (gravity excluded) so the specific thrust f = a + g e_z
    stays within [f_min, f_max] and ``tilt_max``: vertical first, but ``xy_margin`` of f_max
    stays reserved for the horizontal part (PX4's MPC_THR_XY_MARG; 0 reserves nothing)."""
    h = np.sqrt(ax * ax + ay * ay)
    reserved = min(h, xy_margin * f_max)
    fz = min(max(az + g, f_min), np.sqrt(f_max * f_max - reserved * reserved))
    h_max = min(fz * np.tan(tilt_max), np.sqrt(max(f_max * f_max - fz * fz, 0.0)))
    scale = h_max / h if h > h_max else 1.0
    return ax * scale, ay * scale, fz - g


@jit
def tilt_angles(fx: float, fy: float, fz: float, psi: float) -> tuple[float, float]:
    """Roll and pitch that point the body z axis along (fx, fy, fz) at yaw ``psi`` (Eqs. 20-21).

    With R = Rz(psi) Ry(theta) Rx(phi), R e3 = (c_phi s_theta c_psi + s_phi s_psi,
    c_phi s_theta s_psi - s_phi c_psi, c_phi c_theta) (the U_x, U_y of Eq. 4). Rotating f by
    -psi gives (c_phi s_theta, -s_phi, c_phi c_theta) |f|, so with b = f / |f|,
    phi = asin(b_x s_psi - b_y c_psi) and theta = atan2(b_x c_psi + b_y s_psi, b_z): Eqs. 20-21
    for a unit thrust direction, without Eq. 21's 1/cos(psi) singularity. (The paper feeds
    Eqs. 20-21 U_x = m a_x / U_1 with U_1 built on the current attitude, which is a unit
    direction only at attitude equilibrium, and uses the current phi in Eq. 21.)
    """
    norm = max(np.sqrt(fx * fx + fy * fy + fz * fz), 1e-12)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    phi = np.arcsin(min(max((fx * spsi - fy * cpsi) / norm, -1.0), 1.0))
    theta = np.arctan2(fx * cpsi + fy * spsi, fz)
    return phi, theta


@jit
def thrust_to_attitude(f: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`tilt_angles` for every column of ``f`` (3, N) at yaws ``psi`` (N,)."""
    n = f.shape[1]
    phi = np.empty(n)
    theta = np.empty(n)
    for i in range(n):
        phi[i], theta[i] = tilt_angles(f[0, i], f[1, i], f[2, i], psi[i])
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
    d_hat: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Commanded acceleration (3, N), thrust U1 (N,) and desired angles (3, N) for all vehicles.

    ``p, v`` are positions and velocities, ``eta`` the Euler angles, ``pd, vd, ad`` the desired
    positions, velocities and accelerations (target plus offsets), ``a`` the adjacency (N, N),
    ``d_hat`` (3, N) the disturbance estimate the improved law compensates (the paper law, as
    printed, has none). The per-vehicle loop is compiled: the whole step allocates only its
    outputs.
    """
    n = p.shape[1]
    rd = params.readings
    improved = params.variant == IMPROVED
    c, cd, degrees = coupling(p, v, pd, vd, a, rd.eq11_absolute and not improved)
    acc = np.empty((3, n))
    u1 = np.empty(n)
    eta_d = np.empty((3, n))
    for i in range(n):
        phi, theta, psi = eta[0, i], eta[1, i], eta[2, i]
        # IMPROVED: xi = lambda ((1 + k1) e + c) / w_i; with w_i = 1 + k1 + d_i, a formation
        # (relative) error moves at the bandwidth lambda whatever the vehicle's in-degree.
        degree = degrees[i] if params.normalise else 0.0
        for k in range(3):
            e1 = p[k, i] - pd[k, i]  # Eq. 6
            e1_dot = v[k, i] - vd[k, i]  # Eq. 10: e_2 - k_1 e_1
            k1, k2 = params.k1[k], params.k2[k]
            if improved:
                scale = params.position_gain / (1.0 + k1 + degree if params.normalise else 1.0)
                xi = scale * ((1.0 + k1) * e1 + c[k, i])  # the position part of e_hat (Eq. 12)
                xi_dot = scale * ((1.0 + k1) * e1_dot + cd[k, i])
                # xi ~ g e with g = scale (1 + k1): xi0 = budget / g brakes at the budget
                f, fp = sqrt_surface(xi, params.accel_limit / (scale * (1.0 + k1)))
                s = e1_dot + f
                sat = min(max(s / max(params.boundary, 1e-9), -1.0), 1.0)
                acc[k, i] = (
                    ad[k, i] - fp * xi_dot - params.reaching_gain * s - k2 * sat - d_hat[k, i]
                )
            else:
                e_hat = e1_dot + k1 * e1 + e1 + c[k, i]  # Eq. 12 with Eqs. 7, 9
                sw = np.sign(e1_dot) if rd.eq18_sgn_of_e_dot and k < 2 else np.sign(e_hat)
                # Eqs. 13, 18, 19: -e1_dot + x_d2_dot - k2 sgn - sum a e_d_dot
                acc[k, i] = -e1_dot + (ad[k, i] - k1 * e1_dot) - k2 * sw - cd[k, i]
        if improved:
            ax, ay, az = limit_thrust(
                acc[0, i],
                acc[1, i],
                acc[2, i],
                params.g,
                params.thrust_min / params.m,
                params.thrust_max / params.m,
                params.tilt_max,
                0.0,
            )
            acc[0, i], acc[1, i], acc[2, i] = ax, ay, az
            fz = az + params.g
            u1[i] = params.m * np.sqrt(ax * ax + ay * ay + fz * fz)
            phi_d, theta_d = tilt_angles(ax, ay, fz, psi)
        else:
            cc = max(np.cos(phi) * np.cos(theta), 1e-3)
            u1[i] = params.m * (acc[2, i] + params.g) / cc  # Eq. 13
            safe_u1 = u1[i] if abs(u1[i]) > 1e-9 else 1e-9
            if rd.eq22_input == POSITION_LAW:
                uex = params.m * acc[0, i] / safe_u1  # U_x of Eq. 18
                uey = params.m * acc[1, i] / safe_u1  # U_y of Eq. 19
            else:
                k1x, k1y = params.k1[0], params.k1[1]
                virtual = 1.0 if rd.eq22_input == VIRTUAL_VELOCITY_ERROR else 0.0
                vx_d = vd[0, i] - virtual * k1x * (p[0, i] - pd[0, i])  # Eq. 9 when virtual
                vy_d = vd[1, i] - virtual * k1y * (p[1, i] - pd[1, i])
                uex = (vx_d - v[0, i]) * params.m / safe_u1  # Eq. 22
                uey = (vy_d - v[1, i]) * params.m / safe_u1  # Eq. 23
            if rd.eq21_printed:
                sphi_d = uex * np.sin(psi) - uey * np.cos(psi)
                phi_d = np.arcsin(min(max(sphi_d, -1.0), 1.0))  # Eq. 20
                den = np.cos(phi) * np.cos(psi)
                den = den if abs(den) > 1e-9 else 1e-9
                sth = uex / den - np.sin(psi) * np.sin(phi) / den
                theta_d = np.arcsin(min(max(sth, -1.0), 1.0))  # Eq. 21
            elif rd.eq22_input == POSITION_LAW:  # the thrust vector F of Eqs. 13, 18-19 itself
                phi_d, theta_d = tilt_angles(acc[0, i], acc[1, i], acc[2, i] + params.g, psi)
            else:  # (U_ex, U_ey, cos(phi) cos(theta)) stands for F / U_1
                phi_d, theta_d = tilt_angles(uex, uey, cc, psi)
        eta_d[0, i] = phi_d
        eta_d[1, i] = theta_d
        eta_d[2, i] = params.psi_d
    return acc, u1, eta_d
