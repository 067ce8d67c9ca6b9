"""The layers' imports point one way (docs/architecture.md), and what a ground station needs
imports without the study's extra or a POSIX-only library.

Only module-level imports count: a function may import a higher layer lazily (the demo reads
the study of its mission that way).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Each layer and the layers its modules may import at module level (besides themselves).
# gcs.figures, the figures' one style (matplotlib, lazily), sits beside the core: the study, the
# station's plots and the mission check draw with it.
ALLOWED: dict[str, set[str]] = {
    "gcs.core": set(),
    "gcs.figures": set(),
    "gcs.mavlink": {"gcs.core"},
    "gcs": {"gcs.core", "gcs.figures", "gcs.mavlink"},
    "sim.model": {"gcs.core", "gcs.mavlink"},
    "sim.emulator": {"gcs.core", "gcs.mavlink", "sim.model"},
    "sim.study": {"gcs.core", "gcs.figures", "gcs.mavlink", "sim.model", "sim.emulator"},
    "sim.sweep": {
        "gcs.core",
        "gcs.figures",
        "gcs.mavlink",
        "sim.model",
        "sim.emulator",
        "sim.study",
    },
    "sim": {
        "gcs.core",
        "gcs.figures",
        "gcs.mavlink",
        "gcs",
        "sim.model",
        "sim.emulator",
        "sim.study",
        "sim.sweep",
    },
}


def layer(module: str) -> str | None:
    """The layer of a dotted module name of ours (the longest layer that prefixes it)."""
    found = [name for name in ALLOWED if module == name or module.startswith(name + ".")]
    return max(found, key=len) if found else None


def module_imports(path: Path) -> list[str]:
    """Dotted names a module imports at module level (not inside functions or classes)."""
    tree = ast.parse(path.read_text())
    out = []
    for node in tree.body:
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out += [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Try) or (
            isinstance(node, ast.If) and "TYPE_CHECKING" not in ast.unparse(node.test)
        ):  # optional imports count; TYPE_CHECKING blocks do not run
            out += [
                sub.module
                for sub in ast.walk(node)
                if isinstance(sub, ast.ImportFrom) and sub.module and sub.level == 0
            ]
    return out


def ours() -> list[tuple[str, Path]]:
    modules = []
    for package in ("gcs", "sim"):
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(p for p in parts if p != "__init__")
            modules.append((name, path))
    return modules


def test_every_import_points_down_the_layers() -> None:
    wrong = []
    for name, path in ours():
        own = layer(name)
        assert own is not None, name
        for imported in module_imports(path):
            target = layer(imported)
            if target is None or target == own:
                continue
            # A module may import its own package's subpackages' parents (gcs -> gcs.core ...).
            if target not in ALLOWED[own]:
                wrong.append(f"{name} ({own}) imports {imported} ({target})")
    assert not wrong, "\n".join(sorted(set(wrong)))


def test_the_layer_rule_would_catch_a_wrong_import(tmp_path: Path) -> None:
    """The check itself: a core module importing the station is reported."""
    bad = tmp_path / "bad.py"
    bad.write_text("from gcs.station import Station\nimport numpy\n")
    imported = module_imports(bad)
    assert "gcs.station" in imported and layer("gcs.station") not in ALLOWED["gcs.core"]


BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {hidden!r}:
            raise ImportError(f"No module named {{name!r}}", name=name)
        return None
sys.meta_path.insert(0, Block())
"""


@pytest.mark.parametrize(
    "hidden",
    [{"matplotlib"}, {"termios"}, {"termios", "fcntl", "serial"}],
    ids=lambda hidden: "+".join(sorted(hidden)),
)
def test_the_station_and_the_emulator_import_without(hidden: set[str]) -> None:
    """Without matplotlib (the [study] extra), termios and fcntl (Windows) or even pyserial, the
    ground station, the emulator and the study's runs import; only the figures need matplotlib,
    only an open serial link pyserial."""
    code = BLOCKER.format(hidden=hidden) + (
        "import gcs.__main__, gcs.station, sim.__main__, sim.emulator.serve, sim.study.runner\n"
        "print('ok')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_the_study_names_the_extra_its_figures_need(tmp_path: Path) -> None:
    code = BLOCKER.format(hidden={"matplotlib"}) + (
        "import sys, sim.__main__\n"
        "sys.exit(sim.__main__.main(['study', 'missions/tetrahedron.toml', '--duration', '0.1',"
        f" '--out', {str(tmp_path)!r}]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'formation-gcs[plot]'" in lines[0], out.stderr
