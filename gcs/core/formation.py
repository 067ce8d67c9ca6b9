"""One formation tick: target -> desired positions -> observers -> range-gated graph -> law.

The same compiled function serves the offline study (sim.study.lockstep, every law sample) and the
ground station (gcs.station, every control tick), so the law flown is the law studied.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from gcs.core import law, observer, topology, trajectory
from gcs.core.jit import jit
from gcs.core.mission import Mission
from gcs.core.observer import ObserverGains, ObserverState

# States older than this are not extrapolated further (they leave the graph at 0.5 s anyway).
MAX_EXTRAPOLATION_S = 0.1

EQ22_INPUTS = {
    "position_law": law.POSITION_LAW,
    "velocity_error": law.DESIRED_VELOCITY_ERROR,
    "virtual_velocity_error": law.VIRTUAL_VELOCITY_ERROR,
}


class Setup(NamedTuple):
    """A mission as arrays for the compiled core."""

    links: np.ndarray  # (N, N), links[i, j] = 1 for a declared edge j -> i
    offsets: np.ndarray  # (3, N) desired offsets from the target
    range_m: float
    adjacency_mode: int  # topology.CONSTANT or topology.WEIGHTED
    eta: float  # Eq. 37
    target_kind: int
    target_params: np.ndarray
    law: law.LawParams
    observer: ObserverGains


class Commands(NamedTuple):
    """What the law asks of every vehicle at one tick (ENU, component-major)."""

    accel: np.ndarray  # (3, N) commanded acceleration, gravity excluded (m/s^2)
    thrust_n: np.ndarray  # (N,) commanded thrust U1 (N)
    attitude: np.ndarray  # (3, N) desired phi, theta, psi (rad)
    desired_position: np.ndarray  # (3, N)
    desired_velocity: np.ndarray  # (3, N)
    adjacency: np.ndarray  # (N, N)
    spanning_tree: bool
    position: np.ndarray  # (3, N) the states the law used: brought to the tick's time


def law_params(mission: Mission) -> law.LawParams:
    """The position law's parameters from a mission."""
    c, v, lim = mission.control, mission.vehicle, mission.limits
    weight = v.mass_kg * v.gravity_mps2
    return law.LawParams(
        variant=law.IMPROVED if c.law == "improved" else law.PAPER,
        readings=law.PRINTED
        if c.law == "literal"
        else law.Readings(
            c.readings.eq11 == "absolute",
            c.readings.eq18_19_switch == "e_dot",
            EQ22_INPUTS[c.readings.eq22_23_input],
            c.readings.eq21 == "printed",
        ),
        k1=np.array(c.k1, dtype=float),
        k2=np.array(c.k2, dtype=float),
        psi_d=c.desired_yaw_rad,
        m=v.mass_kg,
        g=v.gravity_mps2,
        reaching_gain=c.improved.reaching_gain,
        boundary=c.improved.boundary_layer_mps,
        accel_limit=c.improved.accel_budget_mps2,
        tilt_max=np.radians(lim.max_tilt_deg),
        thrust_min=lim.min_thrust_to_weight * weight,
        thrust_max=lim.max_thrust_to_weight * weight,
        position_gain=c.improved.position_bandwidth_radps,
        normalise=c.improved.normalise_coupling,
    )


def observer_gains(mission: Mission) -> ObserverGains:
    """The improved law's observers (:mod:`gcs.core.observer`); none for the paper's laws."""
    im = mission.control.improved
    if mission.control.law != "improved":
        return ObserverGains(0.0, 0.0, 0.0, np.inf)
    return ObserverGains(
        im.velocity_blend_radps,
        im.disturbance_bandwidth_radps,
        im.response_lag_s,
        im.disturbance_max_mps2,
    )


def setup_from_mission(mission: Mission) -> Setup:
    """Pack a validated mission into the compiled core's arrays."""
    g = mission.graph
    return Setup(
        links=mission.links(),
        offsets=np.ascontiguousarray(mission.offsets().T),
        range_m=g.range_m,
        adjacency_mode=topology.WEIGHTED if g.adjacency == "weighted" else topology.CONSTANT,
        eta=g.eta,
        target_kind=trajectory.KINDS[mission.target.type],
        target_params=mission.target.pack(),
        law=law_params(mission),
        observer=observer_gains(mission),
    )


@jit
def desired_states(setup: Setup, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired positions, velocities, accelerations (3, N): target plus offsets (Table 2)."""
    pt, vt, at = trajectory.target_state(setup.target_kind, setup.target_params, t)
    n = setup.offsets.shape[1]
    pd = setup.offsets + pt.reshape(3, 1)
    vd = np.zeros((3, n)) + vt.reshape(3, 1)
    ad = np.zeros((3, n)) + at.reshape(3, 1)
    return pd, vd, ad


@jit
def formation_step(
    setup: Setup,
    links: np.ndarray,
    t: float,
    p: np.ndarray,
    v: np.ndarray,
    eta: np.ndarray,
    active: np.ndarray,
    obs: ObserverState,
    a_sent: np.ndarray,
    dt: np.ndarray,
    age: np.ndarray,
) -> tuple[
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    ObserverState,
    np.ndarray,
]:
    """(accel, thrust, attitude, pd, vd, adjacency, observer state, positions used) for all
    vehicles at formation time ``t`` over the declared edges ``links`` (N, N) that carried a
    state this tick (``setup.links``, or fewer: a switching topology, a lost packet), from the
    reported states, the observers' state ``obs``,
    the acceleration ``a_sent`` at the previous tick, ``dt`` (N,), each vehicle's time since
    its previous state sample (0: none new; gcs.core.observer), and ``age`` (N,), how old each
    state is at ``t``: the positions are brought to ``t`` with the blended velocity before the
    law compares them with the desired ones (a state 10 ms old on a 2 m/s helix is 2 cm
    behind)."""
    pd, vd, ad = desired_states(setup, t)
    v_c, d_hat, obs = observer.observe(obs, p, v, a_sent, active, dt, setup.observer)
    p_now = p + v_c * age.reshape(1, -1)
    a = topology.adjacency(p_now, links, setup.range_m, setup.adjacency_mode, setup.eta, active)
    acc, u1, eta_d = law.position_law(p_now, v_c, eta, pd, vd, ad, a, setup.law, d_hat)
    return acc, u1, eta_d, pd, vd, a, obs, p_now


@jit
def sample_steps(
    sampled: np.ndarray, last: np.ndarray, now: float
) -> tuple[np.ndarray, np.ndarray]:
    """(dt, age) (N,) from when each vehicle's state arrived, ``sampled``, and at the previous
    call, ``last``: dt the time between them (0: no new sample, or none before; inf: the clock
    went backwards, a reboot, which restarts the observers as a gap does), age how old each
    state is at ``now`` within [0, MAX_EXTRAPOLATION_S] (0 where unknown: ``now`` NaN)."""
    n = sampled.shape[0]
    dt = np.zeros(n)
    age = np.zeros(n)
    for i in range(n):
        step = sampled[i] - last[i]
        if np.isfinite(step):
            dt[i] = np.inf if step < 0.0 else step
        since = now - sampled[i]
        if not np.isnan(since):
            age[i] = min(max(since, 0.0), MAX_EXTRAPOLATION_S)
    return dt, age


class Formation:
    """The formation law of one mission, called once per control tick by the ground station;
    it keeps the observers' state from one tick to the next."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.setup = setup_from_mission(mission)
        self.n = mission.n
        self.observer = observer.new_state(self.n)
        self._last_t: float | None = None
        self._last_sample = np.full(self.n, np.nan)
        self._sent = np.zeros((3, self.n))

    def reset(self) -> None:
        """Forget the observers' state (after a warm-up call, before the formation starts)."""
        self.observer = observer.new_state(self.n)
        self._last_t = None
        self._last_sample = np.full(self.n, np.nan)
        self._sent = np.zeros((3, self.n))

    def sent(self, accel: np.ndarray) -> None:
        """The accelerations really sent this tick (after the safety layer), (3, N); the
        disturbance observer models the vehicles' answer to these, not to the law's wish."""
        self._sent = np.where(np.isfinite(accel), accel, 0.0)

    def commands(
        self,
        t: float,
        p: np.ndarray,
        v: np.ndarray,
        eta: np.ndarray,
        active: np.ndarray,
        sampled_at: np.ndarray | None = None,
        now: float | None = None,
    ) -> Commands:
        """Commands for formation time ``t`` from states (3, N) in one shared ENU frame;
        ``sampled_at`` (N,) is when each vehicle's state arrived (the GCS clock: receipt, not
        the vehicle's time_boot_ms, which a spoofed or rebooted vehicle can move), so the
        observers step on samples, not ticks, and each state is brought to ``now`` (the GCS
        time of this tick) before use (None: every state is new at every call, and current)."""
        if sampled_at is None:
            step = 0.0 if self._last_t is None else max(float(t) - self._last_t, 0.0)
            dt, age = np.full(self.n, step), np.zeros(self.n)
        else:
            sampled = np.ascontiguousarray(sampled_at, dtype=np.float64)
            dt, age = sample_steps(sampled, self._last_sample, math.nan if now is None else now)
            self._last_sample = sampled
        self._last_t = float(t)
        acc, u1, eta_d, pd, vd, a, self.observer, p_now = formation_step(
            self.setup,
            self.setup.links,
            float(t),
            np.ascontiguousarray(p, dtype=float),
            np.ascontiguousarray(v, dtype=float),
            np.ascontiguousarray(eta, dtype=float),
            np.asarray(active, dtype=np.bool_),
            self.observer,
            self._sent,
            dt,
            age,
        )
        self._sent = acc
        return Commands(acc, u1, eta_d, pd, vd, a, topology.has_spanning_tree(a, active), p_now)
