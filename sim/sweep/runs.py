"""One sweep run: its mission and study options from its axis values, the study run
(:func:`sim.study.runner.run`, the compiled lockstep core) and its reduction to metrics; batches
of runs as a Dask worker executes them.

The edge set: the mission's, or (``graph_p``) a seeded Erdos-Renyi directed graph, each
ordered pair j -> i an edge with probability graph_p, drawn once per run. Switching topology, on
those edges, at every chunk of the runner (CHUNK_S = 1 s): each edge a two-state Markov chain
(a live edge drops with probability 1 - exp(-edge_drop_per_s), a dropped one returns with
1 - exp(-edge_return_per_s)), and/or periodic (down for edge_down_s of every edge_period_s from
a random phase of its own, at chunk resolution); an edge is live when both say so. Per-edge
packet loss (``edge_loss``) acts at every law sample (sim.study.runner). Each draw has a stream
of its own, seeded by the run's seed. The spanning-tree condition (Section 2.1) is checked on
the graph the switching leaves (declared and live edges, in range; a lost packet is not a
switch) every UPTIME_STEP_S of the run.
"""

from __future__ import annotations

import copy
import functools
import math
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.core import metrics, topology
from gcs.core.formation import setup_from_mission
from gcs.core.mission import LAWS, Mission, MissionError, parse_mission
from sim.study import runner
from sim.sweep.spec import AXIS_NAMES, AxisValue, Bar, RunSpec

UPTIME_STEP_S = 0.01
SWITCHING_STREAM = 13  # the switching schedule's generator: default_rng([seed, this])
PERIODIC_STREAM = 23  # the periodic schedule's phases
GRAPH_STREAM = 19  # the random graph's edges
_ESTIMATOR_SIGMAS = (
    "position_sigma_m",
    "velocity_sigma_mps",
    "attitude_sigma_rad",
    "attitude_bias_rad",
    "attitude_offset_rad",
    "white_position_m",
    "white_velocity_mps",
)
# The metrics of a run, one column each (per-UAV lists first), docs/sweeps.md.
PER_UAV = ("rmse_m", "rmse_after_10s_m", "settling_s", "final_error_m")
SCALARS = (
    "worst_rmse_m",
    "worst_rmse_after_10s_m",
    "worst_true_rmse_after_10s_m",
    "worst_settling_s",
    "worst_final_error_m",
    "max_tilt_deg",
    "max_thrust_to_weight",
    "spanning_tree_uptime",
    "diverged_at_s",
)


@dataclass(frozen=True)
class Base:
    """What every run of a sweep shares: the missions it names (validated, dumped, by name),
    the base mission's name, the fixed duration and step, the success bar."""

    missions: dict[str, dict[str, Any]]
    mission: str
    duration_s: float | None
    step_s: float | None
    bar: Bar


@dataclass(frozen=True)
class Prepared:
    """A run ready for :func:`sim.study.runner.run`."""

    mission: Mission
    conditions: runner.Conditions
    control_rate_hz: float | None
    wind_mps2: float
    seed: int
    delay_samples: int | None
    link_schedule: np.ndarray | None
    edge_loss: float
    state_delay_samples: int


# The axes that change the mission itself (the others are options of the study's run).
MISSION_AXES = (
    "mission",
    "shape",
    "n",
    "law",
    "adjacency",
    "eta",
    "range_m",
    "drag_per_s",
    "k1_scale",
    "k2_scale",
    "estimator_scale",
)


def mission_of(base: Base, axes: dict[str, AxisValue], source: str) -> Mission:
    """The base mission with a run's axis values in it, validated (MissionError naming
    ``source`` and the mission key when a value takes it out of the schema's bounds)."""
    if axes["shape"] is not None:
        n = None if axes["n"] is None else int(axes["n"])
        try:
            data = copy.deepcopy(_generated(str(axes["shape"]), n))
        except MissionError as exc:
            raise MissionError(f"{source}: {exc}") from None
    else:
        data = copy.deepcopy(base.missions[str(axes["mission"] or base.mission)])
    _set(data, "run", "duration_s", base.duration_s)
    _set(data, "run", "step_s", base.step_s)
    _set(data, "control", "law", axes["law"])
    _set(data, "graph", "adjacency", axes["adjacency"])
    _set(data, "graph", "eta", axes["eta"])
    _set(data, "graph", "range_m", axes["range_m"])
    _set(data, "vehicle", "drag_per_s", axes["drag_per_s"])
    for key, scale in (("k1", axes["k1_scale"]), ("k2", axes["k2_scale"])):
        if scale is not None:
            data["control"][key] = [float(scale) * k for k in data["control"][key]]
    if axes["estimator_scale"] is not None:
        estimator = data["vehicle"]["estimator"]
        for key in _ESTIMATOR_SIGMAS:
            estimator[key] = np.multiply(estimator[key], float(axes["estimator_scale"])).tolist()
    return parse_mission(data, source)


@functools.lru_cache(maxsize=64)
def _generated(shape: str, n: int | None) -> dict[str, Any]:
    """``python -m gcs mission new SHAPE --n N``'s mission, decoded, once per worker and shape
    (MissionError, naming the axis, when the shape does not take that N)."""
    # The generator is the ground station's tool (gcs.mission_tool), a layer above this one
    # (tests/test_layers.py): imported only by sweeps that generate.
    from gcs import mission_tool

    try:
        return tomllib.loads(mission_tool.generate(shape, n))
    except mission_tool.Refused as exc:  # "--n: ...": the option is the axis here
        raise MissionError(str(exc).removeprefix("--")) from None


def check(base: Base, specs: list[RunSpec], source: str) -> None:
    """Every distinct mission the runs ask for validates (MissionError otherwise), before any
    runs: one bad value fails the sweep at once, not a worker's batch later."""
    seen = set()
    for spec in specs:
        key = tuple(spec.axes[name] for name in MISSION_AXES)
        if key not in seen:
            seen.add(key)
            shown = ", ".join(
                f"{n} = {v}" for n, v in zip(MISSION_AXES, key, strict=True) if v is not None
            )
            mission_of(base, spec.axes, f"{source}: the run with {shown or 'no axes'}")


def prepare(base: Base, spec: RunSpec) -> Prepared:
    """The mission and the study's options a run's axis values ask for."""
    ax = spec.axes
    mission = mission_of(base, ax, f"run {spec.run_id}")
    conditions: runner.Conditions = "px4" if ax["conditions"] == "px4" else "paper"
    rate = None if ax["control_rate_hz"] is None else float(ax["control_rate_hz"])
    hz = rate or (runner.FLIGHT_CONTROL_RATE_HZ if conditions == "px4" else None)
    law_every = 1 if hz is None else max(1, round(1.0 / (hz * mission.run.step_s)))
    sample_s = law_every * mission.run.step_s  # as the runner samples
    delay = None if ax["delay_s"] is None else round(float(ax["delay_s"]) / sample_s)
    state_delay = 0 if ax["state_delay_s"] is None else round(float(ax["state_delay_s"]) / sample_s)
    wind = 0.0 if ax["wind_mps2"] is None else float(ax["wind_mps2"])
    loss = 0.0 if ax["edge_loss"] is None else float(ax["edge_loss"])
    schedule = schedule_of(mission, spec)
    return Prepared(mission, conditions, rate, wind, spec.seed, delay, schedule, loss, state_delay)


def schedule_of(mission: Mission, spec: RunSpec) -> np.ndarray | None:
    """(chunks, N, N) the declared edges live in each chunk of CHUNK_S (the random graph's, or
    the mission's, switched), or None: the mission's edges throughout."""
    ax, seed = spec.axes, spec.seed
    period, down = ax["edge_period_s"], ax["edge_down_s"]
    periodic = period is not None and down is not None
    if ax["graph_p"] is None and not ax["edge_drop_per_s"] and not periodic:
        return None
    links = mission.links()
    if ax["graph_p"] is not None:
        links = random_links(
            mission.n, float(ax["graph_p"]), np.random.default_rng([seed, GRAPH_STREAM])
        )
    chunks = math.ceil(mission.duration_s / runner.CHUNK_S) + 1
    live = np.ones((chunks, *links.shape))
    if ax["edge_drop_per_s"]:
        returns = 1.0 if ax["edge_return_per_s"] is None else float(ax["edge_return_per_s"])
        rng = np.random.default_rng([seed, SWITCHING_STREAM])
        drop = float(ax["edge_drop_per_s"])
        live *= markov_schedule(links, drop, returns, chunks, runner.CHUNK_S, rng)
    if period is not None and down is not None:
        rng = np.random.default_rng([seed, PERIODIC_STREAM])
        live *= periodic_schedule(links, float(period), float(down), chunks, runner.CHUNK_S, rng)
    return live * links


def random_links(n: int, p: float, rng: np.random.Generator) -> np.ndarray:
    """(N, N) 0/1: each ordered pair j -> i (i != j) an edge with probability ``p``."""
    links = (rng.random((n, n)) < p).astype(np.float64)
    np.fill_diagonal(links, 0.0)
    return links


def periodic_schedule(
    links: np.ndarray,
    period_s: float,
    down_s: float,
    chunks: int,
    chunk_s: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """(chunks, N, N): each declared edge down for ``down_s`` of every ``period_s``, from a
    phase of its own drawn uniformly in [0, period), as seen at the start of each chunk."""
    phase = rng.uniform(0.0, period_s, links.shape)
    t = np.arange(chunks)[:, None, None] * chunk_s
    up = np.mod(t + phase, period_s) >= down_s
    return (up & (links > 0)).astype(np.float64)


def _set(data: dict[str, Any], section: str, key: str, value: Any) -> None:
    if value is not None:
        data[section][key] = value


def markov_schedule(
    links: np.ndarray,
    drop_per_s: float,
    return_per_s: float,
    chunks: int,
    chunk_s: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """(chunks, N, N) declared edges live in each chunk: every edge starts live and is a
    two-state Markov chain stepped once per chunk."""
    p_drop = 1.0 - math.exp(-drop_per_s * chunk_s)
    p_return = 1.0 - math.exp(-return_per_s * chunk_s)
    live = links > 0
    out = np.empty((chunks, *links.shape))
    for c in range(chunks):
        if c > 0:
            u = rng.random(links.shape)
            live = np.where(live, u >= p_drop, u < p_return) & (links > 0)
        out[c] = live
    return out


def execute(base: Base, spec: RunSpec) -> dict[str, Any]:
    """Run one sweep run and reduce it to its row: id, seed, every axis value, every metric."""
    p = prepare(base, spec)
    result = runner.run(
        p.mission,
        None,
        None,
        p.control_rate_hz,
        p.conditions,
        p.wind_mps2,
        p.seed,
        p.delay_samples,
        p.link_schedule,
        p.edge_loss,
        p.state_delay_samples,
    )
    row: dict[str, Any] = {"run_id": spec.run_id, "seed": spec.seed}
    row.update({name: spec.axes[name] for name in AXIS_NAMES})
    row.update(reduce(result, p.link_schedule, base.bar))
    return row


def run_batch(base: Base, specs: list[RunSpec]) -> list[dict[str, Any]]:
    """The rows of a batch of runs, in order (one Dask task)."""
    return [execute(base, spec) for spec in specs]


def warm_up(base: Base) -> None:
    """Compile every kernel a sweep's runs use (once per worker process; numba's disk cache
    makes it a load after the first): a short run of each law under each conditions, with gusts,
    delay and switching."""
    name = base.mission
    short = Base(base.missions, name, 0.05, None, base.bar)
    for law in LAWS:
        for conditions in runner.CONDITIONS:
            axes: dict[str, Any] = {a: None for a in AXIS_NAMES}
            axes.update(law=law, conditions=conditions, wind_mps2=0.5, delay_s=0.02)
            axes.update(state_delay_s=0.02)
            axes.update(edge_drop_per_s=1.0, edge_loss=0.1)
            execute(short, RunSpec("warm-up", 0, axes))


def reduce(result: runner.RunResult, schedule: np.ndarray | None, bar: Bar) -> dict[str, Any]:
    """A study run's metrics (pure): per UAV the RMSE over the run and after 10 s, the settling
    time (the last of x, y, z into the 0.05 m band; NaN: never) and the final error, all of the
    error as the vehicles' estimates report it (the truth's under ``paper`` conditions); the
    worst of each, the truth's RMSE after 10 s, the largest tilt, the largest thrust to weight
    the motion needed (|p'' + g| / g: the rotors' thrust when no drag or gust acts), the
    fraction of the run with a spanning tree, when it diverged, and success against ``bar``."""
    trace, t = result.trace, result.trace.t
    err = result.seen_err
    after = t >= metrics.AFTER_S
    rmse = metrics.rmse(err)
    rmse10 = metrics.rmse(err, after)
    settle = metrics.settling_times(t, err, metrics.POSITION_BAND_M).max(axis=0)
    final = np.linalg.norm(err[-1], axis=0)
    phi, theta = trace.eta[:, 0], trace.eta[:, 1]
    tilt = np.degrees(np.arccos(np.clip(np.cos(phi) * np.cos(theta), -1.0, 1.0)))
    out: dict[str, Any] = {
        "rmse_m": rmse.tolist(),
        "rmse_after_10s_m": rmse10.tolist(),
        "settling_s": settle.tolist(),
        "final_error_m": final.tolist(),
        "worst_rmse_m": float(rmse.max()),
        "worst_rmse_after_10s_m": float(rmse10.max()),
        "worst_true_rmse_after_10s_m": float(metrics.rmse(result.pos_err, after).max()),
        "worst_settling_s": float(settle.max()),  # NaN when one never settled
        "worst_final_error_m": float(final.max()),
        "max_tilt_deg": float(tilt.max()),
        "max_thrust_to_weight": _max_thrust_to_weight(result),
        "spanning_tree_uptime": spanning_tree_uptime(result, schedule),
        "diverged_at_s": math.nan if result.diverged_at_s is None else result.diverged_at_s,
    }
    out["success"] = _success(out, bar)
    return out


def _success(m: dict[str, Any], bar: Bar) -> bool:
    ok = math.isnan(m["diverged_at_s"]) and m["worst_rmse_after_10s_m"] <= bar.rmse_after_10s_m
    if bar.settled_by_s is not None:
        ok = ok and m["worst_settling_s"] <= bar.settled_by_s  # NaN: never settled, fails
    if bar.min_uptime is not None:
        ok = ok and m["spanning_tree_uptime"] >= bar.min_uptime
    return bool(ok)


def _max_thrust_to_weight(result: runner.RunResult) -> float:
    p, dt = result.trace.p, result.mission.run.step_s
    if p.shape[0] < 3:
        return math.nan
    g = result.mission.vehicle.gravity_mps2
    accel = (p[2:] - 2.0 * p[1:-1] + p[:-2]) / (dt * dt)
    accel[:, 2] += g
    return float(np.linalg.norm(accel, axis=1).max() / g)


def spanning_tree_uptime(result: runner.RunResult, schedule: np.ndarray | None) -> float:
    """The fraction of instants, every UPTIME_STEP_S, at which the graph the law sees (declared,
    live and in-range edges between the positions it is given) has a directed spanning tree."""
    m, trace = result.mission, result.trace
    setup = setup_from_mission(m)
    dt = m.run.step_s
    stride = max(1, round(UPTIME_STEP_S / dt))
    chunk = max(1, round(runner.CHUNK_S / dt))
    active = np.ones(m.n, dtype=np.bool_)
    held = 0
    ticks = range(0, trace.t.shape[0], stride)
    for k in ticks:
        links = setup.links if schedule is None else schedule[min(k // chunk, len(schedule) - 1)]
        a = topology.adjacency(
            np.ascontiguousarray(trace.p_seen[k]),
            np.ascontiguousarray(links, dtype=np.float64),
            setup.range_m,
            setup.adjacency_mode,
            setup.eta,
            active,
        )
        held += topology.has_spanning_tree(a)
    return held / len(ticks)
