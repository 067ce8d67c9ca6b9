"""Mission shape files: every bad file in tests/fixtures/bad_missions is refused with one clear
message, and the paper's three shipped missions load with the right shape."""

from __future__ import annotations

import copy
import io
import itertools
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gcs.core.mission import Mission, MissionError, load_mission, parse_mission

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
        "inline.toml: vehicle.mass_kg: expected a value greater than or equal to 0.001, got -1.0",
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


# --- Bounded input (issue 10, finding 5): what a careless file or command line could make
# expensive or crash is refused like any bad file, through the real command lines: exit code 2,
# one line on stderr naming the file, the key and what was expected, no traceback.

UNREACHABLE = "udpin://127.0.0.1:9"  # fly refuses the file before it listens anywhere
TETRA_TEXT = (MISSIONS / "tetrahedron.toml").read_text(encoding="utf-8")
DEPTH = "expected arrays and tables nested at most 16 deep"


def _study(path: Path, tmp_path: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "sim", "study", str(path), "--no-figures"]
    cmd += ["--out", str(tmp_path / "out"), *extra]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)


def _fly(path: Path, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "gcs", "fly", str(path), "--connect", UNREACHABLE]
    cmd += ["--no-status", "--log", str(tmp_path / "logs")]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)


def _assert_refused(done: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert done.returncode == 2, (done.returncode, done.stdout[-2000:], done.stderr[-2000:])
    assert "Traceback" not in done.stderr and "Traceback" not in done.stdout
    lines = done.stderr.splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {done.stderr!r}"
    for needle in needles:
        assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"
    for leak in LEAKS:
        assert leak not in lines[0], f"{leak!r} leaks into {lines[0]!r}"
    assert done.stdout == "", done.stdout  # nothing ran


def _last_line(text: str) -> int:
    return text.count("\n") + 1


_ATTACKS: dict[str, tuple[str, str, str]] = {
    # name: (file text, key, expectation)
    "arrays-5000-deep": (
        TETRA_TEXT + "extra = " + "[" * 5000 + "]" * 5000 + "\n",
        f"line {_last_line(TETRA_TEXT)}",
        DEPTH,
    ),
    "tables-3000-deep": (
        TETRA_TEXT + "[" + ".".join(["a"] * 3000) + "]\nx = 1\n",
        f"line {_last_line(TETRA_TEXT)}",
        DEPTH,
    ),
    "inline-tables-3000-deep": (
        TETRA_TEXT.replace("[graph]\n", "[graph]\nq = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n"),
        f"line {TETRA_TEXT[: TETRA_TEXT.index('[graph]')].count(chr(10)) + 2}",
        DEPTH,
    ),
    "dotted-key-3000-deep": (
        TETRA_TEXT.replace("[graph]\n", "[graph]\n" + ".".join(["a"] * 3000) + " = 1\n"),
        f"line {TETRA_TEXT[: TETRA_TEXT.index('[graph]')].count(chr(10)) + 2}",
        DEPTH,
    ),
    "step-1e-12": (
        TETRA_TEXT.replace("step_s = 0.001", "step_s = 1e-12"),
        "run.step_s",
        "expected a value greater than or equal to 0.00001, got 1e-12",
    ),
    "gain-1e30": (
        TETRA_TEXT.replace("attitude_k1 = [2.0, 2.0, 2.0]", "attitude_k1 = [1e30, 2.0, 2.0]"),
        "control.attitude_k1[0]",
        "expected a value less than or equal to 1000, got 1e+30",
    ),
    "steps-beyond-budget": (
        TETRA_TEXT.replace("duration_s = 25.0", "duration_s = 3600.0").replace(
            "step_s = 0.001", "step_s = 0.0001"
        ),
        "run.duration_s",
        "expected at most 20,000,000 RK4 steps of run.step_s = 0.0001 s",
    ),
    "file-over-1-mib": (
        TETRA_TEXT + ("# " + "x" * 1000 + "\n") * 1100,
        "",
        "expected a mission file of at most 1 MiB, got 1.05 MiB",
    ),
}


# The study's cost binds the study alone (test_the_study_cost_binds_the_study_alone).
_REFUSED_BY = [(a, c) for a in _ATTACKS for c in ("study", "fly")]
_REFUSED_BY.remove(("steps-beyond-budget", "fly"))


@pytest.mark.parametrize(("attack", "command"), _REFUSED_BY)
def test_unbounded_input_is_one_line_on_stderr(tmp_path: Path, attack: str, command: str) -> None:
    text, key, expected = _ATTACKS[attack]
    path = tmp_path / f"{attack}.toml"
    path.write_text(text, encoding="utf-8")
    done = _study(path, tmp_path) if command == "study" else _fly(path, tmp_path)
    _assert_refused(done, f"{path}: {key}" if key else f"{path}: ", expected)


@pytest.mark.parametrize(
    ("mission", "duration", "expected"),
    [
        # --duration used to skip every check (a model_copy): now the whole mission is validated
        ("tetrahedron", "1e9", "--duration: expected a value less than or equal to 86400"),
        ("tetrahedron", "0.0001", "--duration: run.step_s: expected a step shorter than"),
        ("tetrahedron", "nan", "--duration: expected a finite number, got nan"),
        ("tetrahedron", "30000", "--duration: expected at most 20,000,000 RK4 steps"),
        ("ring-12", "5000", "--duration: expected a run whose study records at most 4 GiB"),
    ],
)
def test_duration_override_is_checked_like_the_file(
    tmp_path: Path, mission: str, duration: str, expected: str
) -> None:
    path = MISSIONS / f"{mission}.toml"
    done = _study(path, tmp_path, f"--duration={duration}")
    _assert_refused(done, f"{path}: {expected}")


def test_the_study_cost_binds_the_study_alone(tmp_path: Path) -> None:
    """A flight integrates nothing and streams its record to disk: a mission too long for the
    study (ring-12 for 5000 s: 10.8 GiB of samples) flies, and `mission check` says why the
    study refuses it; `sim study` and `gcs demo` (which runs the study after) still refuse it."""
    path = tmp_path / "ring-12-long.toml"
    text = (MISSIONS / "ring-12.toml").read_text(encoding="utf-8")
    path.write_text(text.replace("duration_s = 25.0", "duration_s = 5000.0"), encoding="utf-8")
    assert load_mission(path, study=False).run.duration_s == 5000.0
    ring = load_mission(MISSIONS / "ring-12.toml", study=False)
    assert ring.with_duration(5000.0).with_law("paper").run.duration_s == 5000.0
    with pytest.raises(MissionError, match="--duration: expected a run whose study records"):
        load_mission(MISSIONS / "ring-12.toml").with_duration(5000.0)
    refused = "run.duration_s: expected a run whose study records at most 4 GiB"
    _assert_refused(_study(path, tmp_path), f"{path}: {refused}")
    demo = [sys.executable, "-m", "gcs", "demo", str(path), "--connect", UNREACHABLE]
    done = subprocess.run(demo, cwd=ROOT, capture_output=True, text=True, timeout=240)
    _assert_refused(done, f"{path}: {refused}")
    # fly gets past the mission and stops at the next thing wrong on its command line
    fly = [sys.executable, "-m", "gcs", "fly", str(path), "--connect", "bogus://x"]
    done = subprocess.run(fly, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert done.returncode == 2 and done.stderr.startswith("error: connection 'bogus://x'")
    check = [sys.executable, "-m", "gcs", "mission", "check", str(path), "--no-figure"]
    done = subprocess.run(check, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    said = "run.duration_s = 5000 s, at most 1858 s at run.step_s = 0.001 s (too long for the"
    assert said in done.stdout


def test_overrides_validate_the_whole_mission() -> None:
    mission = load_mission(MISSIONS / "cube.toml")
    assert mission.with_duration(10.0).run.duration_s == 10.0
    assert mission.with_law("paper").with_adjacency("weighted").graph.adjacency == "weighted"
    assert mission.with_law(None) is mission
    for override, expected in (
        (lambda: mission.with_duration(1e-4), "--duration: run.step_s: expected a step shorter"),
        (lambda: mission.with_duration(-1.0), "--duration: expected a value greater than 0"),
        (lambda: mission.with_law("pid"), "--law: expected 'paper', 'literal' or 'improved'"),
        (lambda: mission.with_adjacency("gaussian"), "--adjacency: expected 'constant' or"),
    ):
        with pytest.raises(MissionError) as info:
            override()
        assert str(info.value).startswith(f"{MISSIONS / 'cube.toml'}: {expected}"), info.value


def test_integer_too_long_for_python_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "long-int.toml"
    path.write_text(TETRA_TEXT.replace("eta = 5.0", "eta = " + "9" * 5000), encoding="utf-8")
    assert _refusal(path) == f"{path}: not valid TOML: an integer too long to read"
    path.write_text(TETRA_TEXT.replace("eta = 5.0", "eta = 0x" + "f" * 5000), encoding="utf-8")
    assert (
        _refusal(path)
        == f"{path}: graph.eta: expected a valid number, got an integer of 6021 digits"
    )


def test_long_values_are_cut_in_messages() -> None:
    data = tomllib.loads(TETRA_TEXT)
    data["graph"]["adjacency"] = "x" * 100_000
    with pytest.raises(MissionError) as info:
        parse_mission(data, "inline.toml")
    assert len(str(info.value)) < 200
    assert "(100000 characters)" in str(info.value)
    data = tomllib.loads(TETRA_TEXT)
    data["description"] = "x" * 5000
    with pytest.raises(MissionError) as info:
        parse_mission(data, "inline.toml")
    assert str(info.value) == "inline.toml: description: expected at most 4096 characters, got 5000"


def test_deep_data_is_refused_without_recursion() -> None:
    data = tomllib.loads(TETRA_TEXT)
    deep: list[object] = []
    for _ in range(100_000):
        deep = [deep]
    data["graph"]["edges"] = deep
    with pytest.raises(MissionError) as info:
        parse_mission(data, "inline.toml")
    assert str(info.value) == (
        f"inline.toml: graph.edges[0][0][0][0][0][0][0][0][0][0][0][0][0][0][0]: {DEPTH}, got more"
    )


TRICKY = r'''name = "tetra"  # [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[
description = """
[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[ \""" {{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{
""""
"control"."law" = 'paper[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[['
[graph]  # {{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{
range_m = 6.0
edges = [
  [1, 2], [1, 3], [1, 4], # [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[
  [2, 3], [2, 4], [3, 4], [4, 1],
]
[formation]
vehicles = [1, 2, 3, 4]
offsets_m = [[0, 0, 0], [2, 3.464101615, 0], [-2, 3.464101615, 0], [0, 2.309401077, 3.265986324]]
[initial]
positions_m = [[0.0, 20, 0.0], [1, 18, 0.0], [2, 20, 0.0], [3, 19, 0.0]]
attitudes_rad = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.5]]
[target]
type = "helix"
'''


def test_scan_reads_strings_comments_and_keys_as_toml_does(tmp_path: Path) -> None:
    """Brackets in strings and comments are not nesting; a file nested 16 deep where the TOML
    parser nests it passes the scan, one level more is refused at its line."""
    path = tmp_path / "tricky.toml"
    path.write_text(TRICKY.replace("'paper[", "'paper' # ["), encoding="utf-8")
    mission = load_mission(path)
    assert mission.description.startswith("[[[[") and mission.description.endswith('\n"')
    assert mission.control.law == "paper"
    path.write_text(TRICKY, encoding="utf-8")
    assert "control.law: expected 'paper', 'literal' or 'improved'" in _refusal(path)
    # 16 levels: 2 tables of a header, 1 of a dotted key, 13 arrays.
    text = TRICKY + "[a.b]\nc.d = " + "[" * 13 + "]" * 13 + "\n"
    path.write_text(text, encoding="utf-8")
    assert "a: unknown key" in _refusal(path)  # past the scan: the schema refuses the key
    path.write_text(text.replace("c.d =", "c.d.e ="), encoding="utf-8")
    assert _refusal(path) == f"{path}: line {_last_line(text) - 1}: {DEPTH}, got more"


def test_study_tables_print_any_float() -> None:
    """A gain of 1e30 (accepted before the bounds) drove the study's figures non-finite, and
    Table 8 then raised a TypeError on their JSON null; every table now prints any float."""
    from rich.console import Console

    from sim.study import runner as study
    from sim.study import tables

    mission = load_mission(MISSIONS / "tetrahedron.toml").with_law("paper")
    # model_copy does not validate: the mission the bounds now refuse, as the study ran it.
    control = mission.control.model_copy(update={"attitude_k1": [1e30, 1e30, 1e30]})
    run = mission.run.model_copy(update={"duration_s": 1.0})
    summary = study.run(mission.model_copy(update={"control": control, "run": run})).summary()
    assert None in summary["axis_statistics"]["mean"].values()
    huge = copy.deepcopy(summary)
    huge["uavs"][0]["pos_rmse_m"] = 1e300
    huge["axis_statistics"]["mse"]["x"] = 1.7e308
    console = Console(file=io.StringIO(), width=180)
    for table in (tables.table6, tables.settling, tables.axis_statistics, tables.divergences):
        table([summary, huge], console)
    tables.comparison([summary], [huge], "other", console)
    out = console.file.getvalue()
    assert "n/a" in out and "1.0000e+300" in out and "1.700e+308" in out
