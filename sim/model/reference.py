"""Desired-angle references for the attitude law: the angles and their first two derivatives.

The attitude law (Eqs. 27-30) needs theta_d_dot and theta_d_ddot, which the paper never says how
to get; with them set to zero nothing converges (docs/paper.md). Two ways, both pure:

* ``difference`` (the paper's law): backward differences of the commanded angles, step by step.
  Exact in the limit, but the sgn chatter of the position law makes them huge.
* ``filter`` (the improved law and the emulator): a critically damped second-order command filter
  r'' = w^2 (cmd - r) - 2 zeta w r' whose states are smooth derivatives by construction
  (command-filtered backstepping, Farrell et al., IEEE TAC 2009).

Each state is a (3, 3, N) array: [value, rate, acceleration] x (phi, theta, psi) x vehicles.
"""

from __future__ import annotations

import numpy as np

from gcs.core.jit import jit
from sim.model.attitude import wrap


def new_reference(eta_cmd: np.ndarray) -> np.ndarray:
    """Reference state at rest on ``eta_cmd`` (3, N)."""
    ref = np.zeros((3, *eta_cmd.shape))
    ref[0] = eta_cmd
    return ref


@jit
def difference_update(ref: np.ndarray, eta_cmd: np.ndarray, dt: float) -> np.ndarray:
    """Backward differences: rate = (cmd - previous) / dt, acceleration likewise."""
    out = np.empty_like(ref)
    for a in range(3):
        for i in range(ref.shape[2]):
            rate = wrap(eta_cmd[a, i] - ref[0, a, i]) / dt
            out[0, a, i] = eta_cmd[a, i]
            out[1, a, i] = rate
            out[2, a, i] = (rate - ref[1, a, i]) / dt
    return out


@jit
def filter_update(
    ref: np.ndarray, eta_cmd: np.ndarray, dt: float, omega: float, zeta: float
) -> np.ndarray:
    """One step of the second-order command filter (semi-implicit Euler, stable for w dt < 1)."""
    out = np.empty_like(ref)
    for a in range(3):
        for i in range(ref.shape[2]):
            acc = (
                omega * omega * wrap(eta_cmd[a, i] - ref[0, a, i])
                - 2.0 * zeta * omega * ref[1, a, i]
            )
            out[2, a, i] = acc
            out[1, a, i] = ref[1, a, i] + dt * acc
            out[0, a, i] = wrap(ref[0, a, i] + dt * out[1, a, i])
    return out
