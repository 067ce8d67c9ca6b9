"""End to end over real UDP: the ground station flies the bundled emulator (its own process).

Each test starts ``python -m sim serve`` on ports of its own (so tests never share a socket) at
``--speed`` SPEED, and flies it with :class:`gcs.station.Station` in this process, its clock scaled
by the same factor, or with ``python -m gcs fly`` as a process (Ctrl-C). Fault knobs go through
the emulator's control port. Every wait is a condition with a timeout.
"""

from __future__ import annotations

import asyncio
import io
import json
import os
import signal
import socket
import sys
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import pytest_asyncio
from rich.console import Console
from udp_ports import free_udp_ports

from gcs.mission import Mission, load_mission
from gcs.sequence import Phase
from gcs.station import Options, Station

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
SPEED = float(os.environ.get("GCS_E2E_SPEED", "2"))


def speed_for(mission: Mission) -> float:
    """SPEED for up to four vehicles, 3/4 of it for more: the emulator must keep up on 2 cores
    shared with the GCS (behind, it batches 10 control ticks and the loop delay grows)."""
    return SPEED if mission.n <= 4 else 0.75 * SPEED


pytestmark = pytest.mark.slow


class Emulator:
    """``python -m sim serve`` for one mission on private ports, with a fault control port."""

    def __init__(self, mission: Mission, path: Path, extra: list[str], shared: bool) -> None:
        self.n = mission.n
        self.speed = speed_for(mission)
        self.path = path
        self.extra = extra
        self.shared = shared
        self.vehicle_base = free_udp_ports(self.n)
        self.gcs_base = free_udp_ports(self.n)
        self.control_port = free_udp_ports(1)
        self.proc: asyncio.subprocess.Process | None = None
        self.output: list[str] = []

    @property
    def urls(self) -> list[str]:
        if self.shared:  # one socket for the whole fleet, vehicles told apart by system id
            return [f"udpin://127.0.0.1:{self.gcs_base}"]
        return [f"udpin://127.0.0.1:{self.gcs_base + i}" for i in range(self.n)]

    async def start(self) -> None:
        cmd = [sys.executable, "-m", "sim", "serve", "--mission", str(self.path)]
        cmd += ["--speed", str(self.speed), "--seed", "7"]
        if self.shared:
            cmd += ["--shared-port", str(self.vehicle_base)]
            cmd += ["--shared-remote", f"127.0.0.1:{self.gcs_base}"]
        else:
            cmd += ["--local-port", str(self.vehicle_base), "--remote-port", str(self.gcs_base)]
            cmd += ["--remote-port-max", "65535"]
        cmd += ["--control-port", str(self.control_port)]
        self.proc = await asyncio.create_subprocess_exec(
            *cmd,
            *self.extra,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
            cwd=ROOT,
        )
        assert self.proc.stdout is not None
        async with asyncio.timeout(60):
            while True:
                line = (await self.proc.stdout.readline()).decode()
                assert line, f"emulator exited: {''.join(self.output)}"
                self.output.append(line)
                if line.startswith("sim serve:"):
                    break
        asyncio.get_running_loop().create_task(self._drain())

    async def _drain(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        while line := await self.proc.stdout.readline():
            self.output.append(line.decode())

    async def fault(self, change: dict[str, Any]) -> None:
        """One fault object to the emulator's control port; waits for its ok."""
        loop = asyncio.get_running_loop()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setblocking(False)
            await loop.sock_connect(s, ("127.0.0.1", self.control_port))
            await loop.sock_sendall(s, json.dumps(change).encode())
            reply = json.loads(await asyncio.wait_for(loop.sock_recv(s, 4096), 10))
        assert reply.get("ok"), reply

    async def stop(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                await asyncio.wait_for(self.proc.wait(), 15)
            except TimeoutError:
                self.proc.kill()
                await self.proc.wait()


@pytest_asyncio.fixture
async def emulator() -> AsyncIterator[Callable[..., Any]]:
    started: list[Emulator] = []

    async def start(
        mission: Mission, path: Path, extra: list[str] | None = None, shared: bool = False
    ) -> Emulator:
        emu = Emulator(mission, path, extra or [], shared)
        started.append(emu)
        await emu.start()
        return emu

    yield start
    for emu in started:
        await emu.stop()


def mission_of(name: str, law: str = "improved", duration: float | None = None) -> Mission:
    return load_mission(MISSIONS / f"{name}.toml").with_law(law).with_duration(duration)


def station_for(mission: Mission, emu: Emulator, tmp: Path, command: str) -> Station:
    options = Options(
        urls=emu.urls,
        command=command,
        time_scale=emu.speed,
        vehicle_clock=True,  # follow the emulator's clock even when it falls behind
        log_dir=tmp,
        live=False,
    )
    return Station(mission, options, Console(file=io.StringIO(), width=200))


async def until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    """Await ``cond`` (checked every few ms of the event loop) for at most ``timeout`` s."""
    try:
        async with asyncio.timeout(timeout):
            while not cond():
                await asyncio.sleep(0.005)
    except TimeoutError:
        raise AssertionError(f"timed out waiting for {what}") from None


def formation_time(station: Station) -> float:
    seq = station.sequence
    if seq.phase != Phase.FORMATION or seq.formation_t0 is None:
        return -1.0
    return station.clock.now() - seq.formation_t0


def offline_rmse(mission: Mission) -> list[float]:
    from sim import study

    return [u["pos_rmse_m"] for u in study.run(mission).summary()["uavs"]]


def flight_budget(mission: Mission) -> float:
    """Wall seconds a whole flight may take: connect, goto, formation, landing."""
    return (60.0 + mission.duration_s + 60.0) / speed_for(mission) + 30.0


@pytest.mark.asyncio
@pytest.mark.timeout(240)
@pytest.mark.parametrize(
    ("name", "command", "law"),
    [
        ("tetrahedron", "acceleration", "improved"),
        ("octahedron", "acceleration", "improved"),
        ("cube", "acceleration", "improved"),
        ("tetrahedron", "attitude", "improved"),
    ],
)
async def test_mission_flies_converges_and_lands(
    emulator: Callable[..., Any], tmp_path: Path, name: str, command: str, law: str
) -> None:
    mission = mission_of(name, law)
    emu = await emulator(mission, MISSIONS / f"{name}.toml")
    station = station_for(mission, emu, tmp_path, command)
    report = await asyncio.wait_for(station.run(tmp_path / "report.json"), flight_budget(mission))
    assert report["outcome"] == "ok", (report["failure"], station.console.file.getvalue())
    assert report["landed_disarmed"] and report["released"] == []
    assert json.loads((tmp_path / "report.json").read_text())["mission"] == name
    finals = [v["final_pos_err_m"] for v in report["vehicles"]]
    assert all(f is not None and f < 0.10 for f in finals), finals
    if law == "improved":
        # The offline study flies the same law at 1 ms with exact states; over MAVLink at
        # 50 Hz through PX4-like loops the transient is a little slower. The fleet's RMSE stays
        # within 20 % of the study's, every vehicle's within 30 % (measured: +7 .. +25 %).
        ours = np.array([v["pos_rmse_m"] for v in report["vehicles"]])
        ref = np.array(offline_rmse(mission))
        fleet_ratio = np.sqrt(np.mean(ours**2)) / np.sqrt(np.mean(ref**2))
        assert 0.8 <= fleet_ratio <= 1.2, (ours, ref)
        assert np.all(np.abs(ours / ref - 1.0) <= 0.3), (ours, ref)
    # Vehicle clock: time advances in the emulator's 10 ms control ticks, so 99 % of the ticks
    # run within one control period plus one of those of their deadline.
    assert report["tick_jitter_ms"]["p99"] <= 1000.0 / report["rate_hz"] + 10.0


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_paper_law_on_one_shared_port_with_discovery(
    emulator: Callable[..., Any], tmp_path: Path
) -> None:
    """The paper's law; the whole fleet behind one UDP endpoint (as behind a MAVLink router),
    slots given to system ids in the order their heartbeats arrive."""
    base = mission_of("tetrahedron", "paper")
    mission = base.model_copy(update={"gcs": base.gcs.model_copy(update={"assign": "discovery"})})
    emu = await emulator(mission, MISSIONS / "tetrahedron.toml", shared=True)
    station = station_for(mission, emu, tmp_path, "acceleration")
    report = await asyncio.wait_for(station.run(), flight_budget(mission))
    assert report["outcome"] == "ok", report["failure"]
    assert len(station.links) == 1 and report["landed_disarmed"]
    assert sorted(v["sysid"] for v in report["vehicles"]) == [1, 2, 3, 4]
    finals = [v["final_pos_err_m"] for v in report["vehicles"]]
    assert all(f is not None and f < 0.10 for f in finals), finals


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_loss_and_jitter_still_converge(emulator: Callable[..., Any], tmp_path: Path) -> None:
    """10 % loss each way and 30 ms jitter on every link: error after 10 s stays below 0.30 m."""
    mission = mission_of("octahedron", duration=15.0)
    emu = await emulator(mission, MISSIONS / "octahedron.toml")
    for sysid in mission.sysids():
        await emu.fault(
            {
                "sysid": sysid,
                "loss_up": 0.1,
                "loss_down": 0.1,
                "jitter_up": 0.03,
                "jitter_down": 0.03,
            }
        )
    station = station_for(mission, emu, tmp_path, "acceleration")
    report = await asyncio.wait_for(station.run(), flight_budget(mission))
    assert report["outcome"] == "ok", report["failure"]
    assert report["landed_disarmed"]
    after = [v["pos_rmse_after_10s_m"] for v in report["vehicles"]]
    assert all(a is not None and a < 0.30 for a in after), after


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_killed_vehicle_drops_out_and_the_rest_keep_formation(
    emulator: Callable[..., Any], tmp_path: Path
) -> None:
    mission = mission_of("octahedron", duration=15.0)
    emu = await emulator(mission, MISSIONS / "octahedron.toml")
    station = station_for(mission, emu, tmp_path, "acceleration")
    flight = asyncio.ensure_future(station.run())
    await until(lambda: formation_time(station) > 6.0, flight_budget(mission), "formation t > 6 s")
    await emu.fault({"sysid": 4, "kill": True})
    report = await asyncio.wait_for(flight, flight_budget(mission))
    killed = report["vehicles"][3]
    assert killed["stale_events"] >= 1 and report["released"] == [4], report
    assert report["outcome"] == "ok", report["failure"]
    others = [v["final_pos_err_m"] for k, v in enumerate(report["vehicles"]) if k != 3]
    assert all(f is not None and f < 0.10 for f in others), others
    assert "link lost" in station.console.file.getvalue()


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_offboard_stream_stop_fails_safe_the_px4_way(
    emulator: Callable[..., Any], tmp_path: Path
) -> None:
    """Setpoints stop reaching vehicle 2: PX4 switches it to POSCTL; the GCS reports and lets go.
    The others fly on with ``--command velocity`` (PX4's velocity loop under the law)."""
    mission = mission_of("tetrahedron", duration=15.0)
    emu = await emulator(mission, MISSIONS / "tetrahedron.toml")
    station = station_for(mission, emu, tmp_path, "velocity")
    flight = asyncio.ensure_future(station.run())
    await until(lambda: formation_time(station) > 6.0, flight_budget(mission), "formation t > 6 s")
    await emu.fault({"sysid": 2, "loss_up": 1.0})
    report = await asyncio.wait_for(flight, flight_budget(mission))
    assert report["released"] == [2], report
    log = station.console.file.getvalue()
    assert "vehicle 2: left OFFBOARD (switched to POSCTL)" in log
    assert "Failsafe activated" in log
    others = [v["final_pos_err_m"] for k, v in enumerate(report["vehicles"]) if k != 1]
    assert all(f is not None and f < 0.10 for f in others), others


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_ctrl_c_lands_everyone(emulator: Callable[..., Any], tmp_path: Path) -> None:
    """SIGINT to a ``python -m gcs fly`` process mid-formation: everyone lands, exit code 130."""
    mission = mission_of("tetrahedron")
    emu = await emulator(mission, MISSIONS / "tetrahedron.toml")
    cmd = [sys.executable, "-m", "gcs", "fly", str(MISSIONS / "tetrahedron.toml")]
    for url in emu.urls:
        cmd += ["--connect", url]
    cmd += ["--law", "improved", "--time-scale", str(emu.speed), "--clock", "vehicle"]
    cmd += ["--log", str(tmp_path), "--no-status"]
    proc = await asyncio.create_subprocess_exec(
        *cmd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=ROOT
    )
    assert proc.stderr is not None and proc.stdout is not None
    seen: list[str] = []
    async with asyncio.timeout(flight_budget(mission)):
        while "step formation" not in "".join(seen):
            line = (await proc.stderr.readline()).decode()
            assert line, "".join(seen)
            seen.append(line)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = await asyncio.wait_for(proc.communicate(), flight_budget(mission))
    assert proc.returncode == 130, stderr.decode()
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["outcome"] == "aborted" and report["landed_disarmed"]
    assert "Ctrl-C: landing all vehicles" in stderr.decode()
    assert json.loads(stdout)["outcome"] == "aborted"
    assert (tmp_path / "flight.tlog").stat().st_size > 0 and (tmp_path / "ticks.csv").exists()
