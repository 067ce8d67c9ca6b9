"""The offline closed loop: formation law, desired-angle reference, attitude law and Eq. 4, in
lockstep at one fixed step (the study's runs; no I/O, no clock).

Each step at time t_k: the position law, its observers and the graph from the reported states
(gcs.core.formation; sampled every ``law_every`` steps and held in between, as a ground station
does), the reference of the desired angles (sim.model.reference), the attitude inputs
(sim.model.attitude), the rotors' thrust lag, then one RK4 step of the model with all inputs
held (sim.model.dynamics). What the law sees is the truth plus the estimate errors of
:mod:`sim.model.disturbances`, and the model feels gusts, when :func:`sim.study.runner.run`
draws them (the study's ``--conditions px4``); the airframe's drag is in Eq. 4's rows. The
compiled :func:`run_steps` runs a chunk of steps so a caller can show progress between chunks
at no cost to the loop.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs.core.formation import Setup, desired_states, formation_step
from gcs.core.jit import jit
from gcs.core.observer import ObserverState, new_state
from sim.model import plant
from sim.model.attitude import wrap
from sim.model.dynamics import Airframe, thrust_lag
from sim.model.inner import InnerLoop

# Rows of the per-sample disturbance array: position error, velocity error (both ENU, added to
# what the law sees), gust acceleration (ENU), attitude error (ENU / FLU angles: the vehicle
# holds its estimated attitude, so its true one is off by this), each held until the next sample.
POSITION_ERROR = slice(0, 3)
VELOCITY_ERROR = slice(3, 6)
GUST = slice(6, 9)
ATTITUDE_ERROR = slice(9, 12)
DISTURBANCE_ROWS = 12


class Trace(NamedTuple):
    """Samples at every step: time (K,), and (K, 3, N) true positions, positions as the law's
    estimate reports them (the truth without estimate errors), desired positions, angles and
    desired angles."""

    t: np.ndarray
    p: np.ndarray
    p_seen: np.ndarray
    pd: np.ndarray
    eta: np.ndarray
    eta_d: np.ndarray


class LoopState(NamedTuple):
    """What the loop carries from one chunk to the next: the model's state (12, N), the angle
    reference (3, 3, N), the law's held output (4, N: U1, desired angles), the rotors' thrust
    (N,), the observers, the last commanded acceleration (3, N), the law's outputs on their
    way to the vehicles (D + 1, 4, N: a ground station's latency of D law samples), and the
    states on their way to the law (S + 1, 6, N: position and velocity as seen, S law samples
    late)."""

    x: np.ndarray
    ref: np.ndarray
    held: np.ndarray
    thrust: np.ndarray
    obs: ObserverState
    accel: np.ndarray
    pipe: np.ndarray
    seen: np.ndarray


def new_trace(steps: int, n: int) -> Trace:
    """Preallocated samples for ``steps`` steps of ``n`` vehicles."""
    return Trace(
        np.zeros(steps),
        np.zeros((steps, 3, n)),
        np.zeros((steps, 3, n)),
        np.zeros((steps, 3, n)),
        np.zeros((steps, 3, n)),
        np.zeros((steps, 3, n)),
    )


def new_loop(x: np.ndarray, delay_samples: int = 0, state_delay_samples: int = 0) -> LoopState:
    """The loop at rest in state ``x`` (12, N), nothing commanded yet; the law's output reaches
    the vehicles ``delay_samples`` law samples after it is computed, and the law sees the
    vehicles' states ``state_delay_samples`` law samples after they were measured."""
    n = x.shape[1]
    return LoopState(
        x,
        np.zeros((3, 3, n)),
        np.zeros((4, n)),
        np.zeros(n),
        new_state(n),
        np.zeros((3, n)),
        np.zeros((delay_samples + 1, 4, n)),
        np.zeros((state_delay_samples + 1, 6, n)),
    )


@jit
def _through(pipe: np.ndarray, value: np.ndarray, first: bool) -> np.ndarray:
    """Push ``value`` into a delay line ``pipe`` (D + 1, ...) and give what leaves it: the value
    pushed D pushes ago (on the ``first`` push the line fills with it: at rest before t = 0), as
    a view into the line, good until the next push."""
    depth = pipe.shape[0]
    for d in range(depth - 1):
        pipe[d] = pipe[d + 1]
    pipe[depth - 1] = value
    if first:
        for d in range(depth - 1):
            pipe[d] = value
    return pipe[0]


@jit
def run_steps(
    setup: Setup,
    inner: InnerLoop,
    af: Airframe,
    state: LoopState,
    k0: int,
    steps: int,
    dt: float,
    law_every: int,
    disturbance: np.ndarray,
    trace: Trace,
    delivered: np.ndarray,
) -> LoopState:
    """Run steps k0 .. k0 + steps - 1 from ``state``, writing samples into ``trace``; returns
    the new state. The position law runs every ``law_every``-th step and its output is held in
    between (1: every step). ``disturbance`` (J, 12, N) holds the estimate errors and gusts of
    the law samples of this chunk, in order (J = 0: none); ``delivered`` (J, N, N), which
    declared edges carried their state at each of those samples (J = 0: all of them)."""
    x, ref, held, thrust, obs, a_prev, pipe, seen = state
    n = x.shape[1]
    active = np.ones(n, dtype=np.bool_)
    omega_r = np.zeros(n)
    gust = np.zeros((3, n))
    p_error = np.zeros((3, n))
    att_error = np.zeros((3, n))
    u = np.zeros((4, n))
    lag = thrust_lag(af, dt)
    sample_dt = np.full(n, law_every * dt)
    fresh = np.zeros(n)  # every state is sampled when the law runs
    links = setup.links
    j = 0
    for k in range(k0, k0 + steps):
        t = k * dt
        p = np.ascontiguousarray(x[0:3])
        v = np.ascontiguousarray(x[3:6])
        eta = np.ascontiguousarray(x[6:9])
        if k % law_every == 0:
            v_seen = v
            if disturbance.shape[0] > 0:
                p_error = np.ascontiguousarray(disturbance[j, POSITION_ERROR])
                v_seen = v + disturbance[j, VELOCITY_ERROR]
                gust = np.ascontiguousarray(disturbance[j, GUST])
                att_error = np.ascontiguousarray(disturbance[j, ATTITUDE_ERROR])
            if delivered.shape[0] > 0:
                links = setup.links * delivered[j]
            j += 1
            measured = np.empty((6, n))
            measured[0:3] = p + p_error
            measured[3:6] = v_seen
            late = _through(seen, measured, k == 0)
            acc, u1, eta_d, pd, _, _, obs, _ = formation_step(
                setup,
                links,
                t,
                np.ascontiguousarray(late[0:3]),
                np.ascontiguousarray(late[3:6]),
                eta,
                active,
                obs,
                a_prev,
                sample_dt,
                fresh,
            )
            a_prev = acc
            out = np.empty((4, n))
            out[0] = u1
            out[1:4] = eta_d
            held[:] = _through(pipe, out, k == 0)
        else:
            pd, _, _ = desired_states(setup, t)
        eta_d = np.ascontiguousarray(held[1:4]) - att_error
        if k == 0:
            ref[0] = eta_d  # at rest on the first command: no derivative kick
            thrust[:] = held[0]
        trace.t[k] = t
        trace.p[k] = p
        trace.p_seen[k] = p + p_error
        trace.pd[k] = pd
        trace.eta[k] = eta
        for a in range(3):
            trace.eta_d[k, a] = eta_d[a]
        target = np.minimum(held[0], af.thrust_max)
        x, ref, thrust = plant.step(
            x, ref, thrust, eta_d, target, lag, af, inner, dt, gust, u, omega_r
        )
    return LoopState(x, ref, held, thrust, obs, a_prev, pipe, seen)


def attitude_error(trace: Trace) -> np.ndarray:
    """(K, 3, N) angle minus desired angle, wrapped (Eq. 25)."""
    return wrap(trace.eta - trace.eta_d)
