"""docs/missions.md is generated from the mission schema and cannot drift from it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import BaseModel

from gcs.core import mission_doc
from gcs.core.mission import Mission

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "missions.md"
REGENERATE = "python -m gcs.core.mission_doc > docs/missions.md"


def _models(model: type[BaseModel], path: str) -> list[tuple[str, type[BaseModel]]]:
    """Every model of the schema with its section path: ("", Mission), ("graph", Graph), ..."""
    out = [(path, model)]
    for key, field in model.model_fields.items():
        annotation = field.annotation
        variants = getattr(annotation, "__args__", (annotation,))
        for variant in variants:
            if isinstance(variant, type) and issubclass(variant, BaseModel):
                out += _models(variant, f"{path}.{key}" if path else key)
    return out


MODELS = _models(Mission, "")


def test_committed_doc_is_the_generators_output() -> None:
    assert DOC.read_text(encoding="utf-8") == mission_doc.render(), (
        f"docs/missions.md is out of date: run `{REGENERATE}`"
    )


def test_module_entry_point_prints_the_doc() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "gcs.core.mission_doc"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        timeout=240,
    ).stdout
    assert out == DOC.read_text(encoding="utf-8")


def test_doc_says_how_to_regenerate_it() -> None:
    head = DOC.read_text(encoding="utf-8")[:600]
    assert REGENERATE in head


def test_schema_walk_finds_every_section() -> None:
    paths = {path for path, _ in MODELS}
    assert {"", "vehicle", "control", "control.improved", "limits", "graph", "formation"} <= paths
    assert {"initial", "target", "run", "gcs"} <= paths
    assert sum(path == "target" for path in paths) == 1
    assert len([m for path, m in MODELS if path == "target"]) == 3  # helix, line, hover


@pytest.mark.parametrize(
    ("path", "model"), MODELS, ids=[f"{p or 'top'}:{m.__name__}" for p, m in MODELS]
)
def test_every_key_has_a_meaning_and_a_row(path: str, model: type[BaseModel]) -> None:
    doc = DOC.read_text(encoding="utf-8")
    heading = "### Top level" if not path else f"### `[{path}]`"
    assert heading in doc
    section = doc[doc.index(heading) :]
    assert model.__doc__, f"{model.__name__} has no docstring, so its section has no text"
    sections = {p for p, _ in MODELS}
    for key, field in model.model_fields.items():
        if (f"{path}.{key}" if path else key) in sections:
            continue  # a section: its text is its model's docstring, checked with that model
        assert field.description, f"{path}.{key} has no description, so no meaning in the doc"
        meaning, _ = mission_doc.split_unit(field.description)
        assert meaning, f"{path}.{key}: the description is only a unit"
        assert f"| `{key}` |" in section, f"{path}.{key} is missing from docs/missions.md"


def test_rows_carry_type_unit_default_and_meaning() -> None:
    doc = DOC.read_text(encoding="utf-8")
    assert (
        "| `range_m` | float > 0, <= 1000000.0 | m | **required** "
        "| R: an edge carries information while in range |" in doc
    )
    assert "| `mass_kg` | float >= 0.001, <= 10000.0 | kg | `0.5` | m, vehicle mass |" in doc
    assert '| `law` | one of `"paper"`, `"literal"`, `"improved"` |  | `"improved"` |' in doc
    assert "| `max_tilt_deg` | float > 0, < 90 | deg | `35.0` |" in doc
    assert "| `sysids` | array of (integer >= 1, <= 254), or absent |  | absent |" in doc
    # A '|' inside a meaning is escaped, so the table keeps its columns.
    assert "exp(-eta \\|\\|p_i - p_j\\|\\| / R)" in doc


@pytest.mark.parametrize(
    ("description", "meaning", "unit"),
    [
        ("m, vehicle mass (kg)", "m, vehicle mass", "kg"),
        ("g (m/s^2)", "g", "m/s^2"),
        ("I_x, I_y, I_z (kg m^2)", "I_x, I_y, I_z", "kg m^2"),
        ("constant desired yaw psi_d (rad, ENU)", "constant desired yaw psi_d, ENU", "rad"),
        ("highest thrust over weight (-)", "highest thrust over weight", "1 (ratio)"),
        ("k_x1, k_y1, k_z1 (Eq. 9)", "k_x1, k_y1, k_z1 (Eq. 9)", ""),
        (
            "a_ij = 1, or exp(-eta ||p_i - p_j|| / R)",
            "a_ij = 1, or exp(-eta ||p_i - p_j|| / R)",
            "",
        ),
        ("free text", "free text", ""),
    ],
)
def test_split_unit(description: str, meaning: str, unit: str) -> None:
    assert mission_doc.split_unit(description) == (meaning, unit)


def test_worked_example_and_its_refusals_are_live() -> None:
    doc = DOC.read_text(encoding="utf-8")
    example = (ROOT / "missions" / "square-pyramid.toml").read_text(encoding="utf-8")
    assert f"```toml\n{example.rstrip()}\n```" in doc
    assert "missions/my-shape.toml: formation.offsets_m: expected 5 entries" in doc
    assert "missions/my-shape.toml: graph.edges[9]: to vehicle 6 is not in" in doc
    assert "missions/my-shape.toml: graph.range_m: at the formation's own distances" in doc
