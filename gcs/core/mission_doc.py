"""docs/missions.md, generated from the schema that validates mission files (gcs.core.mission).

Regenerate with ``python -m gcs.core.mission_doc > docs/missions.md``; a test checks that the
committed file equals this module's output, so the reference cannot drift from the loader. The key
tables
come from ``Mission.model_json_schema()`` (each field's type, bounds, default and description; a
trailing parenthesis in a description such as ``(m/s)`` is its unit); the prose around them is
written by hand below, and its worked example is the real ``missions/square-pyramid.toml``.
"""

from __future__ import annotations

import copy
import json
import re
import sys
import tomllib
from pathlib import Path
from typing import Any

from gcs.core.mission import Mission, MissionError, parse_mission

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = Path("missions") / "square-pyramid.toml"

Schema = dict[str, Any]

# A unit is a short trailing parenthesis of unit symbols: "(m)", "(m/s^2)", "(kg m^2)", "(-)",
# "(rad, ENU)"; never "(Eq. 9)" or a formula.
_UNIT = re.compile(r"^(?P<meaning>.*?)\s*\((?P<unit>[A-Za-z0-9^/ ,\-]{1,12})\)$")


def split_unit(description: str) -> tuple[str, str]:
    """``"vehicle mass (kg)"`` -> ``("vehicle mass", "kg")``; no unit -> ``(description, "")``."""
    match = _UNIT.match(description.strip())
    if not match or match["unit"].startswith("Eq"):
        return description.strip(), ""
    unit, _, note = match["unit"].partition(", ")  # "(rad, ENU)": the unit, then a note
    meaning = f"{match['meaning']}, {note}" if note else match["meaning"]
    return meaning, "1 (ratio)" if unit == "-" else unit


def _toml(value: Any) -> str:
    """A default as it would be written in the mission file."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _bounds(s: Schema) -> str:
    parts = []
    if "exclusiveMinimum" in s:
        parts.append(f"> {s['exclusiveMinimum']}")
    if "minimum" in s:
        parts.append(f">= {s['minimum']}")
    if "exclusiveMaximum" in s:
        parts.append(f"< {s['exclusiveMaximum']}")
    if "maximum" in s:
        parts.append(f"<= {s['maximum']}")
    return ", ".join(parts)


def type_of(s: Schema) -> str:
    """A field's JSON schema as the user reads it: ``float > 0``, ``array of 3 floats``..."""
    if "anyOf" in s:
        kinds = [type_of(k) for k in s["anyOf"] if k.get("type") != "null"]
        optional = any(k.get("type") == "null" for k in s["anyOf"])
        return " or ".join(kinds) + (", or absent" if optional else "")
    if "$ref" in s or "oneOf" in s:
        return "table"
    if "const" in s:
        return f"`{_toml(s['const'])}`"
    if "enum" in s:
        return "one of " + ", ".join(f"`{_toml(v)}`" for v in s["enum"])
    kind = s.get("type")
    if kind == "array":
        item = type_of(s.get("items", {}))
        lo, hi = s.get("minItems"), s.get("maxItems")
        if lo is not None and lo == hi:
            return f"array of {lo} × ({item})"
        if lo:
            return f"array of at least {lo} × ({item})"
        return f"array of ({item})"
    name = {"number": "float", "integer": "integer", "boolean": "bool", "string": "string"}.get(
        str(kind), str(kind)
    )
    bounds = _bounds(s)
    return f"{name} {bounds}" if bounds else name


def _cell(text: str) -> str:
    return _prose(text).replace("|", "\\|")


def _prose(text: str) -> str:
    """A docstring or description as markdown: one line, ``code`` as `code`."""
    return " ".join(text.split()).replace("``", "`")


def _resolve(s: Schema, defs: dict[str, Schema]) -> Schema:
    return defs[s["$ref"].rsplit("/", 1)[1]] if "$ref" in s else s


def _is_section(s: Schema) -> bool:
    return "$ref" in s or "oneOf" in s


def _table(model: Schema, path: str) -> list[str]:
    rows = [
        "| Key | Type | Unit | Default | Meaning |",
        "|---|---|---|---|---|",
    ]
    required = set(model.get("required", []))
    for key, field in model.get("properties", {}).items():
        if _is_section(field):
            rows.append(f"| `{key}` | table | | | section [`[{path}.{key}]`](#{path}{key}) |")
            continue
        meaning, unit = split_unit(field.get("description", ""))
        if key in required:
            default = "**required**"
        elif field.get("default") is None:
            default = "absent"
        else:
            default = f"`{_toml(field['default'])}`"
        rows.append(
            f"| `{key}` | {_cell(type_of(field))} | {_cell(unit)} | {_cell(default)} "
            f"| {_cell(meaning)} |"
        )
    return rows


def _section(
    key: str, field: Schema, required: bool, defs: dict[str, Schema], out: list[str]
) -> None:
    """One ``[key]`` section and, after it, its nested sections."""
    out += ["", f"### `[{key}]`", ""]
    need = (
        "Required."
        if required
        else "Optional: a missing section, or a missing key in it, takes the default below."
    )
    if "oneOf" in field:
        tag = field["discriminator"]["propertyName"]
        variants = [_resolve(v, defs) for v in field["oneOf"]]
        names = ", ".join(f"`{_toml(v['properties'][tag]['const'])}`" for v in variants)
        out += [
            f"{need} The trajectory every offset is measured from, chosen by `{tag}` "
            f"({names}); each type takes only its own keys.",
        ]
        for variant in variants:
            out += ["", f"#### `{tag} = {_toml(variant['properties'][tag]['const'])}`", ""]
            out += [_prose(variant.get("description", "")), "", *_table(variant, key)]
        return
    model = _resolve(field, defs)
    out += [f"{_prose(model.get('description', ''))} {need}", "", *_table(model, key)]
    nested_required = set(model.get("required", []))
    for sub, sub_field in model.get("properties", {}).items():
        if _is_section(sub_field):
            _section(f"{key}.{sub}", sub_field, sub in nested_required, defs, out)


def reference() -> str:
    """The generated part: every section and key of the schema."""
    schema = Mission.model_json_schema()
    defs: dict[str, Schema] = schema.get("$defs", {})
    required = set(schema.get("required", []))
    top = {k: v for k, v in schema["properties"].items() if not _is_section(v)}
    out = [
        "## Reference",
        "",
        "Generated from the schema in `gcs/core/mission.py` (the one that validates the files). "
        "Types "
        "are TOML types: a float key also takes an integer (`6` for `6.0`), never a string or a "
        "boolean, and never `inf` or `nan`. An array written `array of 3 × (float)` is "
        "`[x, y, z]`.",
        "",
        "### Top level",
        "",
        _prose(schema.get("description", "")),
        "",
        *_table({"properties": top, "required": sorted(required & top.keys())}, ""),
    ]
    for key, field in schema["properties"].items():
        if _is_section(field):
            _section(key, field, key in required, defs, out)
    return "\n".join(out) + "\n"


def _refusals(example: dict[str, Any]) -> list[str]:
    """What the loader says about three typical mistakes in the example (live, not pasted)."""
    lines = []
    broken = copy.deepcopy(example)
    broken["formation"]["offsets_m"].pop()
    broken_edge = copy.deepcopy(example)
    broken_edge["graph"]["edges"].append([5, 6])
    broken_range = copy.deepcopy(example)
    broken_range["graph"]["range_m"] = 3.5
    for data in (broken, broken_edge, broken_range):
        try:
            parse_mission(data, "missions/my-shape.toml")
        except MissionError as exc:
            lines.append(str(exc))
        else:  # pragma: no cover - the example itself would be broken
            raise AssertionError("a broken example was accepted")
    return lines


HEADER = """\
# Mission files

<!-- Generated: `python -m gcs.core.mission_doc > docs/missions.md`. Do not edit by hand: change the
schema in gcs/core/mission.py or the prose in gcs/core/mission_doc.py, then regenerate. -->

> This file is generated from the schema that validates mission files. Regenerate it with
> `python -m gcs.core.mission_doc > docs/missions.md`; a test fails when it is out of date.

A mission is a TOML file holding everything one formation run needs: the vehicle model, the law
and its gains, safety limits, the directed communication graph and its range R, the formation as
per-vehicle offsets from a moving target, the target's trajectory, the initial state of every
vehicle, and the run's duration and step. The paper's three formations are
`missions/tetrahedron.toml`, `missions/octahedron.toml` and `missions/cube.toml`; two worked
examples of new shapes are `missions/square-pyramid.toml` (below) and `missions/ring-12.toml`.

Conventions:

- **Frame.** Every position, offset and velocity is ENU (x east, y north, z up), the paper's z-up
  frame; angles are radians unless the key ends in `_deg`.
- **Units** are in the key's suffix: `_m` metres, `_s` seconds, `_mps` m/s, `_mps2` m/s^2, `_rad`
  radians, `_radps` rad/s, `_kg`, `_kgm2` kg m^2, `_hz` Hz.
- **One entry per vehicle.** `formation.offsets_m`, `initial.positions_m`,
  `initial.attitudes_rad` and (if given) `gcs.sysids` list one row per vehicle, in the order of
  `formation.vehicles`.
- **Edges** are `[from, to]` pairs of vehicle ids: information flows from `from` to `to`
  (`to` uses `from`'s state, a_to,from > 0). An edge carries information only while the two
  vehicles are within `graph.range_m` of each other.
- **Strict.** The loader refuses a file with one line per fault, naming the file, the key path
  and what was expected: unknown keys (typos included), wrong types, non-finite numbers, counts
  that do not match the vehicle list, duplicate vehicles, edges to unknown vehicles, self-loops,
  duplicate edges, R <= 0, a graph with no directed spanning tree (as declared, or within R at the
  formation's own distances), inverted limits, a step longer than the run.

Check a file, then fly it offline (tables on the terminal, JSON in `out/`):

```sh
python -c "from gcs.core.mission import load_mission as m; print(m('missions/ring-12.toml').n)"
python -m sim study missions/ring-12.toml --adjacency constant --duration 15 --no-figures \\
    --out out/ring-12 --json out/ring-12/study.json
```

Note: `python -m sim study` with no mission named runs every file in `missions/`, so a new shape
saved there joins the default study.

## Missions from a command: `mission new` and `mission check`

`python -m gcs mission new SHAPE` writes a mission for a common shape, so that only unusual
shapes need the steps of the next section. The shapes are `ring`, `line`, `grid`, `prism` (a
regular polygon repeated in layers), `tetrahedron`, `octahedron`, `cube` and `sphere` (any
number of vehicles, a Fibonacci lattice). What it writes, and why (gcs/core/shapes.py):

- **The shape.** `--n` vehicles (the solids have their own count; the prism takes `--sides`
  and `--layers`, the grid `--columns`), `--edge M` apart (default 4 m, the paper's b): the
  distance between neighbours, which is also the shape's shortest. The target is the centre of
  the shape's base seen from above, its lowest vehicles on the target's height.
- **The graph.** `--graph nearest` (default): neighbours (within 1.2 x a vehicle's nearest
  distance, plus a minimum spanning tree so that any spacing stays connected) hear each other
  both ways, so every vehicle is the root of a spanning tree; `--graph ring`: the directed ring
  1 -> 2 -> ... -> N -> 1 plus chords to the vehicle `--chords` places on (default 2).
- **The starts.** On the ground (z = 0), a grid at least 2 m apart that spans the shape seen from
  above, each vehicle on the spot that no other vehicle would gain by swapping with it (the sum
  of squared start-to-slot distances cannot drop by a swap). Flown in step, two vehicles then
  never come closer than the shorter of their start and slot gaps over sqrt 2 (Turpin, Michael
  and Kumar's CAPT argument); flown by the improved law they come closest in a prism of 4 layers,
  to 0.38 x the edge, so `--edge` must be at least 4 x `limits.min_separation_m`
  (`--min-separation`, default 0.5 m). The paper's law does not fly in step at all: its
  transients cross (a sphere of 40 at 2 m came to 0.24 m), so check such a mission in the study
  before flying it.
- **The range.** R is the longest declared edge at the starts or in the formation, plus 10 %:
  in step, an edge is never longer than at one of its ends.
- **The rest.** A geofence around the flight (the starts and the formation along the target's
  path for the run, plus 20 m all round); `--target helix` (the paper's, default), `line` or
  `hover` (`--start X Y Z`, `--velocity VX VY VZ`), refused if the formation would come within
  2 m of the ground; `--law`, `--adjacency`, `--command`, `--duration`, `--name`. The file is
  validated by the loader before it is written (to stdout, or `-o FILE`, which is never
  overwritten without `--force`) and its header quotes the command that wrote it.

`python -m gcs mission check FILE` loads a mission as `gcs fly` does (a bad file gets the same
one line, exit code 2) and prints its graph's properties: whether the declared edges, the edges in
range in the formation and those in range at t = 0 have a spanning tree and which vehicles are
its roots, the Laplacian's eigenvalues in the formation, the edges in range at t = 0 (and the
ones out, with their lengths), how long a run the offline study affords (what it records grows
with N: 254 vehicles at the default step, 88 s; a flight is not bound by it, and `gcs fly`
accepts a mission of any run.duration_s up to a day), and the closest two vehicles in the
formation and at t = 0. It
draws the starts and the formation with their edges in range (`--figure PNG`, default: the
file's name with `.png`; `--no-figure`), when matplotlib is installed (the `[plot]` extra; if
not, it says so in one line and prints the rest). For example:

```sh
python -m gcs mission new prism --sides 5 --layers 2 -o missions/my-prism.toml
python -m gcs mission check missions/my-prism.toml --no-figure
python -m sim study missions/my-prism.toml --duration 15 --no-figures
```

```text
missions/my-prism.toml: 'prism-10', 10 vehicles, 30 edges, R = 6.8 m
law improved, constant adjacency, target helix
spanning tree, declared edges: yes, root(s) 1-10
spanning tree, edges in range in the formation: yes, root(s) 1-10
spanning tree, edges in range at t = 0: yes, root(s) 1-10
Laplacian eigenvalues (in the formation): 0, 1.38, 1.38, 2, 3.38, 3.38, 3.62, 3.62, 5.62, 5.62
edges in range at t = 0: 30 of 30
offline study: run.duration_s = 25 s, at most 2228 s at run.step_s = 0.001 s
minimum separation in the formation: 4 m (vehicles 1 and 2), alarm below 0.5 m
minimum separation at t = 0: 2.16 m (vehicles 2 and 5), alarm below 0.5 m
```

`tests/gcs/test_mission_tool.py` flies a generated mission of every shape in the study and
requires what the worked examples meet (every vehicle within 5 cm at the end), no two vehicles
closer than the separation alarm and every edge in range all along.

## Writing a new shape: the square pyramid

No code changes are needed for a new shape: any number of vehicles, any offsets, any edges. The
steps, with `missions/square-pyramid.toml` as the example:

1. **Vehicles.** List the ids in `formation.vehicles` (integers 1..255, distinct; they are also
   the default MAVLink system ids, slot k -> k + 1, unless `gcs.sysids` says otherwise). The
   pyramid has 5: four base corners 1-4 and the apex 5.
2. **Offsets.** Give each vehicle its desired position relative to the target, in ENU metres. The
   target point is not a vehicle, so the shape may sit anywhere around it; here vehicle 1 is on
   the target. The base is a square of side b = 4 m, `[0, 0, 0]`, `[4, 0, 0]`, `[4, 4, 0]`,
   `[0, 4, 0]`, counter-clockwise seen from above; the apex sits above the base's centre (2, 2)
   at height h. With a slanted edge equal to b, h^2 + (b/sqrt 2)^2 = b^2, so h = b / sqrt 2 =
   2.828427125 m, and all 8 edges are 4 m (the base diagonals are 4 sqrt 2 = 5.657 m). Write
   enough digits (9 decimals is plenty) that the shape is exact to well under a millimetre.
3. **Graph.** Choose directed edges `[from, to]` so that some vehicle's information reaches every
   other one along edge directions (a directed spanning tree; the loader checks it). The pyramid
   uses vehicle 1 as the root: 1 -> 2, 1 -> 4, 1 -> 5, 2 -> 3 is a spanning tree; the other
   pyramid edges 2 -> 5, 3 -> 4, 3 -> 5, 4 -> 5 add redundancy, and 5 -> 1 closes a cycle so the
   root hears the others too. No self-loops and no edge listed twice.
4. **Range R.** `graph.range_m` must keep a spanning tree in range at the formation's own
   distances (the loader checks this too). The pyramid's declared edges are all 4 m and R = 8 m;
   R = 3.5 m would be refused. Edges beyond R are allowed (they carry information only when the
   vehicles come close), but do not count towards the tree. The ring of 12
   (`missions/ring-12.toml`) has neighbours 2 * 6 * sin(15 deg) = 3.106 m apart and chords
   between every second vehicle 6 m apart, so R = 7 m keeps both in range.
5. **Initial state.** One position and one attitude `[phi, theta, psi]` per vehicle. Keep the
   vehicles apart (more than `limits.min_separation_m`) and inside the geofence. The pyramid
   starts spread near (0, 20, 0..3) m like the paper's Tables 3-5.
6. **Target, law, run.** The paper's helix is `type = "helix"` with radius 20 m, 0.1 rad/s and a
   climb of 0.2 m/s from z = 4 m; `line` and `hover` are the other trajectories. Both examples
   use `law = "improved"`, which settles every vehicle within a few seconds under the tilt and
   thrust limits; under the paper's law they are still metres off at 15 s (within 0.1 mm by
   50 s).
   Sections and keys left out take the defaults in the reference below (the ring omits
   `[vehicle]` entirely, so it flies the paper's Table 1 quadrotor).
7. **Check and fly.** `load_mission` (or any command that takes a mission) validates the file;
   `python -m sim study missions/square-pyramid.toml --duration 15 --no-figures` flies it
   offline. `tests/test_example_missions.py` does both for the two examples and requires every
   vehicle's final position error to be below 5 cm after 15 s.

The complete file:

"""


def render() -> str:
    """The whole of docs/missions.md."""
    path = ROOT / EXAMPLE
    text = path.read_text(encoding="utf-8")
    example = tomllib.loads(text)
    Mission.model_validate(example)  # the worked example must itself be valid
    refusals = "\n".join(_refusals(example))
    return (
        HEADER
        + f"```toml\n{text.rstrip()}\n```\n\n"
        + "Typical mistakes in it, and what the loader answers (one line per fault; produced by "
        "the generator from this example, so they are the real messages):\n\n"
        + "- dropping the apex's offset, leaving 4 offsets for 5 vehicles;\n"
        + "- adding an edge `[5, 6]` to a vehicle that does not exist;\n"
        + "- setting `range_m = 3.5`, shorter than every edge:\n\n"
        + f"```text\n{refusals}\n```\n\n"
        + reference()
    )


def main() -> None:
    sys.stdout.write(render())


if __name__ == "__main__":
    main()
