"""The README's commands work as written: CI runs the quick start's test command, and the
"Fly real vehicles" and "Write a mission" sections are pasted into a shell here, line by line."""

from __future__ import annotations

import json
import re
import shlex
import shutil
import signal
import subprocess
from pathlib import Path

import pytest
from processes import stop_group

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()


def section_commands(heading: str) -> list[str]:
    """The command lines of the ```sh blocks under ``## heading`` (comments stripped)."""
    match = re.search(rf"^## {re.escape(heading)}[^\n]*\n(.*?)(?=^## |\Z)", README, re.M | re.S)
    assert match, f"README has no '## {heading}' section"
    blocks = re.findall(r"```sh\n(.*?)```", match.group(1), re.S)
    assert blocks, f"README section '{heading}' has no ```sh block"
    lines = [line.split("  #")[0].strip() for b in blocks for line in b.splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


def test_ci_runs_both_quick_start_commands_as_written():
    commands = section_commands("Quick start")
    assert len(commands) == 2 and any("pytest" in c for c in commands)
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    for command in commands:
        assert command in ci


@pytest.mark.parametrize(
    "heading", ["Run with docker compose", "Fly real vehicles", "Write a mission"]
)
def test_user_sections_carry_a_command(heading):
    assert section_commands(heading)


def _workdir(tmp_path: Path) -> Path:
    """A user's working directory: the shipped missions, nothing else of the repository."""
    shutil.copytree(REPO / "missions", tmp_path / "missions")
    return tmp_path


def _shell(line: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", "-c", line], cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False
    )


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_write_a_mission_section(tmp_path):
    cwd = _workdir(tmp_path)
    for line in section_commands("Write a mission"):
        out = _shell(line, cwd, 800)
        assert out.returncode == 0, f"{line}\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}"


@pytest.mark.slow
@pytest.mark.flight
@pytest.mark.timeout(900)
def test_fly_real_vehicles_section_against_the_emulator(tmp_path):
    """The section's emulator line stands in for PX4 SITL on the same ports."""
    cwd = _workdir(tmp_path)
    lines = section_commands("Fly real vehicles")
    background = [line.rstrip("&").strip() for line in lines if line.endswith("&")]
    foreground = [line for line in lines if not line.endswith("&")]
    assert background and foreground
    procs = [
        subprocess.Popen(
            shlex.split(line),
            cwd=cwd,
            start_new_session=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        for line in background
    ]
    try:
        for line in foreground:
            out = _shell(f"{line} --log flight --no-status", cwd, 800)
            assert out.returncode == 0, f"{line}\n{out.stdout[-3000:]}\n{out.stderr[-2000:]}"
        report = json.loads((cwd / "flight" / "report.json").read_text())
        assert report["outcome"] == "ok" and report["landed_disarmed"]
        assert all(v["final_mean_pos_err_m"] < 0.10 for v in report["vehicles"]), report
    finally:
        for proc in procs:
            stop_group(proc, signal.SIGINT, 30)
