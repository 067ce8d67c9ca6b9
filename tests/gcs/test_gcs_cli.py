"""``python -m gcs`` as a process: help, version, and user mistakes (one line, exit code 2)."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from udp_ports import free_udp_ports

from gcs import __version__
from gcs.fleet import Fleet
from gcs.report import Recorder, report_table, status_table
from gcs.sequence import Phase, Tick

ROOT = Path(__file__).resolve().parents[2]
TETRA = str(ROOT / "missions" / "tetrahedron.toml")


def gcs(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args], capture_output=True, text=True, cwd=ROOT, timeout=60
    )


@pytest.mark.timeout(120)
def test_help_and_version() -> None:
    out = gcs("--help")
    assert out.returncode == 0 and "fly" in out.stdout and "demo" in out.stdout
    fly = gcs("fly", "--help")
    for option in (
        "--connect",
        "--command",
        "--law",
        "--rate",
        "--log",
        "--no-arm",
        "--signing-key",
        "--clock",
    ):
        assert option in fly.stdout
    version = gcs("--version")
    assert version.returncode == 0 and __version__ in version.stdout


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["fly", "missing.toml"], "missing.toml: no such mission file"),
        (["fly", TETRA, "--connect", "ftp://127.0.0.1:5"], "expected udpin://HOST:PORT"),
        (["fly", TETRA, "--connect", "udpin://127.0.0.1:99999"], "port in 1..65535"),
        (["fly", TETRA, "--signing-key", "no-such-key"], "signing key no-such-key: cannot read"),
        (["fly", TETRA, "--command", "thrust"], "invalid choice: 'thrust'"),
        (["fly", TETRA, "--rate", "-5"], "expected a positive number"),
        (["fly", TETRA, "--connect-timeout", "0"], "expected a positive number"),
        (["fly", TETRA, "--state-rate", "20"], "below the control rate (50 Hz)"),
        (
            ["fly", TETRA, "--state-rate", "100", "--link-bps", "57600"],
            "a slow link's rates are planned from its capacity",
        ),
    ],
)
def test_user_mistakes_are_one_line_and_exit_2(
    tmp_path: Path, args: list[str], message: str
) -> None:
    out = gcs(*args, "--log", str(tmp_path / "logs"))
    assert out.returncode == 2, out.stderr
    assert message in out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.timeout(120)
def test_the_connect_timeout_is_the_operators(tmp_path: Path) -> None:
    """Nobody answers on the port: the flight fails after --connect-timeout, naming every
    silent vehicle, exit code 1, no traceback, the report written."""
    port = free_udp_ports(1)
    out = gcs(
        "fly", TETRA, "--connect", f"udpin://127.0.0.1:{port}", "--connect-timeout", "1.5",
        "--no-status", "--no-plot", "--log", str(tmp_path),
    )  # fmt: skip
    assert out.returncode == 1, out.stderr
    assert "Traceback" not in out.stderr
    assert "connect: vehicle 1 (slot 0): no HEARTBEAT" in out.stderr
    assert "vehicle 4 (slot 3): no HEARTBEAT after 1.5 s" in out.stderr
    assert json.loads((tmp_path / "report.json").read_text())["phase"] == "failed"


def test_bad_mission_file_names_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        (ROOT / "missions" / "tetrahedron.toml")
        .read_text()
        .replace("range_m = 6.0", "range_m = -1.0")
    )
    out = gcs("fly", str(bad))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert str(bad) in out.stderr and "graph.range_m" in out.stderr


def test_status_and_report_tables_render() -> None:
    fleet = Fleet(2, [1, 2], np.zeros((2, 3)))
    recorder = Recorder(None, "tetrahedron", "acceleration", 50.0, fleet)
    console = Console(file=io.StringIO(), width=160)
    console.print(status_table(fleet, recorder, "connect", 0.0))
    report = recorder.summary() | {"outcome": "ok"}
    console.print(report_table(json.loads(json.dumps(report))))
    text = console.file.getvalue()
    assert "connect" in text and "AUTO" not in text and "tetrahedron (acceleration, 50 Hz)" in text


def test_demo_whose_emulator_does_not_come_up_says_so_and_where_to_look(tmp_path: Path) -> None:
    """The demo flies only once the emulator's banner is out; an emulator that exits first (here
    on a bad option) gives one line naming its log, which holds the emulator's own message."""
    out = gcs("demo", TETRA, "--sim-arg=--speed=-1", "--no-status", "--log", str(tmp_path))
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert f"the emulator exited with code 2 before serving (see {tmp_path / 'sim.log'})" in (
        out.stderr
    )
    assert "--speed" in (tmp_path / "sim.log").read_text()


def test_the_report_splits_jitter_and_the_vehicles_clock_rate_by_phase() -> None:
    """report.json's ``phases``: each step's ticks, how late they started, and how fast the
    vehicles' clock ran against the station's (an emulator behind real time shows under 1)."""
    fleet = Fleet(2, [1, 2], np.zeros((2, 3)))
    recorder = Recorder(None, "tetrahedron", "acceleration", 50.0, fleet)
    zero = np.zeros((3, 2))
    flags = np.zeros(2, dtype=bool)
    for k in range(300):
        now = k * 0.02
        phase = Phase.CONNECT if k < 100 else Phase.FORMATION
        vehicle_s = now if k < 100 else 2.0 + 0.5 * (now - 2.0)  # half speed from t = 2 s
        if k < 10:
            vehicle_s = math.nan  # no state yet
        tick = Tick(now, phase, None, zero, zero, None, None, flags, flags.astype(int))
        recorder.record(tick, 9.0 if k in (150, 151) else 1.0, vehicle_s)
        if k in (50, 200):
            recorder.skipped(3 if k == 50 else 1)  # that tick ended whole periods late
    phases = recorder.summary()["phases"]
    assert list(phases) == ["connect", "formation"]
    assert phases["connect"]["ticks"] == 99  # the first tick has no deadline
    assert phases["formation"]["ticks"] == 200
    assert phases["connect"]["vehicle_time_rate"] == pytest.approx(1.0)
    assert phases["formation"]["vehicle_time_rate"] == pytest.approx(0.5)
    assert phases["connect"]["tick_jitter_ms"]["max"] == 1.0
    assert phases["formation"]["tick_jitter_ms"]["max"] == 9.0
    assert (phases["connect"]["skipped_ticks"], phases["formation"]["skipped_ticks"]) == (3, 1)
    assert json.loads(json.dumps(phases)) == phases
