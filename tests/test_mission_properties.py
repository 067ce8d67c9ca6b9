"""Property-based: whatever a mission file or document holds, the loader answers with a Mission
whose every number is finite and within the bounds docs/missions.md documents (the schema's), or
with MissionError; never another exception (issue 10, finding 5)."""

from __future__ import annotations

import copy
import datetime as dt
import json
import math
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.core import mission as schema
from gcs.core.mission import Mission, MissionError, load_mission, parse_mission

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted((ROOT / "missions").glob("*.toml"))
TEXTS = {p.stem: p.read_text(encoding="utf-8") for p in SHIPPED}
DOCS = {name: tomllib.loads(text) for name, text in TEXTS.items()}
SCHEMA = Mission.model_json_schema()
DEFS = SCHEMA["$defs"]

QUICK = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# --- Values of every TOML type, with the numbers an attacker would pick.

_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e-300, max_value=1e-300),
    st.sampled_from([0.0, -0.0, 1e-12, 1e-5, 1e5, 1e30, -1e30, 1e308, 5e-324]),
    st.integers(min_value=-(2**64), max_value=2**64),
    # beyond float, and beyond str() (built when drawn: hypothesis reprs what it samples from)
    st.integers(min_value=0, max_value=2).map(lambda k: (10**30, -(10**400), 2**20000)[k]),
)
_scalars = st.one_of(
    _numbers,
    st.booleans(),
    st.text(max_size=20),
    st.sampled_from(["paper", "improved", "helix", "line", "hover", "weighted", "sysid"]),
    st.dates(),
    st.datetimes(),
    st.times(),
)
_keys = st.one_of(
    st.sampled_from(
        ["type", "name", "edges", "range_m", "vehicles", "offsets_m", "step_s", "duration_s"]
    ),
    st.text(min_size=1, max_size=8),
)


def _deep(value: Any, depth: int, kind: str) -> Any:
    for _ in range(depth):
        value = [value] if kind == "array" else {"a": value}
    return value


_deeply_nested = st.builds(
    _deep, _scalars, st.integers(min_value=10, max_value=3000), st.sampled_from(["array", "table"])
)
_values = st.one_of(
    st.recursive(
        _scalars,
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_keys, inner, max_size=4),
        max_leaves=12,
    ),
    _deeply_nested,
    st.lists(_numbers, min_size=3, max_size=3),
)


# --- Mutations of the shipped missions.


def _nodes(data: Any) -> list[tuple[Any, ...]]:
    """Every key path in a document down to 6 levels (below that lies only what an earlier
    mutation nested), without recursion."""
    out: list[tuple[Any, ...]] = []
    todo: list[tuple[Any, tuple[Any, ...]]] = [(data, ())]
    while todo:
        node, path = todo.pop()
        items = node.items() if isinstance(node, dict) else enumerate(node)
        for key, value in items:
            out.append((*path, key))
            if isinstance(value, dict | list) and len(path) < 6:
                todo.append((value, (*path, key)))
    return out


def _at(data: Any, path: tuple[Any, ...]) -> Any:
    for key in path:
        data = data[key]
    return data


@st.composite
def _mutated(draw: st.DrawFn) -> dict[str, Any]:
    data = copy.deepcopy(DOCS[draw(st.sampled_from(sorted(DOCS)))])
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        nodes = _nodes(data)
        if not nodes:
            break
        path = draw(st.sampled_from(nodes))
        parent, key = _at(data, path[:-1]), path[-1]
        action = draw(st.sampled_from(["replace", "scale", "delete", "add", "nest"]))
        if action == "replace":
            parent[key] = draw(_values)
        elif action == "scale" and isinstance(parent[key], int | float):
            factor = draw(st.sampled_from([0, -1, 1e-9, 1e3, 1e6, 1e30, -1e300, math.nan]))
            parent[key] = parent[key] * factor
        elif action == "delete":
            del parent[key]
        elif action == "add" and isinstance(parent, dict):
            parent[draw(_keys)] = draw(_values)
        elif action == "add":
            parent.insert(key, draw(_values))
        elif action == "nest":
            parent[key] = _deep(
                parent[key], draw(st.integers(1, 40)), draw(st.sampled_from(["array", "table"]))
            )
    return data


# --- What an accepted mission must satisfy: the bounds the schema (and so the doc) states.


def _resolve(s: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in s:
        s = DEFS[s["$ref"].rsplit("/", 1)[1]]
    return s


def _check(s: dict[str, Any], value: Any, where: str) -> None:
    s = _resolve(s)
    if "anyOf" in s:
        variants = [v for v in s["anyOf"] if v.get("type") != "null"]
        if value is None:
            assert len(variants) < len(s["anyOf"]), f"{where}: None where none is allowed"
            return
        assert len(variants) == 1, where
        _check(variants[0], value, where)
        return
    if "oneOf" in s:
        tag = s["discriminator"]["propertyName"]
        ref = s["discriminator"]["mapping"][value[tag]]
        _check({"$ref": ref}, value, where)
        return
    if "const" in s:
        assert value == s["const"], where
    if "enum" in s:
        assert value in s["enum"], where
    kind = s.get("type")
    if kind == "object":
        assert set(value) == set(s["properties"]), where
        for key, sub in s["properties"].items():
            _check(sub, value[key], f"{where}.{key}")
    elif kind == "array":
        assert isinstance(value, list), where
        assert s.get("minItems", 0) <= len(value) <= s.get("maxItems", math.inf), where
        for k, item in enumerate(value):
            _check(s.get("items", {}), item, f"{where}[{k}]")
    elif kind in ("number", "integer"):
        assert isinstance(value, int | float) and not isinstance(value, bool), where
        assert math.isfinite(value), f"{where} = {value}"
        assert s.get("minimum", -math.inf) <= value <= s.get("maximum", math.inf), where
        assert value > s.get("exclusiveMinimum", -math.inf), where
        assert value < s.get("exclusiveMaximum", math.inf), where
        if kind == "integer":
            assert isinstance(value, int), where
    elif kind == "string":
        assert isinstance(value, str), where
        assert len(value) <= s.get("maxLength", math.inf), where
    elif kind == "boolean":
        assert isinstance(value, bool), where


def _check_accepted(mission: Mission) -> None:
    _check(SCHEMA, mission.model_dump(), "(top level)")
    n = mission.n
    assert 1 <= n <= schema.MAX_VEHICLES
    assert len(mission.graph.edges) <= n * (n - 1)
    run = mission.run
    assert schema.MIN_STEP_S <= run.step_s <= run.duration_s <= schema.MAX_DURATION_S
    steps = run.duration_s / run.step_s
    assert steps <= schema.MAX_STEPS
    assert schema._record_bytes(round(steps) + 1, n) <= schema.MAX_RECORD_BYTES


def _answer(load: Callable[[], Mission], source: str) -> None:
    """``load`` returns a mission within bounds, or raises MissionError naming ``source``."""
    try:
        mission = load()
    except MissionError as exc:
        lines = str(exc).splitlines()
        assert lines, "an empty message"
        for line in lines:
            assert line.startswith(f"{source}: "), line
            assert "Traceback" not in line and "pydantic" not in line, line
            assert len(line) < 1000, line  # values are cut, never echoed whole
    else:
        _check_accepted(mission)


def test_shipped_missions_are_within_bounds() -> None:
    for path in SHIPPED:
        _check_accepted(load_mission(path))


@QUICK
@given(_mutated())
def test_mutated_documents_load_or_are_refused(data: dict[str, Any]) -> None:
    _answer(lambda: parse_mission(data, "mutant.toml"), "mutant.toml")


@QUICK
@given(st.dictionaries(_keys, _values, max_size=6))
def test_any_document_loads_or_is_refused(data: dict[str, Any]) -> None:
    _answer(lambda: parse_mission(data, "any.toml"), "any.toml")


@QUICK
@given(
    st.sampled_from(sorted(DOCS)),
    st.one_of(st.none(), _numbers),
    st.one_of(st.none(), _scalars),
    st.one_of(st.none(), _scalars),
)
def test_overrides_load_or_are_refused(name: str, duration: Any, law: Any, adjacency: Any) -> None:
    base = parse_mission(copy.deepcopy(DOCS[name]), f"{name}.toml")
    _answer(
        lambda: base.with_duration(duration).with_law(law).with_adjacency(adjacency),
        f"{name}.toml",
    )


# --- Text: the depth scan, the size bound and the TOML parser in front of the schema.

_SNIPPETS = st.one_of(
    st.text(alphabet="[]{}=,.#\"'\n ax1", max_size=30),
    st.builds(lambda k, c: c * k, st.integers(1, 5000), st.sampled_from(["[", "{", "{a=", "a."])),
    st.sampled_from(['"""', "'''", "\\", "\x00", "\ufeff", "1" * 5000, "0x" + "f" * 5000]),
)


@st.composite
def _mutated_text(draw: st.DrawFn) -> str:
    text = TEXTS[draw(st.sampled_from(sorted(TEXTS)))]
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        at = draw(st.integers(min_value=0, max_value=len(text)))
        cut = draw(st.integers(min_value=0, max_value=20))
        text = text[:at] + draw(_SNIPPETS) + text[at + cut :]
    return text


@pytest.fixture(scope="module")
def scratch() -> Any:
    with tempfile.TemporaryDirectory() as tmp:
        yield Path(tmp) / "mission.toml"


@QUICK
@given(text=_mutated_text())
def test_mutated_files_load_or_are_refused(scratch: Path, text: str) -> None:
    scratch.write_text(text, encoding="utf-8")
    _answer(lambda: load_mission(scratch), str(scratch))


# --- The scan agrees with the parser on how deep a document nests.


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return (
            "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
        )
    return repr(value)


_plain = st.one_of(st.integers(-10, 10), st.text(alphabet="ab[]{}#.'\"\\=,\n", max_size=6))
_nested = st.recursive(
    _plain,
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.sampled_from("ab.c"), inner, max_size=3)
    ),
    max_leaves=30,
)


@st.composite
def _document(draw: st.DrawFn) -> str:
    """A TOML document of headers ([a.b], [[a.b]]), dotted keys and nested values, built to nest
    around the limit."""
    lines = []
    for k in range(draw(st.integers(min_value=1, max_value=4))):
        header = ".".join(f'"h{k}"' if j == 0 else "x" for j in range(draw(st.integers(0, 10))))
        if header:
            lines.append(f"[[{header}]]" if draw(st.booleans()) else f"[{header}]")
        for j in range(draw(st.integers(min_value=0, max_value=3))):
            key = ".".join([f"k{j}"] + ["d"] * draw(st.integers(0, 8)))
            value = _deep(
                draw(_nested), draw(st.integers(0, 12)), draw(st.sampled_from(["array", "table"]))
            )
            comment = draw(st.sampled_from(["", "  # [[[[{{{{ '\"", "  # ]]]]"]))
            lines.append(f"{key} = {_toml_value(value)}{comment}")
    return "\n".join(lines) + "\n"


@QUICK
@given(_document())
def test_scan_agrees_with_the_parsed_depth(text: str) -> None:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return  # a generated header clashed with an earlier key: nothing to compare
    assert (schema._deep_line(text) is None) == (schema._too_deep(data) is None), text


def test_datetimes_are_shown_as_written() -> None:
    data = copy.deepcopy(DOCS["cube"])
    data["run"]["duration_s"] = dt.date(2024, 1, 2)
    with pytest.raises(MissionError) as info:
        parse_mission(data, "cube.toml")
    assert str(info.value) == "cube.toml: run.duration_s: expected a valid number, got 2024-01-02"
