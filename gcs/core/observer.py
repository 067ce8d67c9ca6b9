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

from gcs.core.jit import jit


class ObserverGains(NamedTuple):
    blend: float  # k_b (rad/s); 0: v_c = v_hat
    bandwidth: float  # L (rad/s); 0: no disturbance estimate
    lag: float  # tau (s) of the vehicle's response to an acceleration command
    d_max: float  # bound on |d_hat| per axis (m/s^2)


# A gap between two samples longer than this restarts a vehicle's observers (a link gap, a
# clock jump): integrating across it would only carry stale state forward.
MAX_SAMPLE_GAP_S = 0.5


class ObserverState(NamedTuple):
    """Per vehicle (3, N): filtered position, the last reported velocity, DOB state, modelled
    acceleration, the last blended velocity and disturbance estimate; and (N,) whether each
    vehicle's observers run (a vehicle joins from its current state)."""

    x_hat: np.ndarray
    v_prev: np.ndarray
    z: np.ndarray
    a_model: np.ndarray
    v_c: np.ndarray
    d_hat: np.ndarray
    running: np.ndarray


def new_state(n: int) -> ObserverState:
    """Observers of ``n`` vehicles, not yet started."""
    z = np.zeros((3, n))
    return ObserverState(
        z, z.copy(), z.copy(), z.copy(), z.copy(), z.copy(), np.zeros(n, dtype=np.bool_)
    )


@jit
def observe(
    state: ObserverState,
    p: np.ndarray,
    v: np.ndarray,
    a_sent: np.ndarray,
    active: np.ndarray,
    dt: np.ndarray,
    gains: ObserverGains,
) -> tuple[np.ndarray, np.ndarray, ObserverState]:
    """(v_c, d_hat, new state) from the reported positions and velocities (3, N) and the
    acceleration sent at the previous tick ``a_sent`` (3, N). ``dt`` (N,) is, per vehicle, the
    time since its previous sample: the observers step on the vehicle's own samples, exactly for
    any interval, so a tick that finds no new sample (0) or two (a late tick) changes nothing
    (on the tick grid a repeated sample reads as a velocity step of k_b v dt, 0.4 m/s at
    2 m/s, and the law chatters). Per sample of interval h the filter predicts
    x_hat + h v_prev and corrects by 1 - exp(-k_b h) of the gap to p: the exact step of
    x_hat' = v + k_b (p - x_hat) with v, p held over h. A vehicle that is not ``active``, or
    whose samples are MAX_SAMPLE_GAP_S apart, stops its observers; they start again from its
    reported state with d_hat = 0 (so does every vehicle at the first tick)."""
    n = p.shape[1]
    x_hat = state.x_hat.copy()
    v_prev = state.v_prev.copy()
    z = state.z.copy()
    a_model = state.a_model.copy()
    v_c = state.v_c.copy()
    d_hat = state.d_hat.copy()
    running = state.running.copy()
    kb, big_l = gains.blend, gains.bandwidth
    for i in range(n):
        h = dt[i]
        if not active[i] or h > MAX_SAMPLE_GAP_S:
            running[i] = False
        if not active[i]:
            for k in range(3):
                v_c[k, i] = v[k, i]
            continue
        if not running[i]:
            running[i] = True
            for k in range(3):
                x_hat[k, i] = p[k, i]
                v_prev[k, i] = v[k, i]
                z[k, i] = v[k, i]
                a_model[k, i] = 0.0
                v_c[k, i] = v[k, i]
                d_hat[k, i] = 0.0
            continue
        if h <= 0.0:
            continue  # no new sample: v_c and d_hat as at the last one
        follow = 1.0 - np.exp(-kb * h)
        decay = np.exp(-h / gains.lag) if gains.lag > 0.0 else 0.0
        for k in range(3):
            predicted = x_hat[k, i] + h * v_prev[k, i]
            x_hat[k, i] = predicted + follow * (p[k, i] - predicted)
            vc = v[k, i] + kb * (p[k, i] - x_hat[k, i])
            v_c[k, i] = vc
            v_prev[k, i] = v[k, i]
            if big_l > 0.0:
                a_model[k, i] = a_sent[k, i] + (a_model[k, i] - a_sent[k, i]) * decay
                zk = z[k, i] + h * (a_model[k, i] + d_hat[k, i])
                d = big_l * (vc - zk)
                if abs(d) > gains.d_max:  # anti-windup: the state follows the bound
                    d = min(max(d, -gains.d_max), gains.d_max)
                    zk = vc - d / big_l
                z[k, i] = zk
                d_hat[k, i] = d
    return v_c, d_hat, ObserverState(x_hat, v_prev, z, a_model, v_c, d_hat, running)
