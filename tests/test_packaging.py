"""Packaging: the wheel builds with python -m build; every command has --help and --version."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.timeout(600)
def test_wheel_builds_with_python_m_build(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(tmp_path), str(REPO)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    (wheel,) = tmp_path.glob("formation_gcs-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "gcs/law.py" in names and "sim/dynamics.py" in names
    # the shipped missions travel with the wheel (gcs.bundled finds them once installed)
    assert any(n.endswith("data/share/formation-gcs/missions/cube.toml") for n in names)
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "formation-gcs = gcs.__main__:main" in text
    assert "formation-sim = sim.__main__:main" in text


COMMANDS = [
    ["formation-gcs"],
    ["formation-gcs", "fly"],
    ["formation-gcs", "demo"],
    ["formation-sim"],
    ["formation-sim", "study"],
    ["formation-sim", "serve"],
]


@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_every_command_has_help(command):
    exe = shutil.which(command[0])
    assert exe, f"{command[0]} is not installed as a console script"
    out = subprocess.run(
        [exe, *command[1:], "--help"], capture_output=True, text=True, timeout=120, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage:")


@pytest.mark.parametrize("module", ["gcs", "sim"])
def test_version(module):
    out = subprocess.run(
        [sys.executable, "-m", module, "--version"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0 and "0.1.0" in out.stdout
