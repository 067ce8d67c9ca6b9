"""The offline study: the paper's runs in lockstep, their metrics, tables, JSON and figures."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from gcs.core import frames, metrics, topology
from gcs.core.formation import setup_from_mission
from gcs.core.mission import Mission
from sim.model import inner
from sim.model.disturbances import ErrorModel, EstimateErrors, Gusts
from sim.model.dynamics import airframe, initial_state
from sim.study import lockstep

Conditions = Literal["paper", "px4"]
CONDITIONS: tuple[Conditions, ...] = ("paper", "px4")
# What ``--conditions px4`` samples the law at: the ground station's default control rate; and
# the latency a ground station adds to it, in law samples (a state up to one tick old, the
# setpoint out at the next tick: measured 5-20 ms arrival -> setpoint, docs/gcs.md).
FLIGHT_CONTROL_RATE_HZ = 50.0
FLIGHT_DELAY_SAMPLES = 1

LOSS_STREAM = 17  # per-edge packet loss's generator: default_rng([seed, this])
CHUNK_S = 1.0  # progress granularity; the compiled loop runs a whole chunk per call
DIVERGED_M = 1e3  # a run whose error passes this is stopped and reported as diverged


@dataclass
class RunResult:
    """One mission under one law and adjacency mode."""

    mission: Mission
    trace: lockstep.Trace
    diverged_at_s: float | None
    eigenvalues: np.ndarray
    attitude_loop: inner.AttitudeLoopKind
    control_rate_hz: float | None
    conditions: Conditions = "paper"
    wind_mps2: float = 0.0
    pos_err: np.ndarray = field(init=False)  # (K, 3, N)
    att_err: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.pos_err = self.trace.p - self.trace.pd
        self.seen_err = self.trace.p_seen - self.trace.pd  # as the vehicles' estimates report
        self.att_err = lockstep.attitude_error(self.trace)

    @property
    def label(self) -> str:
        return f"{self.mission.name}/{self.mission.graph.adjacency}/{self.mission.control.law}"

    def summary(self) -> dict[str, Any]:
        """The JSON record of this run (the schema of issue 2)."""
        t = self.trace.t
        pos_rmse = metrics.rmse(self.pos_err)
        att_rmse = metrics.rmse(self.att_err)
        after10 = metrics.rmse(self.pos_err, t >= metrics.AFTER_S)
        seen10 = metrics.rmse(self.seen_err, t >= metrics.AFTER_S)
        att10 = metrics.rmse(self.att_err, t >= metrics.AFTER_S)
        seen_rmse = metrics.rmse(self.seen_err)
        seen_final = np.linalg.norm(self.seen_err[-1], axis=0)
        last = t >= t[-1] - metrics.FINAL_WINDOW_S
        seen_settled = np.linalg.norm(self.seen_err[last].mean(axis=0), axis=0)
        final = np.linalg.norm(self.pos_err[-1], axis=0)
        settle_p = metrics.settling_times(t, self.pos_err, metrics.POSITION_BAND_M)
        settle_a = metrics.settling_times(t, self.att_err, metrics.ATTITUDE_BAND_RAD)
        settle = np.vstack([settle_p, settle_a])
        stats_p = metrics.axis_statistics(self.pos_err)
        stats_a = metrics.axis_statistics(self.att_err)
        uavs = []
        for i, vid in enumerate(self.mission.vehicle_ids):
            uavs.append(
                {
                    "id": vid,
                    "pos_rmse_m": _num(pos_rmse[i]),
                    "att_rmse_rad": _num(att_rmse[i]),
                    "seen_pos_rmse_m": _num(seen_rmse[i]),
                    "pos_rmse_after_10s_m": _num(after10[i]),
                    "seen_pos_rmse_after_10s_m": _num(seen10[i]),
                    "final_seen_pos_err_m": _num(seen_final[i]),
                    "final_mean_seen_pos_err_m": _num(seen_settled[i]),
                    "att_rmse_after_10s_rad": _num(att10[i]),
                    "final_pos_err_m": _num(final[i]),
                    "settling_s": {ax: _num(settle[a, i]) for a, ax in enumerate(metrics.AXES)},
                }
            )
        return {
            "mission": self.mission.name,
            "adjacency": self.mission.graph.adjacency,
            "law": self.mission.control.law,
            "attitude_loop": self.attitude_loop,
            "control_rate_hz": self.control_rate_hz,
            "conditions": self.conditions,
            "wind_mps2": self.wind_mps2,
            "duration_s": self.mission.duration_s,
            "step_s": self.mission.run.step_s,
            "diverged_at_s": self.diverged_at_s,
            "laplacian_eigenvalues": [[_num(z.real), _num(z.imag)] for z in self.eigenvalues],
            "settling_band": {
                "position_m": metrics.POSITION_BAND_M,
                "attitude_rad": metrics.ATTITUDE_BAND_RAD,
            },
            "axis_statistics": {
                name: {
                    ax: _num(v)
                    for ax, v in zip(
                        metrics.AXES, np.concatenate([stats_p[name], stats_a[name]]), strict=True
                    )
                }
                for name in ("mean", "mse", "mae")
            },
            "uavs": uavs,
        }


def _num(value: float) -> float | None:
    """A JSON number, or null for NaN / infinity (a signal that never settled, a divergence)."""
    value = float(value)
    return value if np.isfinite(value) else None


def formation_eigenvalues(mission: Mission) -> np.ndarray:
    """Laplacian eigenvalues of the graph gated at the desired formation's own distances."""
    setup = setup_from_mission(mission)
    a = topology.adjacency(
        setup.offsets,
        setup.links,
        setup.range_m,
        setup.adjacency_mode,
        setup.eta,
        np.ones(mission.n, dtype=np.bool_),
    )
    return topology.laplacian_eigenvalues(a)


def run(
    mission: Mission,
    on_progress: Callable[[int], None] | None = None,
    attitude_loop: inner.AttitudeLoopKind | None = None,
    control_rate_hz: float | None = None,
    conditions: Conditions = "paper",
    wind_mps2: float = 0.0,
    seed: int = 0,
    delay_samples: int | None = None,
    link_schedule: np.ndarray | None = None,
    edge_loss: float = 0.0,
    state_delay_samples: int = 0,
) -> RunResult:
    """Simulate one mission for its duration at its step.

    ``conditions``: ``paper``, the paper's model as printed (no drag, the truth as the law's
    input, the mission's own attitude loop, the law at every step); ``px4``, what a flight
    against PX4 SITL meets (the mission's ``[vehicle]`` drag, damping and thrust lag, its
    ``[vehicle.estimator]`` errors in what the law sees, PX4's attitude loop, the law at 50 Hz
    and one sample late).
    ``attitude_loop`` (:mod:`sim.model.inner`) and ``control_rate_hz`` (None: the conditions'
    default; under ``paper``, every step) override; ``wind_mps2`` adds gusts; ``seed`` seeds
    errors and gusts. ``delay_samples``: the law's output reaches the vehicles this many law
    samples late (None: the conditions' default, one under ``px4``, none under ``paper``).
    ``link_schedule`` (S, N, N): the declared edges of each chunk of CHUNK_S seconds in turn (a
    switching topology; the last holds to the end; None: the mission's edges throughout).
    ``edge_loss``: each edge's state is lost, independently, with this probability at each law
    sample, and the edge is out of the graph for that sample (seeded by ``seed`` on a stream of
    its own, LOSS_STREAM). ``state_delay_samples``: the law sees the positions and velocities
    this many law samples after they were measured (the attitude as it is: the inner loop's).
    ``on_progress(steps)`` after chunks."""
    real = conditions == "px4"
    loop_kind = attitude_loop or ("px4" if real else "mission")
    if control_rate_hz is None and real:
        control_rate_hz = FLIGHT_CONTROL_RATE_HZ
    dt = mission.run.step_s
    steps = round(mission.duration_s / dt) + 1  # samples at t = 0, dt, ..., duration
    setup = setup_from_mission(mission)
    loop = inner.for_mission(mission, loop_kind)
    af = airframe(mission, real=real)
    x0 = initial_state(mission.initial_positions, mission.initial_attitudes)
    if delay_samples is None:
        delay_samples = FLIGHT_DELAY_SAMPLES if real else 0
    state = lockstep.new_loop(x0, delay_samples, state_delay_samples)
    law_every = 1 if control_rate_hz is None else max(1, round(1.0 / (control_rate_hz * dt)))
    trace = lockstep.new_trace(steps, mission.n)
    chunk = max(1, round(CHUNK_S / dt))
    draw = _disturbances(mission, real, wind_mps2, seed, law_every * dt)
    delivered = _deliveries(mission.n, edge_loss, seed)
    done = 0
    diverged_at = None
    while done < steps:
        count = min(chunk, steps - done)
        samples = len(range(-(-done // law_every) * law_every, done + count, law_every))
        if link_schedule is not None:
            links = link_schedule[min(done // chunk, len(link_schedule) - 1)]
            setup = setup._replace(links=np.ascontiguousarray(links, dtype=np.float64))
        state = lockstep.run_steps(
            setup,
            loop,
            af,
            state,
            done,
            count,
            dt,
            law_every,
            draw(samples),
            trace,
            delivered(samples),
        )
        x = state.x
        done += count
        if on_progress is not None:
            on_progress(count)
        err = trace.p[done - 1] - trace.pd[done - 1]
        if not (np.all(np.isfinite(x)) and np.all(np.abs(err) < DIVERGED_M)):
            diverged_at = float(trace.t[done - 1])
            if on_progress is not None:
                on_progress(steps - done)
            trace = lockstep.Trace(*(a[:done] for a in trace))
            break
    eigenvalues = formation_eigenvalues(mission)
    return RunResult(
        mission,
        trace,
        diverged_at,
        eigenvalues,
        loop_kind,
        control_rate_hz,
        conditions,
        wind_mps2,
    )


def _deliveries(n: int, loss: float, seed: int) -> Callable[[int], np.ndarray]:
    """A source of the next ``count`` law samples' delivered edges, (count, N, N) 0/1, each
    edge kept with probability 1 - ``loss`` (empty when nothing is lost)."""
    if loss <= 0.0:
        return lambda count: np.zeros((0, n, n))
    rng = np.random.default_rng([seed, LOSS_STREAM])
    return lambda count: (rng.random((count, n, n)) >= loss).astype(np.float64)


def _disturbances(
    mission: Mission, real: bool, wind_mps2: float, seed: int, period: float
) -> Callable[[int], np.ndarray]:
    """A source of the next ``count`` law samples' estimate errors and gusts, (count, 9, N),
    ENU (empty when there are none)."""
    n = mission.n
    rng = np.random.default_rng(seed)
    model = ErrorModel.from_mission(mission.vehicle.estimator) if real else ErrorModel.ideal()
    errors = EstimateErrors(model, n, rng)
    gusts = Gusts(wind_mps2, n, rng)
    if model.is_ideal and wind_mps2 <= 0:
        return lambda count: np.zeros((0, lockstep.DISTURBANCE_ROWS, n))

    def draw(count: int) -> np.ndarray:
        out = np.empty((count, lockstep.DISTURBANCE_ROWS, n))
        for j in range(count):
            e = errors.step(period)
            out[j, lockstep.POSITION_ERROR] = frames.enu_ned(e.position).T
            out[j, lockstep.VELOCITY_ERROR] = frames.enu_ned(e.velocity).T
            out[j, lockstep.GUST] = gusts.step(period)
            level = np.zeros_like(e.attitude)
            out[j, lockstep.ATTITUDE_ERROR] = frames.wrap_pi(
                frames.euler_enu_ned(e.attitude) - frames.euler_enu_ned(level)
            ).T
        return out

    return draw


def write_json(results: list[RunResult], path: Path) -> None:
    """The study's JSON: {"runs": [...]} (issue 2's schema, plus settling bands and Table 8)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"runs": [r.summary() for r in results]}, indent=1) + "\n")
