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
    # pyproject lists the packages by hand (gcs.missions is mapped from missions/): none missed
    sources = [
        path.relative_to(REPO).as_posix()
        for top in ("gcs", "sim")
        for path in (REPO / top).rglob("*.py")
        if "__pycache__" not in path.parts
    ]
    missing = [name for name in sources if name not in names]
    assert not missing, f"not in the wheel (add their packages to pyproject.toml): {missing}"
    # the shipped missions travel with the wheel as gcs.missions' package data
    missions = sorted(path.name for path in (REPO / "missions").glob("*.toml"))
    assert missions and all(f"gcs/missions/{name}" in names for name in missions)
    assert not any("/data/" in name for name in names)  # nothing outside site-packages
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "formation-gcs = gcs.__main__:main" in text
    assert "formation-sim = sim.__main__:main" in text

    # Installed from the wheel into a directory of its own (what pip install --user does under
    # the user's site-packages), with nothing of the checkout or this environment in sight:
    # gcs.bundled finds the missions inside the installed package.
    target = tmp_path / "site"
    install = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-index",
            "--target",
            str(target),
            str(wheel),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert install.returncode == 0, install.stderr[-3000:]
    code = (
        f"import sys; sys.path.insert(0, {str(target)!r})\n"  # -S: no site-packages, no .pth
        "from gcs.bundled import missions_dir\n"
        "print(missions_dir())\n"
        "print(' '.join(sorted(p.name for p in missions_dir().glob('*.toml'))))\n"
    )
    found = subprocess.run(
        [sys.executable, "-S", "-c", code],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
        check=False,
    )
    assert found.returncode == 0, found.stderr
    where, listed = found.stdout.splitlines()
    assert Path(where) == target / "gcs" / "missions"
    assert listed.split() == missions


COMMANDS = [
    ["formation-gcs"],
    ["formation-gcs", "fly"],
    ["formation-gcs", "demo"],
    ["formation-gcs", "plot"],
    ["formation-sim"],
    ["formation-sim", "study"],
    ["formation-sim", "serve"],
    ["formation-sim", "sweep"],
    ["formation-sim", "sweep-report"],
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
