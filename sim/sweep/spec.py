"""The sweep file (docs/sweeps.md): its schema, its loader and its expansion into runs.

A sweep names a base mission, fixed run settings, a success bar and axes: a ``[grid]`` (every
combination of the values listed) and/or ``[random]`` (``samples`` seeded draws, each axis from
a list or a ``{min, max}`` range), each crossed with every seed. A refusal is one line per fault
naming the file, the key and what was expected, like a mission's (:mod:`gcs.core.mission`).
Everything here is pure but :func:`load_sweep`'s read.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    create_model,
    model_validator,
)

from gcs.core.mission import MAX_VEHICLES, KeyFault, LawName, validation_faults
from gcs.core.shapes import ShapeName
from sim.study.runner import Conditions

AxisValue = str | float | None


class SweepError(ValueError):
    """A sweep file that cannot be run; the message is meant for the user as it is."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


_Positive = Annotated[float, Field(gt=0, le=1e6)]
_NonNegative = Annotated[float, Field(ge=0, le=1e6)]
_Scale = Annotated[float, Field(gt=0, le=100)]
_Probability = Annotated[float, Field(gt=0, le=1)]
_Loss = Annotated[float, Field(ge=0, lt=1)]
_Vehicles = Annotated[int, Field(ge=2, le=MAX_VEHICLES)]


@dataclass(frozen=True)
class Axis:
    """One axis a sweep may vary: its key, the type of one value, what it sets."""

    name: str
    value: Any  # the pydantic type of one value
    numeric: bool
    doc: str


# Every axis, in the order runs are expanded and columns are written (docs/sweeps.md).
AXES: tuple[Axis, ...] = (
    Axis("mission", str, False, "a mission in missions/ by name (tetrahedron) or a file path"),
    Axis(
        "shape",
        ShapeName,
        False,
        "a generated mission in place of the mission: `python -m gcs mission new SHAPE`",
    ),
    Axis("n", _Vehicles, False, "the generated shape's vehicles (mission new's --n)"),
    Axis("law", LawName, False, "control.law: paper, literal or improved"),
    Axis("adjacency", Literal["constant", "weighted"], False, "graph.adjacency"),
    Axis("eta", _Positive, True, "graph.eta (Eq. 37)"),
    Axis("range_m", _Positive, True, "graph.range_m, R (m)"),
    Axis(
        "graph_p",
        _Probability,
        True,
        "a seeded random directed graph in place of the edges: each ordered pair j -> i an edge "
        "with this probability (Erdos-Renyi)",
    ),
    Axis("k1_scale", _Scale, True, "control.k1 times this"),
    Axis("k2_scale", _Scale, True, "control.k2 times this"),
    Axis("conditions", Conditions, False, "the study's --conditions: paper or px4"),
    Axis("control_rate_hz", _Positive, True, "the law's rate (Hz); default: the conditions'"),
    Axis("delay_s", _NonNegative, True, "the law's output reaches the vehicles this late (s)"),
    Axis("state_delay_s", _NonNegative, True, "the law sees the vehicles' states this late (s)"),
    Axis("wind_mps2", _NonNegative, True, "gust sigma per axis (m/s^2), the study's --wind"),
    Axis("drag_per_s", _NonNegative, True, "vehicle.drag_per_s (felt under conditions px4)"),
    Axis("estimator_scale", _NonNegative, True, "every [vehicle.estimator] sigma times this (px4)"),
    Axis("edge_drop_per_s", _NonNegative, True, "switching: rate at which a live edge drops (1/s)"),
    Axis("edge_return_per_s", _Positive, True, "switching: rate at which a dropped edge returns"),
    Axis("edge_period_s", _Positive, True, "periodic switching: each edge's period (s)"),
    Axis("edge_down_s", _NonNegative, True, "periodic switching: each edge's outage per period"),
    Axis("edge_loss", _Loss, True, "per-edge packet loss: an edge misses a law sample with this p"),
)
# Axes that mean nothing without another: (axis, the one it needs).
NEEDS = (("n", "shape"), ("edge_down_s", "edge_period_s"), ("edge_period_s", "edge_down_s"))
AXIS_NAMES: tuple[str, ...] = tuple(a.name for a in AXES)


class Range(_Strict):
    """A uniform draw in [min, max] (``[random]`` only, numeric axes only)."""

    min: float
    max: float

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if self.max < self.min:
            raise KeyFault("max", f"expected a value >= min ({self.min}), got {self.max}")
        return self


def _values(axis: Axis) -> Any:
    return Annotated[list[axis.value], Field(min_length=1, max_length=10_000)]  # type: ignore[name-defined]


def _draws(axis: Axis) -> Any:
    """A ``[random]`` axis: a list to pick from, or (numeric axes) a table, a range."""
    if not axis.numeric:
        return _values(axis)
    kind = Discriminator(lambda v: _RANGE if isinstance(v, dict | Range) else _LIST)
    return Annotated[Annotated[_values(axis), Tag(_LIST)] | Annotated[Range, Tag(_RANGE)], kind]


_LIST, _RANGE, _COUNT = "values", "range", "count"  # tags, dropped from keys in messages
Grid: type[_Strict] = create_model(  # type: ignore[call-overload]
    "Grid", __base__=_Strict, **{a.name: (_values(a) | None, None) for a in AXES}
)
_RandomAxes: type[_Strict] = create_model(  # type: ignore[call-overload]
    "RandomAxes", __base__=_Strict, **{a.name: (_draws(a) | None, None) for a in AXES}
)


_Seed = Annotated[int, Field(ge=0, le=2**63 - 1)]
_Seeds = Annotated[
    Annotated[Annotated[int, Field(ge=1, le=1_000_000)], Tag(_COUNT)]
    | Annotated[Annotated[list[_Seed], Field(min_length=1, max_length=1_000_000)], Tag(_LIST)],
    Discriminator(lambda v: _LIST if isinstance(v, list) else _COUNT),
]


class Random(_RandomAxes):
    """``samples`` draws of the listed axes, seeded by ``seed``."""

    samples: Annotated[int, Field(ge=1, le=1_000_000)]
    seed: _Seed = 0


class Bar(_Strict):
    """What a run must do to count as a success (besides not diverging)."""

    rmse_after_10s_m: _Positive = Field(
        0.1, description="every vehicle's RMSE after 10 s, as its estimate reports it, below this"
    )
    settled_by_s: _Positive | None = Field(
        None, description="every vehicle settled (0.05 m band) by this time (s)"
    )
    min_uptime: Annotated[float, Field(ge=0, le=1)] | None = Field(
        None, description="the spanning tree held at least this fraction of the run"
    )


class Sweep(_Strict):
    """A sweep file."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.+-]{1,64}$")] = Field(
        description="names the default output directory: 1 to 64 letters, digits or _ . + -"
    )
    mission: str = Field(description="the base mission (name in missions/ or a file path)")
    duration_s: _Positive | None = None
    step_s: Annotated[float, Field(ge=1e-5, le=1)] | None = None
    seeds: _Seeds = Field(1, description="a count N (seeds 0 .. N - 1) or a list of seeds")
    bar: Bar = Field(default_factory=Bar)
    grid: Grid = Field(default_factory=Grid)
    random: Random | None = None

    @model_validator(mode="after")
    def _disjoint(self) -> Sweep:
        given = _set(self.grid)
        if self.random is not None:
            both = [name for name in _set(self.random) if name in given]
            if both:
                raise KeyFault(
                    f"random.{both[0]}", "expected each axis in [grid] or [random], got both"
                )
            given |= _set(self.random)
        for axis, needed in NEEDS:
            if axis in given and needed not in given:
                table = "grid" if axis in _set(self.grid) else "random"
                raise KeyFault(f"{table}.{axis}", f"expected an axis {needed} beside it")
        return self

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seeds)) if isinstance(self.seeds, int) else list(self.seeds)


def _set(axes: BaseModel) -> dict[str, Any]:
    """The axes a [grid] or [random] table sets, in AXES order."""
    given = axes.model_dump(exclude_none=True)
    return {name: given[name] for name in AXIS_NAMES if name in given}


@dataclass(frozen=True)
class RunSpec:
    """One run: every axis (None where the sweep leaves the base mission's value), its seed, and
    an id derived from them and the sweep's fixed settings."""

    run_id: str
    seed: int
    axes: dict[str, AxisValue]


def expand(sweep: Sweep) -> list[RunSpec]:
    """Every run of a sweep, in a fixed order: grid combinations x random samples x seeds."""
    grid = _set(sweep.grid)
    combos = [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]
    samples = _samples(sweep.random) if sweep.random is not None else [{}]
    fixed = {"mission": sweep.mission, "duration_s": sweep.duration_s, "step_s": sweep.step_s}
    runs = []
    for combo in combos:
        for sample in samples:
            axes: dict[str, AxisValue] = {name: None for name in AXIS_NAMES}
            axes.update(combo)
            axes.update(sample)
            for seed in sweep.seed_list:
                runs.append(RunSpec(run_id(fixed, axes, seed), seed, axes))
    return runs


def _samples(random: Random) -> list[dict[str, AxisValue]]:
    """``random.samples`` draws, each axis in AXES order from one seeded generator."""
    rng = np.random.default_rng(random.seed)
    axes = _set(random)
    out = []
    for _ in range(random.samples):
        sample: dict[str, AxisValue] = {}
        for name, spec in axes.items():
            if isinstance(spec, dict):  # a Range, dumped
                sample[name] = float(rng.uniform(spec["min"], spec["max"]))
            else:
                sample[name] = spec[int(rng.integers(len(spec)))]
        out.append(sample)
    return out


def run_id(fixed: dict[str, Any], axes: dict[str, AxisValue], seed: int) -> str:
    """16 hex digits of a hash of the run's settings: the same run has the same id in any sweep."""
    key = {k: v for k, v in {**fixed, **axes}.items() if v is not None}
    text = json.dumps({**key, "seed": seed}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def parse_sweep(data: dict[str, Any], source: str) -> Sweep:
    """Validate a decoded sweep file; a refusal names ``source`` and each faulty key."""
    try:
        return Sweep.model_validate(data)
    except ValidationError as exc:
        lines = [f"{source}: {_key(exc, key)}: {_message(m)}" for key, m in validation_faults(exc)]
        raise SweepError("\n".join(lines)) from None


_TAGS = re.compile(rf"\.(?:{_LIST}|{_RANGE}|{_COUNT})(?=$|[.\[])")  # a whole key segment


def _key(exc: ValidationError, key: str) -> str:
    """A key path as the user wrote it: a random axis's tag out, a range's bound under it."""
    key = _TAGS.sub("", key)
    if key == "max":  # Range's own check knows only its field
        ranges = [e["loc"] for e in exc.errors() if _RANGE in e["loc"]]
        key = ".".join(str(part) for part in ranges[0] if part != _RANGE) + ".max"
    return key


def _message(message: str) -> str:
    return message.replace("docs/missions.md", "docs/sweeps.md")


def load_sweep(path: Path) -> Sweep:
    """Read and validate a sweep file."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SweepError(f"{path}: no such sweep file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"{path}: cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise SweepError(f"{path}: not valid TOML: {exc}") from None
    return parse_sweep(data, str(path))
