"""``python -m gcs mission new`` and ``mission check`` (issue 14, part 4): missions from a command.

``new SHAPE`` writes a mission file for a common shape (gcs.core.shapes): its offsets, a
connected directed graph, starts on the ground that keep the vehicles apart on the way, the
range R that keeps every edge in range from the start through the formation, and a geofence
around the flight. The file is validated by the schema that loads it (gcs.core.mission) before
it is written. ``check FILE`` loads a mission as ``gcs fly`` does and prints its graph's
properties; with matplotlib (the ``[plot]`` extra) it also draws the shape and its edges.

Exit codes: 0 done, 2 a user mistake (one line on stderr, never a traceback).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import textwrap
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn, get_args

import numpy as np
from pydantic import TypeAdapter

from gcs import figures
from gcs.core import shapes, topology, trajectory
from gcs.core.formation import Setup, desired_states, setup_from_mission
from gcs.core.mission import (
    LAWS,
    MAX_DURATION_S,
    MAX_POSITION_M,
    MAX_SPEED_MPS,
    MAX_VEHICLES,
    Graph,
    HelixTarget,
    HoverTarget,
    Limits,
    LineTarget,
    Mission,
    MissionError,
    Run,
    Target,
    load_mission,
    parse_mission,
)
from gcs.setpoints import COMMAND_KINDS

DEFAULT_N = {"ring": 8, "line": 5, "grid": 9, "sphere": 12}
DEFAULT_EDGE_M = 4.0  # the paper's b
DEFAULT_SIDES, DEFAULT_LAYERS = 6, 2
DEFAULT_CHORD_STEP = 2  # as missions/ring-12.toml
DEFAULT_LINE_VELOCITY = (1.0, 0.0, 0.0)
# The shortest edge over the separation alarm: flown in step, two vehicles keep at least the
# shorter of their start and slot gaps over sqrt(2) (gcs.core.shapes); flown by the improved law
# they come to 0.38 x the edge (a prism of 4 layers, the worst case measured) and need this.
EDGE_PER_SEPARATION = 4.0
GROUND_SPACING_M = 2.0  # between start spots, like the shipped missions' starts
RANGE_HEADROOM = 1.1  # R over the longest edge: the vehicles do not fly exactly in step
FENCE_MARGIN_M = 20.0  # around the flight: the transient's overshoot and the estimate's wander
MIN_HEIGHT_M = 2.0  # the formation's lowest vehicle above the ground, all along the run
FENCE_SAMPLES = 200  # of the target's path, for the fence and the height
SHOWN_EIGENVALUES = 12  # more are elided in the middle
SHOWN_EDGES_OUT = 8  # edges out of range named, the rest counted
MAX_LABELLED = 64  # vehicles whose ids the preview writes beside them; more would be a blur
TARGETS = tuple(trajectory.KINDS)  # helix first: the default
ADJACENCIES = get_args(Graph.model_fields["adjacency"].annotation)


class Refused(ValueError):
    """A mistake on the command line (or in a shape a sweep asks for); the message names the
    option."""


class _OneLineParser(argparse.ArgumentParser):
    """argparse's own refusals (an unknown shape, a word for a number) as one line, exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {self.prog}: {message}\n")


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _whole(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def configure(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``mission new`` and ``mission check`` to ``python -m gcs``'s subcommands."""
    mission = subparsers.add_parser(
        "mission", help="write a mission file for a common shape, or check one"
    )
    sub = mission.add_subparsers(
        dest="mission_cmd", required=True, metavar="{new,check}", parser_class=_OneLineParser
    )
    new = sub.add_parser(
        "new",
        help="write a mission for a shape",
        description="Write a mission file for a common shape: offsets, a connected directed "
        "graph, starts on the ground that keep the vehicles apart, the range R that keeps every "
        "edge in range, a geofence around the flight. Written to stdout unless -o.",
    )
    new.add_argument("shape", choices=shapes.SHAPES, help="the formation's shape")
    new.add_argument(
        "--n",
        type=_whole,
        help="number of vehicles (defaults: ring 8, line 5, grid 9, sphere 12, prism "
        "sides x layers; tetrahedron 4, octahedron 6, cube 8 are fixed)",
    )
    new.add_argument(
        "--edge",
        "--spacing",
        type=_number,
        metavar="M",
        help="distance between neighbouring vehicles, the shape's shortest "
        f"(default {DEFAULT_EDGE_M:g} m, the paper's)",
    )
    new.add_argument("--sides", type=_whole, help=f"prism: polygon sides (default {DEFAULT_SIDES})")
    new.add_argument("--layers", type=_whole, help=f"prism: layers (default {DEFAULT_LAYERS})")
    new.add_argument("--columns", type=_whole, help="grid: columns (default: a near-square grid)")
    new.add_argument(
        "--graph",
        choices=shapes.GRAPHS,
        help="nearest: neighbours hear each other both ways (default); ring: the directed ring "
        "1 -> 2 -> ... -> N -> 1 plus chords",
    )
    new.add_argument(
        "--chords",
        type=_whole,
        metavar="STEP",
        help="ring graph: also from each vehicle to the one STEP places on "
        f"(default {DEFAULT_CHORD_STEP}; 0: none)",
    )
    new.add_argument(
        "--adjacency", choices=ADJACENCIES, help="a_ij = 1 (default), or Eq. 37's weights"
    )
    new.add_argument("--law", choices=LAWS, help="formation law (default improved)")
    new.add_argument(
        "--command", choices=COMMAND_KINDS, help="setpoint type (default acceleration)"
    )
    new.add_argument(
        "--target",
        choices=TARGETS,
        help="helix: the paper's (default); line or hover: from --start",
    )
    new.add_argument(
        "--start",
        type=_number,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="line, hover: the target at t = 0, ENU m (default: the helix's start, 0 20 4)",
    )
    new.add_argument(
        "--velocity",
        type=_number,
        nargs=3,
        metavar=("VX", "VY", "VZ"),
        help="line: the target's velocity, ENU m/s (default 1 0 0)",
    )
    new.add_argument(
        "--min-separation",
        type=_number,
        metavar="M",
        help="separation alarm, limits.min_separation_m (default 0.5 m)",
    )
    new.add_argument("--duration", type=_number, metavar="S", help="run length (default 25 s)")
    new.add_argument("--name", help="the mission's name (default SHAPE-N)")
    new.add_argument("-o", "--output", type=Path, metavar="FILE", help="default: stdout")
    new.add_argument("--force", action="store_true", help="overwrite FILE")

    check = sub.add_parser(
        "check",
        help="validate a mission and print its graph's properties",
        description="Validate a mission file as `gcs fly` does, print its graph's properties "
        "and draw the shape and its edges.",
    )
    check.add_argument("file", type=Path, help="mission file")
    check.add_argument(
        "--figure", type=Path, metavar="PNG", help="preview figure (default: FILE with .png)"
    )
    check.add_argument("--no-figure", action="store_true", help="no preview figure")


def run(args: argparse.Namespace, argv: Sequence[str] | None = None) -> int:
    """Run ``mission new`` or ``mission check`` parsed from ``argv`` (None: the process's);
    the exit code. A file ``new`` writes quotes ``argv``: the command that made it."""
    try:
        if args.mission_cmd == "new":
            words = sys.argv[1:] if argv is None else list(argv)
            return _new(args, shlex.join(["python", "-m", "gcs", *words]))
        return _check(args)
    except (Refused, MissionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


# --- mission new


def _only(args: argparse.Namespace, option: str, allowed: bool, who: str) -> None:
    given = getattr(args, option.lstrip("-").replace("-", "_")) is not None
    if given and not allowed:
        raise Refused(f"{option}: only {who} takes it")


def _in(option: str, value: float, lo: float, hi: float, what: str = "") -> None:
    if not lo <= value <= hi:
        raise Refused(f"{option}: expected {what or f'{lo:g} to {hi:g}'}, got {value:g}")


def _shape(args: argparse.Namespace, edge: float) -> tuple[np.ndarray, str]:
    """The shape's points and a title saying what they are, from the options, each checked
    against the shape it applies to."""
    shape = args.shape
    _only(args, "--sides", shape == "prism", "the prism")
    _only(args, "--layers", shape == "prism", "the prism")
    _only(args, "--columns", shape == "grid", "the grid")
    if shape in shapes.FIXED_N:
        n = shapes.FIXED_N[shape]
        if args.n is not None and args.n != n:
            raise Refused(f"--n: a {shape} has {n} vehicles, got {args.n}")
        solid = {"tetrahedron": shapes.tetrahedron, "octahedron": shapes.octahedron}
        points = solid.get(shape, shapes.cube)(edge)
        kind = "Cube" if shape == "cube" else f"Regular {shape}"
        return points, f"{kind} of {n} UAVs, edge {edge:g} m"
    if shape == "prism":
        layers = DEFAULT_LAYERS if args.layers is None else args.layers
        _in("--layers", layers, 1, MAX_VEHICLES // 3)
        sides = args.sides
        if sides is None:
            sides = DEFAULT_SIDES if args.n is None else args.n // layers
        _in("--sides", sides, 3, MAX_VEHICLES // layers)
        if args.n is not None and args.n != sides * layers:
            raise Refused(f"--n: expected --sides x --layers = {sides * layers}, got {args.n}")
        return shapes.prism(sides, layers, edge), (
            f"Prism of {layers} layers {edge:g} m apart, each a regular {sides}-gon of side "
            f"{edge:g} m ({sides * layers} UAVs)"
        )
    n = DEFAULT_N[shape] if args.n is None else args.n
    _in("--n", n, 3 if shape == "ring" else 2, MAX_VEHICLES)
    if shape == "grid":
        columns = math.ceil(math.sqrt(n)) if args.columns is None else args.columns
        _in("--columns", columns, 1, n, f"1 to --n ({n})")
        return shapes.grid(n, edge, columns), (
            f"Grid of {n} UAVs, {columns} columns along x, {edge:g} m apart"
        )
    if shape == "line":
        return shapes.line(n, edge), f"Line of {n} UAVs along x (east), {edge:g} m apart"
    if shape == "ring":
        points = shapes.ring(n, edge)
        radius = float(np.hypot(*points[0, :2]))
        return points, (
            f"Ring of {n} UAVs on a horizontal circle of radius {radius:.3f} m, neighbours "
            f"{edge:g} m apart"
        )
    points = shapes.sphere(n, edge)
    radius = float(np.linalg.norm(points[0]))
    return points, (
        f"Sphere of {n} UAVs (a Fibonacci lattice of radius {radius:.3f} m), the closest "
        f"{edge:g} m apart"
    )


def _edges(args: argparse.Namespace, offsets: np.ndarray) -> np.ndarray:
    n = len(offsets)
    if args.graph == "ring":
        step = DEFAULT_CHORD_STEP if args.chords is None else args.chords
        if step != 0:
            _in("--chords", step, 2, n - 1, f"0 or 2 to N - 1 = {n - 1}")
        return shapes.ring_edges(n, step)
    _only(args, "--chords", False, "--graph ring")
    return shapes.nearest_edges(offsets)


def _target(args: argparse.Namespace) -> dict[str, Any]:
    """The target as its schema table: the paper's helix (the schema's defaults), or a line or
    a hover point that starts where the helix does."""
    kind = args.target or "helix"
    _only(args, "--start", kind != "helix", "--target line or hover")
    _only(args, "--velocity", kind == "line", "--target line")
    helix = HelixTarget(type="helix")
    if kind == "helix":
        return helix.model_dump()
    start = (
        list(args.start)
        if args.start
        else _target_path(helix.model_dump(), np.zeros(1))[0].tolist()
    )
    if kind == "hover":
        return {"type": "hover", "position_m": start}
    velocity = list(args.velocity) if args.velocity else list(DEFAULT_LINE_VELOCITY)
    return {"type": "line", "start_m": start, "velocity_mps": velocity}


_TARGET: TypeAdapter[HelixTarget | LineTarget | HoverTarget] = TypeAdapter(Target)


def _target_path(target: dict[str, Any], times: np.ndarray) -> np.ndarray:
    """(T, 3) the target's positions at ``times``, by the core's own trajectories."""
    model = _TARGET.validate_python(target)
    kind, params = trajectory.KINDS[model.type], model.pack()
    return np.array([trajectory.target_state(kind, params, float(t))[0] for t in times])


def generate(shape: str, n: int | None = None) -> str:
    """The file ``python -m gcs mission new SHAPE [--n N]`` writes, every other option at its
    default (a sweep's ``shape`` and ``n`` axes); Refused names the option that does not fit."""
    words = ["mission", "new", shape, *([] if n is None else ["--n", str(n)])]
    parser = argparse.ArgumentParser(prog="python -m gcs")
    configure(parser.add_subparsers(dest="command"))
    args = parser.parse_args(words)
    return _generated(args, shlex.join(["python", "-m", "gcs", *words]))[0]


def _new(args: argparse.Namespace, command: str) -> int:
    if args.output is not None and args.output.exists() and not args.force:
        raise Refused(f"{args.output}: the file exists; pass --force to overwrite it")
    text, summary = _generated(args, command)
    if args.output is None:
        sys.stdout.write(text)
        return 0
    try:
        with args.output.open("w" if args.force else "x", encoding="utf-8") as file:
            file.write(text)
    except OSError as exc:
        raise Refused(f"{args.output}: cannot write: {exc.strerror or exc}") from None
    print(
        f"{args.output}: {summary}. Check it: python -m gcs mission check "
        f"{shlex.quote(str(args.output))}"
    )
    return 0


def _generated(args: argparse.Namespace, command: str) -> tuple[str, str]:
    """The mission file the options ask for, checked by the loader, and a one-line summary."""
    limits = Limits()  # the schema's defaults, as every default below
    min_sep = limits.min_separation_m if args.min_separation is None else args.min_separation
    _in("--min-separation", min_sep, 0.0, math.inf, "0 m or more")  # the schema bounds the rest
    edge = DEFAULT_EDGE_M if args.edge is None else args.edge
    if not (edge > 0.0 and edge >= EDGE_PER_SEPARATION * min_sep):
        raise Refused(
            f"--edge: expected more than 0 and at least {EDGE_PER_SEPARATION:g} x the separation "
            f"alarm {min_sep:g} m (the vehicles do not fly to their slots quite in step), "
            f"got {edge:g}"
        )
    raw, title = _shape(args, edge)
    offsets = _rounded(shapes.place(raw))
    n = len(offsets)
    edges = _edges(args, offsets)
    for option, values, bound in (
        ("--start", args.start, MAX_POSITION_M),
        ("--velocity", args.velocity, MAX_SPEED_MPS),
    ):
        for value in values or ():
            _in(option, value, -bound, bound)
    target = _target(args)
    duration = Run().duration_s if args.duration is None else args.duration
    _in("--duration", duration, 1e-3, MAX_DURATION_S)
    path = _target_path(target, np.linspace(0.0, duration, FENCE_SAMPLES))
    lowest = path[:, 2].min() + offsets[:, 2].min()
    if lowest < MIN_HEIGHT_M:
        option = "--start" if path[0, 2] <= path[-1, 2] else "--velocity"
        raise Refused(
            f"{option}: the formation's lowest vehicle comes down to z = {lowest:.3g} m; "
            f"expected at least {MIN_HEIGHT_M:g} m above the ground the vehicles start on"
        )
    spacing = max(GROUND_SPACING_M, 2.0 * min_sep)
    spots = shapes.ground_grid(n, spacing, path[0, :2] + offsets[:, :2])
    starts = _rounded(shapes.assign(spots, path[0] + offsets))
    # R and the fence hold for the numbers as written: measured on the rounded ones.
    longest = shapes.range_for(edges, offsets), shapes.range_for(edges, starts)
    range_m = math.ceil(max(longest) * RANGE_HEADROOM * 10.0) / 10.0
    flight = np.vstack([starts, (path[:, None, :] + offsets[None, :, :]).reshape(-1, 3)])
    fence = (
        np.floor(flight.min(axis=0) - FENCE_MARGIN_M),
        np.ceil(flight.max(axis=0) + FENCE_MARGIN_M),
    )
    name = args.name if args.name is not None else f"{args.shape}-{n}"
    text = _render(
        args,
        command,
        name,
        title,
        offsets,
        edges,
        range_m,
        longest,
        starts,
        spacing,
        target,
        duration,
        fence,
        min_sep,
    )
    source = str(args.output) if args.output is not None else f"mission new {args.shape}"
    mission = parse_mission(tomllib.loads(text), source, study=False)  # the file as written loads
    return text, f"{title}; {mission.n} vehicles, {len(edges)} edges, R = {range_m:g} m"


def _rounded(points: np.ndarray) -> np.ndarray:
    """As the file writes them: 9 decimals, well under a millimetre (docs/missions.md)."""
    return np.round(points, 9) + 0.0  # + 0.0: no -0.0 in the file


def _num(value: float) -> str:
    return repr(round(float(value), 9) + 0.0)


def _row(values: Any) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


def _wrapped(items: list[str], indent: str = "  ", width: int = 100) -> list[str]:
    """``items`` joined by ", " into lines of at most ``width`` characters."""
    lines, current = [], indent
    for item in items:
        if current.strip() and len(current) + len(item) + 2 > width:
            lines.append(current.rstrip())
            current = indent
        current += item + ", "
    return [*lines, current.rstrip()]


def _render(
    args: argparse.Namespace,
    command: str,
    name: str,
    title: str,
    offsets: np.ndarray,
    edges: np.ndarray,
    range_m: float,
    longest: tuple[float, float],
    starts: np.ndarray,
    spacing: float,
    target: dict[str, Any],
    duration: float,
    fence: tuple[np.ndarray, np.ndarray],
    min_sep: float,
) -> str:
    """The mission file: the shipped missions' layout, each choice said in a comment."""
    n = len(offsets)
    ids = list(range(1, n + 1))
    if args.graph == "ring":
        graph_note = [
            f"# [from, to]: information flows from -> to. The directed ring 1 -> 2 -> ... -> {n}"
            " -> 1, plus",
            "# chords to the vehicle a few places on, which shorten the paths information takes.",
        ]
    else:
        graph_note = [
            "# [from, to]: information flows from -> to. Neighbours (within "
            f"{shapes.NEIGHBOUR_FACTOR:g} x a vehicle's",
            "# nearest distance, and along a minimum spanning tree) hear each other both ways,"
            " so every",
            "# vehicle is the root of a spanning tree.",
        ]
    columns = math.ceil(math.sqrt(n))
    rows = math.ceil(n / columns)
    kind = target["type"]
    if kind == "helix":
        trajectory_note = (
            f"x = {target['radius_m']:g} sin({target['angular_rate_radps']:g} t), "
            f"y = {target['radius_m']:g} cos({target['angular_rate_radps']:g} t), "
            f"z = {target['z0_m']:g} + {target['climb_mps']:g} t (the paper's helix)"
        )
    elif kind == "line":
        trajectory_note = f"p = {_row(target['start_m'])} + {_row(target['velocity_mps'])} t"
    else:
        trajectory_note = f"p = {_row(target['position_m'])}"
    lines = [
        *textwrap.wrap(
            f"{title}, tracking a {kind} target (R = {range_m:g} m).",
            98,
            initial_indent="# ",
            subsequent_indent="# ",
        ),
        f"# Generated by: {command}",
        "# (gcs/core/shapes.py: the shape, its graph, the starts; `python -m gcs mission check`"
        " shows it).",
        "# Frames: ENU (x east, y north, z up), the paper's z-up frame. Keys: docs/missions.md.",
        f"name = {_string(name)}",
        f"description = {_string(f'{title} tracking a {kind} target (R = {range_m:g} m)')}",
        "",
        "[control]",
        f"law = {_string(args.law or 'improved')}",
        "",
        "[limits]  # the fence: the flight's box, starts and formation, plus "
        f"{FENCE_MARGIN_M:g} m all round",
        f"geofence_min_m = {_row(fence[0])}",
        f"geofence_max_m = {_row(fence[1])}",
        f"min_separation_m = {_num(min_sep)}",
        "",
        "[graph]",
        f"# R: the longest edge in the formation ({longest[0]:.3f} m) or at the start "
        f"({longest[1]:.3f} m),",
        f"# plus {round((RANGE_HEADROOM - 1.0) * 100):g} %: flown in step, an edge is never longer"
        " than at one of its ends.",
        f"range_m = {_num(range_m)}",
        f"adjacency = {_string(args.adjacency or 'constant')}",
        *graph_note,
        "edges = [",
        *_wrapped([f"[{a + 1}, {b + 1}]" for a, b in edges]),
        "]",
        "",
        "[formation]",
        f"vehicles = {ids}",
        "offsets_m = [  # from the target: centred on it seen from above, the lowest on its height",
        *(f"  {_row(p)},  # {vid}" for vid, p in zip(ids, offsets, strict=True)),
        "]",
        "",
        f"[initial]  # on the ground: a {columns} x {rows} grid {spacing:g} m apart under the"
        " formation's start,",
        "# each vehicle on the spot that keeps the paths to the slots apart (shapes.assign)",
        "positions_m = [",
        *(f"  {_row(p)},  # {vid}" for vid, p in zip(ids, starts, strict=True)),
        "]",
        "attitudes_rad = [",
        *_wrapped(["[0.0, 0.0, 0.0]"] * n),
        "]",
        "",
        f"[target]  # {trajectory_note}",
        *(f"{key} = {_value(value)}" for key, value in target.items()),
        "",
        "[run]",
        f"duration_s = {_num(duration)}",
        f"step_s = {_num(Run().step_s)}",
        "",
        "[gcs]",
        f"command = {_string(args.command or 'acceleration')}",
    ]
    return "\n".join(lines) + "\n"


def _string(text: str) -> str:
    return json.dumps(text)  # a TOML basic string is a JSON string


def _value(value: Any) -> str:
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, list):
        return _row(value)
    return _num(value)


# --- mission check


def _check(args: argparse.Namespace) -> int:
    if args.figure is not None and args.no_figure:
        raise Refused("--no-figure: not with --figure")
    mission = load_mission(args.file, study=False)
    print("\n".join(describe(mission, str(args.file))))
    if args.no_figure:
        return 0
    path = args.figure if args.figure is not None else args.file.with_suffix(".png")
    try:
        preview(mission, path)
    except figures.FiguresUnavailable as exc:
        print(f"figure: not written: {exc}")
        return 0
    except OSError as exc:
        raise Refused(f"{path}: cannot write the figure: {exc.strerror or exc}") from None
    print(f"figure: {path}")
    return 0


def _in_range(setup: Setup, p: np.ndarray) -> np.ndarray:
    """A(t) at positions ``p`` (3, N): the declared edges in range, weighted as the mission."""
    every = np.ones(p.shape[1], dtype=np.bool_)
    p = np.ascontiguousarray(p, dtype=float)
    return topology.adjacency(p, setup.links, setup.range_m, setup.adjacency_mode, setup.eta, every)


def _ids(slots: np.ndarray, ids: list[int]) -> str:
    """Vehicle ids of ``slots``, runs of consecutive ids as ``3-7``."""
    chosen = sorted(ids[k] for k in slots)
    runs: list[list[int]] = []
    for vid in chosen:
        if runs and vid == runs[-1][-1] + 1:
            runs[-1].append(vid)
        else:
            runs.append([vid])
    return ", ".join(f"{r[0]}-{r[-1]}" if len(r) > 2 else ", ".join(map(str, r)) for r in runs)


def _eigenvalue(value: complex) -> str:
    re, im = (0.0 if abs(x) < 1e-9 else x for x in (value.real, value.imag))
    return f"{re:.3g}" if im == 0.0 else f"{re:.3g}{im:+.3g}i"


def _tree(a: np.ndarray, ids: list[int]) -> str:
    roots = topology.spanning_tree_roots(a)
    return f"yes, root(s) {_ids(roots, ids)}" if roots.size else "no"


def describe(mission: Mission, source: str) -> list[str]:
    """The graph's properties, one line each: what ``mission check`` prints."""
    setup = setup_from_mission(mission)
    ids = mission.vehicle_ids
    n, edges = mission.n, mission.graph.edges
    formation, start = setup.offsets, mission.initial_positions.T
    at_formation, at_start = _in_range(setup, formation), _in_range(setup, start)
    values = topology.laplacian_eigenvalues(at_formation)
    shown = [_eigenvalue(v) for v in values]
    if len(shown) > SHOWN_EIGENVALUES:
        half = SHOWN_EIGENVALUES // 2
        shown = [*shown[:half], f"... ({n - 2 * half} more)", *shown[-half:]]
    index = {vid: k for k, vid in enumerate(ids)}
    out = [
        f"{a} -> {b} ({np.linalg.norm(start[:, index[a]] - start[:, index[b]]):.3g} m)"
        for a, b in edges
        if at_start[index[b], index[a]] == 0.0
    ]
    limit = mission.limits.min_separation_m
    lines = [
        f"{source}: {mission.name!r}, {n} vehicles, {len(edges)} edges, "
        f"R = {mission.graph.range_m:g} m",
        f"law {mission.control.law}, {mission.graph.adjacency} adjacency, "
        f"target {mission.target.type}",
        f"spanning tree, declared edges: {_tree(mission.links(), ids)}",
        f"spanning tree, edges in range in the formation: {_tree(at_formation, ids)}",
        f"spanning tree, edges in range at t = 0: {_tree(at_start, ids)}",
        f"Laplacian eigenvalues (in the formation): {', '.join(shown)}",
        f"edges in range at t = 0: {len(edges) - len(out)} of {len(edges)}"
        + (f"; out: {', '.join(out[:SHOWN_EDGES_OUT])}" if out else "")
        + (f" ... ({len(out) - SHOWN_EDGES_OUT} more)" if len(out) > SHOWN_EDGES_OUT else ""),
    ]
    most, duration = mission.study_max_duration_s(), mission.run.duration_s
    too_long = mission.study_cost_fault() is not None
    lines.append(
        f"offline study: run.duration_s = {duration:g} s, at most {most:.4g} s at "
        f"run.step_s = {mission.run.step_s:g} s"
        + (" (too long for the study; a flight is not bound by it)" if too_long else "")
    )
    for where, points in (("in the formation", formation), ("at t = 0", start)):
        gap, i, j = shapes.min_distance(points.T)
        lines.append(
            f"minimum separation {where}: {gap:.3g} m (vehicles {ids[i]} and {ids[j]}), "
            f"alarm below {limit:g} m"
            if n > 1
            else f"minimum separation {where}: one vehicle"
        )
    return lines


def preview(mission: Mission, path: Path) -> Path:
    """The shape and its edges in range, at its starts and in formation at t = 0 (3-D, the
    study's style: gcs.figures)."""
    plt = figures.pyplot()
    setup = setup_from_mission(mission)
    desired = desired_states(setup, 0.0)[0]
    start = mission.initial_positions.T
    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    colors = figures.SNAPSHOT_COLORS
    figures.formation(ax, start, _in_range(setup, start), colors[0], "t = 0: the starts")
    figures.formation(ax, desired, _in_range(setup, desired), colors[2], "t = 0: the formation")
    if mission.n <= MAX_LABELLED:
        for k, vid in enumerate(mission.vehicle_ids):
            ax.text(desired[0, k], desired[1, k], desired[2, k], f" {vid}", fontsize=6)
    ax.set_aspect("equal")
    ax.set_title("the shape and its edges in range")
    return figures.save(
        fig, path, f"{mission.name}: {mission.n} vehicles, R = {mission.graph.range_m:g} m"
    )
