"""The offline closed loop: formation law, desired-angle reference, attitude law and Eq. 4, in
lockstep at one fixed step (the study's runs; no I/O, no clock).

Each step at time t_k: the position law and the graph from the current states (gcs.formation;
or held from the last of its samples at a ground station's rate), the
reference of the desired angles (sim.reference), the attitude inputs (sim.attitude), then one RK4
step of the model with all inputs held (sim.dynamics). The compiled :func:`advance` runs a chunk of
steps so a caller can show progress between chunks at no cost to the loop.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs.formation import Setup, desired_states, formation_step
from gcs.jit import jit
from sim.attitude import attitude_inputs, wrap
from sim.dynamics import Airframe, rk4_step
from sim.inner import InnerLoop, reference_step


class Trace(NamedTuple):
    """Samples at every step: time (K,), and (K, 3, N) positions, desired positions, angles and
    desired angles."""

    t: np.ndarray
    p: np.ndarray
    pd: np.ndarray
    eta: np.ndarray
    eta_d: np.ndarray


def new_trace(steps: int, n: int) -> Trace:
    """Preallocated samples for ``steps`` steps of ``n`` vehicles."""
    return Trace(
        np.zeros(steps),
        np.zeros((steps, 3, n)),
        np.zeros((steps, 3, n)),
        np.zeros((steps, 3, n)),
        np.zeros((steps, 3, n)),
    )


@jit
def advance(
    setup: Setup,
    inner: InnerLoop,
    af: Airframe,
    x: np.ndarray,
    ref: np.ndarray,
    held: np.ndarray,
    k0: int,
    steps: int,
    dt: float,
    law_every: int,
    trace: Trace,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run steps k0 .. k0 + steps - 1 from state ``x`` (12, N), reference ``ref`` (3, 3, N) and
    the law's last output ``held`` (4, N: U1, then the desired angles), writing samples into
    ``trace``; returns the new (x, ref, held). The position law runs every ``law_every``-th step
    and its output is held in between, as a ground station samples it (1: every step)."""
    n = x.shape[1]
    active = np.ones(n, dtype=np.bool_)
    omega_r = np.zeros(n)
    accel_ext = np.zeros((3, n))
    u = np.zeros((4, n))
    for k in range(k0, k0 + steps):
        t = k * dt
        p = np.ascontiguousarray(x[0:3])
        v = np.ascontiguousarray(x[3:6])
        eta = np.ascontiguousarray(x[6:9])
        if k % law_every == 0:
            _, u1, eta_d, pd, _, _ = formation_step(setup, t, p, v, eta, active)
            held[0] = u1
            held[1:4] = eta_d
        else:
            pd, _, _ = desired_states(setup, t)
        eta_d = np.ascontiguousarray(held[1:4])
        if k == 0:
            ref[0] = eta_d  # at rest on the first command: no derivative kick
        ref = reference_step(inner, ref, eta_d, dt)
        u[0] = held[0]
        u[1:4] = attitude_inputs(x, ref[0], ref[1], ref[2], af, inner.gains, omega_r)
        trace.t[k] = t
        trace.p[k] = p
        trace.pd[k] = pd
        trace.eta[k] = eta
        for a in range(3):
            trace.eta_d[k, a] = eta_d[a]
        x = rk4_step(x, u, af, dt, omega_r, accel_ext)
    return x, ref, held


def attitude_error(trace: Trace) -> np.ndarray:
    """(K, 3, N) angle minus desired angle, wrapped (Eq. 25)."""
    return wrap(trace.eta - trace.eta_d)
