"""What the improved law adds to fly real vehicles: a velocity it can trust and the disturbance.

Two observers per vehicle and axis, vectorised over the fleet like the law (component-major
(3, N), ENU), pure (the state goes in and comes out), run once per control tick before the law
(docs/laws.md, "Flying real vehicles"):

* **velocity blend** (a complementary filter): PX4's EKF velocity carries a bias of about
  0.2 m/s that wanders over seconds and is not the derivative of its position (over 2 s windows
  it integrates to 0.4 m away from the reported displacement), so a law that drives the reported
  velocity to the desired one lets the reported position drift. With the filter state x_hat,

      x_hat' = v_hat + k_b (p_hat - x_hat),   v_c = x_hat' ,

  v_c is the reported velocity above k_b (rad/s) and the derivative of the reported position
  below it: V_c = s/(s + k_b) V_hat + k_b/(s + k_b) s P_hat.
* **disturbance observer** (DOB): what moves the vehicle besides the commanded acceleration
  (drag, about 1 m/s^2 per m/s on PX4's SIH; wind; the hover-thrust error; PX4's own integrator
  under velocity setpoints). The vehicle answers a command a with a lag; a_m models it as first
  order with time constant tau. With z the observer state and L its bandwidth (rad/s),

      d_hat = L (v_c - z),   z' = a_m + d_hat,   a_m' = (a - a_m) / tau,

  so d_hat' = L (v_c' - a_m - d_hat): d_hat follows d = v' - a_m through a first-order filter
  of bandwidth L, and d_tilde = d - d_hat obeys d_tilde' = -L d_tilde + d'. The law subtracts
  d_hat (bounded by ``d_max``); its Lyapunov argument is in docs/laws.md.

Both are off (the law of earlier versions) with k_b = 0 and L = 0.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs.jit import jit


class ObserverGains(NamedTuple):
    blend: float  # k_b (rad/s); 0: v_c = v_hat
    bandwidth: float  # L (rad/s); 0: no disturbance estimate
    lag: float  # tau (s) of the vehicle's response to an acceleration command
    d_max: float  # bound on |d_hat| per axis (m/s^2)


class ObserverState(NamedTuple):
    """Per vehicle (3, N): filtered position, DOB state, modelled acceleration; and (N,) whether
    each vehicle's observers run (a vehicle joins from its current state)."""

    x_hat: np.ndarray
    z: np.ndarray
    a_model: np.ndarray
    running: np.ndarray


def new_state(n: int) -> ObserverState:
    """Observers of ``n`` vehicles, not yet started."""
    return ObserverState(
        np.zeros((3, n)), np.zeros((3, n)), np.zeros((3, n)), np.zeros(n, dtype=np.bool_)
    )


@jit
def observe(
    state: ObserverState,
    p: np.ndarray,
    v: np.ndarray,
    a_sent: np.ndarray,
    active: np.ndarray,
    dt: float,
    gains: ObserverGains,
) -> tuple[np.ndarray, np.ndarray, ObserverState]:
    """(v_c, d_hat, new state) from the reported positions and velocities (3, N) and the
    acceleration sent at the previous tick ``a_sent`` (3, N), ``dt`` seconds ago. A vehicle that
    is not ``active`` stops its observers; when it is next active they start again from its
    reported state with d_hat = 0 (so does every vehicle at the first tick)."""
    n = p.shape[1]
    x_hat = state.x_hat.copy()
    z = state.z.copy()
    a_model = state.a_model.copy()
    running = state.running.copy()
    v_c = v.copy()
    d_hat = np.zeros((3, n))
    kb, big_l = gains.blend, gains.bandwidth
    decay = np.exp(-dt / gains.lag) if gains.lag > 0.0 else 0.0
    for i in range(n):
        if not active[i]:
            running[i] = False
            continue
        if not running[i]:
            running[i] = True
            for k in range(3):
                x_hat[k, i] = p[k, i]
                z[k, i] = v[k, i]
                a_model[k, i] = 0.0
            continue
        for k in range(3):
            # Complementary filter, one explicit step of x_hat' = v + k_b (p - x_hat).
            vc = v[k, i] + kb * (p[k, i] - x_hat[k, i])
            x_hat[k, i] += dt * vc
            v_c[k, i] = vc
            if big_l > 0.0:
                a_model[k, i] = a_sent[k, i] + (a_model[k, i] - a_sent[k, i]) * decay
                d = big_l * (vc - z[k, i])
                if abs(d) > gains.d_max:  # anti-windup: the state follows the bound
                    d = min(max(d, -gains.d_max), gains.d_max)
                    z[k, i] = vc - d / big_l
                z[k, i] += dt * (a_model[k, i] + d)
                d_hat[k, i] = d
    return v_c, d_hat, ObserverState(x_hat, z, a_model, running)
