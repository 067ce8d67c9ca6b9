"""Mission shape files: every bad file in tests/fixtures/bad_missions is refused with one clear
message, and the paper's three shipped missions load with the right shape."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gcs.mission import Mission, MissionError, load_mission, parse_mission

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "missions"
BAD = Path(__file__).resolve().parent / "fixtures" / "bad_missions"
BAD_FILES = sorted(BAD.glob("*.toml"))
EXPECT = "# expect: "

# Text that must never reach the user: Python and pydantic internals.
LEAKS = (
    "Traceback",
    'File "',
    "https://",
    "errors.pydantic.dev",
    "pydantic",
    "For further information",
    "[type=",
    "union_tag",
    "model_type",
    "extra_forbidden",
    "Value error",
    "value error",
    "after validation",
    "Input should",
    "instance of",
    "Target",  # the pydantic class names of the schema
    "Graph",
    "Limits",
    "Mission(",
)


def _expected(path: Path) -> str:
    first = path.read_text(encoding="utf-8").splitlines()[0]
    assert first.startswith(EXPECT), f"{path.name}: the first line must be '{EXPECT}<substring>'"
    expected = first[len(EXPECT) :].strip()
    assert expected, f"{path.name}: empty expectation"
    return expected


def _refusal(path: Path) -> str:
    with pytest.raises(MissionError) as info:
        load_mission(path)
    return str(info.value)


def test_enough_bad_files() -> None:
    assert len(BAD_FILES) >= 24


@pytest.mark.parametrize("path", BAD_FILES, ids=[p.stem for p in BAD_FILES])
def test_bad_mission_is_refused_with_a_clear_message(path: Path) -> None:
    expected = _expected(path)
    message = _refusal(path)
    assert message.startswith(f"{path}: "), message
    assert expected in message, f"expected {expected!r} in {message!r}"
    assert "\n" not in message, f"one fault per file should give one line: {message!r}"
    for leak in LEAKS:
        assert leak not in message, f"{leak!r} leaks into {message!r}"


@pytest.mark.parametrize("path", BAD_FILES, ids=[p.stem for p in BAD_FILES])
def test_bad_mission_is_valid_toml_unless_it_means_not_to_be(path: Path) -> None:
    """So each file exercises the schema, not the TOML parser by accident."""
    text = path.read_text(encoding="utf-8")
    if "not valid TOML" in _expected(path):
        with pytest.raises(tomllib.TOMLDecodeError):
            tomllib.loads(text)
    else:
        tomllib.loads(text)


def test_bad_files_cover_the_faults_of_issue_2() -> None:
    expectations = "\n".join(_expected(p) for p in BAD_FILES)
    for needle in (
        "unknown key",
        "expected a valid number",
        "expected a finite number, got inf",
        "expected a finite number, got nan",
        "formation.offsets_m: expected 4 entries",
        "initial.positions_m: expected 4 entries",
        "initial.attitudes_rad: expected 4 entries",
        "is listed twice",
        "is not in formation.vehicles",
        "self-loop",
        "graph.range_m: expected a value greater than 0",
        "expected a directed spanning tree",
        "graph.range_m: at the formation's own distances",
        "not valid TOML",
    ):
        assert needle in expectations, needle


def test_command_line_refuses_a_bad_file_with_the_message_only(tmp_path: Path) -> None:
    path = BAD / "self-loop.toml"
    done = subprocess.run(
        [sys.executable, "-m", "sim", "study", str(path), "--no-figures", "--out", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 2
    output = " ".join((done.stdout + done.stderr).split())  # the console may wrap long lines
    assert output == f"{path}: graph.edges[7]: self-loop 3 -> 3"


def test_missing_file_is_named() -> None:
    path = BAD / "no-such-mission.toml"
    assert _refusal(path) == f"{path}: no such mission file"


def test_directory_is_refused(tmp_path: Path) -> None:
    message = _refusal(tmp_path)
    assert message.startswith(f"{tmp_path}: cannot read")


def test_every_fault_gets_its_own_line() -> None:
    data = tomllib.loads((MISSIONS / "tetrahedron.toml").read_text(encoding="utf-8"))
    data["vehicle"]["mass_kg"] = -1.0
    data["graph"]["colour"] = "red"
    with pytest.raises(MissionError) as info:
        parse_mission(data, "inline.toml")
    lines = str(info.value).splitlines()
    assert sorted(lines) == [
        "inline.toml: graph.colour: unknown key (see docs/missions.md for the keys this section "
        "takes)",
        "inline.toml: vehicle.mass_kg: expected a value greater than 0, got -1.0",
    ]


# --- The paper's three missions.

B = 4.0  # the paper's edge length b


def _distances(mission: Mission) -> list[float]:
    off = mission.offsets()
    return sorted(
        float(np.linalg.norm(off[i] - off[j]))
        for i, j in itertools.combinations(range(mission.n), 2)
    )


def _edge_lengths(mission: Mission) -> list[float]:
    off = mission.offsets()
    index = {vid: k for k, vid in enumerate(mission.vehicle_ids)}
    return [float(np.linalg.norm(off[index[a]] - off[index[b]])) for a, b in mission.graph.edges]


def _shape_edges(mission: Mission) -> set[frozenset[int]]:
    off, ids = mission.offsets(), mission.vehicle_ids
    return {
        frozenset((ids[i], ids[j]))
        for i, j in itertools.combinations(range(mission.n), 2)
        if abs(float(np.linalg.norm(off[i] - off[j])) - B) < 1e-6
    }


def _declared_edges_of_length(mission: Mission, length: float) -> set[frozenset[int]]:
    return {
        frozenset(edge)
        for edge, d in zip(mission.graph.edges, _edge_lengths(mission), strict=True)
        if abs(d - length) < 1e-6
    }


@pytest.mark.parametrize(
    ("name", "n", "range_m", "distances"),
    [
        # all pairs of a regular tetrahedron are edges
        ("tetrahedron", 4, 6.0, [B] * 6),
        # regular octahedron: 12 edges of b, 3 opposite pairs at b sqrt 2
        ("octahedron", 6, 8.0, [B] * 12 + [B * math.sqrt(2)] * 3),
        # cube: 12 edges, 12 face diagonals, 4 body diagonals
        ("cube", 8, 8.0, [B] * 12 + [B * math.sqrt(2)] * 12 + [B * math.sqrt(3)] * 4),
    ],
)
def test_shipped_mission_shape(name: str, n: int, range_m: float, distances: list[float]) -> None:
    mission = load_mission(MISSIONS / f"{name}.toml")
    assert mission.name == name
    assert mission.n == n
    assert mission.vehicle_ids == list(range(1, n + 1))
    assert mission.graph.range_m == range_m
    assert _distances(mission) == pytest.approx(distances, abs=1e-6)
    # Every edge of the shape (pair at distance b) is declared in the communication graph, and
    # every declared edge is within R at the formation's own distances.
    assert _shape_edges(mission) == _declared_edges_of_length(mission, B)
    assert max(_edge_lengths(mission)) <= range_m
    assert mission.initial_positions.shape == (n, 3)
    assert mission.initial_attitudes.shape == (n, 3)


@pytest.mark.parametrize("name", ["tetrahedron", "octahedron", "cube"])
def test_shipped_mission_flies_the_papers_helix(name: str) -> None:
    mission = load_mission(MISSIONS / f"{name}.toml")
    target = mission.target
    assert target.type == "helix"
    assert target.pack() == pytest.approx([0.0, 0.0, 20.0, 0.1, 0.0, 4.0, 0.2])
    # The law that flies PX4 best (README); the paper's own is one override away (--law paper).
    assert mission.control.law == "improved"
    assert mission.run.duration_s == 25.0
    assert mission.run.step_s == 0.001
