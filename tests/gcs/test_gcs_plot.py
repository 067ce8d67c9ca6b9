"""``python -m gcs plot`` on a flight of this ground station against PX4 SITL (the logs of
``../shared/px4/flights/line-improved-accel``, xz-compressed in tests/fixtures), on its tlog
alone, and on a directory that holds no flight; the tlog reader against pymavlink's own."""

from __future__ import annotations

import lzma
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs import flightlog
from gcs.mavlink.codec import read_tlog

ROOT = Path(__file__).resolve().parents[2]
FLIGHTS = ROOT / "tests" / "fixtures" / "px4" / "flights"
LOGS = FLIGHTS / "logs" / "line-improved-accel"
MISSION = FLIGHTS / "missions" / "tetra-line.toml"
MIN_FIGURE_BYTES = 40_000  # an empty 3-D axes alone is about 25 kB at this size


@pytest.fixture(scope="module")
def px4_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The PX4 flight's log directory, decompressed."""
    out = tmp_path_factory.mktemp("line-improved-accel")
    for packed in LOGS.iterdir():
        if packed.suffix == ".xz":
            (out / packed.stem).write_bytes(lzma.decompress(packed.read_bytes()))
        else:
            shutil.copy(packed, out / packed.name)
    return out


def _plot(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "gcs", "plot", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)


def _assert_figures(done: subprocess.CompletedProcess[str], names: list[str]) -> None:
    assert done.returncode == 0, done.stderr
    written = [Path(line) for line in done.stdout.splitlines()]
    assert [p.name for p in written] == names
    for path in written:
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > MIN_FIGURE_BYTES, (path, len(data))


@pytest.mark.timeout(300)
def test_plot_of_a_px4_flight_writes_its_three_figures(px4_flight: Path, tmp_path: Path) -> None:
    done = _plot(str(px4_flight), "--mission", str(MISSION), "--out", str(tmp_path))
    _assert_figures(done, ["flight-trajectories.png", "flight-errors.png", "flight-link.png"])


@pytest.mark.timeout(300)
def test_plot_of_a_tlog_alone_gives_paths_and_link_health(px4_flight: Path, tmp_path: Path) -> None:
    """A tlog without the station's ticks (another GCS's, QGroundControl's): each vehicle's own
    LOCAL_POSITION_NED and the link's health; no error figure (no desired positions)."""
    shutil.copy(px4_flight / flightlog.TLOG, tmp_path / flightlog.TLOG)
    done = _plot(str(tmp_path))
    _assert_figures(done, ["flight-trajectories.png", "flight-link.png"])
    traffic = flightlog.read_traffic(tmp_path / flightlog.TLOG)
    assert traffic.sysids == [1, 2, 3, 4]
    for sysid in traffic.sysids:  # LOCAL_POSITION_NED and ATTITUDE at 50 Hz each, asked for
        duration = traffic.received[sysid][-1] - traffic.received[sysid][0]
        assert traffic.state[sysid].size / duration == pytest.approx(100.0, rel=0.15)
        assert traffic.local[sysid].shape[1] == 4 and traffic.sent[sysid].size > 0
        assert [mode for _, mode in traffic.modes[sysid]][:2] == ["AUTO.LOITER", "OFFBOARD"]


@pytest.mark.parametrize(
    ("name", "content", "needle"),
    [
        ("missing", None, "not a directory"),
        ("", None, "neither ticks.csv nor flight.tlog"),
        ("flight.tlog", b"\x00" * 64, "not a tlog"),
        ("ticks.csv", b"a,b\n1,2\n", "expected the header"),
    ],
    ids=["missing", "empty", "garbage-tlog", "foreign-csv"],
)
def test_plot_of_no_flight_is_one_line(
    tmp_path: Path, name: str, content: bytes | None, needle: str
) -> None:
    if content is not None:
        (tmp_path / name).write_bytes(content)
    done = _plot(str(tmp_path / name if content is None else tmp_path))
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and str(tmp_path) in lines[0], done.stderr


def test_tlog_reader_agrees_with_mavutil(px4_flight: Path) -> None:
    """Every message pymavlink's own tlog reader finds, ours finds, with the same bytes and
    timestamps."""
    ours = list(read_tlog(px4_flight / flightlog.TLOG))
    conn = mavutil.mavlink_connection(str(px4_flight / flightlog.TLOG), dialect="common")
    theirs = []
    while (msg := conn.recv_match()) is not None:
        if msg.get_type() != "BAD_DATA":
            theirs.append(msg)
    assert len(ours) == len(theirs) > 20_000
    for (stamp, a), b in zip(ours, theirs, strict=True):
        # The bytes each decoded (NaN fields make dict comparison useless).
        assert a.get_type() == b.get_type() and a.get_msgbuf() == b.get_msgbuf()
        assert stamp == pytest.approx(b._timestamp, abs=1e-6)
