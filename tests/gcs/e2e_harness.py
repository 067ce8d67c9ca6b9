"""The end-to-end harness: the bundled emulator as its own process, a station flying it.

:class:`Emulator` starts ``python -m sim serve`` on ports of its own (so tests never share a
socket) at ``--speed`` SPEED; :func:`station_for` builds a :class:`gcs.station.Station` whose clock
follows it. Fault knobs go through the emulator's control port. Every wait is a condition with a
timeout.
"""

from __future__ import annotations

import asyncio
import io
import json
import os
import signal
import socket
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from udp_ports import free_udp_ports

from gcs.core.mission import Mission, load_mission
from gcs.sequence import Phase
from gcs.station import Options, Station
from gcs.vehicle import Streams
from sim.model.inner import AttitudeLoopKind

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
SPEED = float(os.environ.get("GCS_E2E_SPEED", "2"))


def speed_for(mission: Mission) -> float:
    """SPEED for up to four vehicles, 3/4 of it for more: the emulator must keep up on 2 cores
    shared with the GCS (behind, it batches 10 control ticks and the loop delay grows)."""
    return SPEED if mission.n <= 4 else 0.75 * SPEED


class Emulator:
    """``python -m sim serve`` for one mission on private ports, with a fault control port."""

    def __init__(
        self,
        mission: Mission,
        path: Path,
        extra: list[str],
        shared: bool,
        speed: float | None = None,
    ) -> None:
        self.n = mission.n
        self.speed = speed or speed_for(mission)
        self.path = path
        self.extra = extra
        self.shared = shared
        ports = 1 if shared else self.n
        self.vehicle_base = free_udp_ports(ports)
        self.gcs_base = free_udp_ports(ports)
        self.control_port = free_udp_ports(1)
        self.proc: asyncio.subprocess.Process | None = None
        self.output: list[str] = []

    @property
    def urls(self) -> list[str]:
        if self.shared:  # one socket for the whole fleet, vehicles told apart by system id
            return [f"udpin://127.0.0.1:{self.gcs_base}"]
        return [f"udpin://127.0.0.1:{self.gcs_base + i}" for i in range(self.n)]

    async def start(self) -> None:
        cmd = [sys.executable, "-m", "sim", "serve", "--exit-with-parent"]
        cmd += ["--mission", str(self.path)]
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


def mission_of(name: str, law: str = "improved", duration: float | None = None) -> Mission:
    return load_mission(MISSIONS / f"{name}.toml").with_law(law).with_duration(duration)


def station_for(
    mission: Mission,
    emu: Emulator,
    tmp: Path,
    command: str,
    signing_key: bytes | None = None,
    streams: Streams | None = None,
) -> Station:
    options = Options(
        urls=emu.urls,
        command=command,
        signing_key=signing_key,
        streams=streams,
        time_scale=emu.speed,
        vehicle_clock=True,  # follow the emulator's clock even when it falls behind
        log_dir=tmp,
        live=False,
    )
    return Station(mission, options, Console(file=io.StringIO(), width=200))


def formation_time(station: Station) -> float:
    seq = station.sequence
    if seq.phase != Phase.FORMATION or seq.formation_t0 is None:
        return -1.0
    return station.clock.now() - seq.formation_t0


def offline_rmse(mission: Mission, attitude_loop: AttitudeLoopKind = "mission") -> list[float]:
    """Each vehicle's positional RMSE in the offline study of ``mission``."""
    from sim.study import runner as study

    run = study.run(mission, attitude_loop=attitude_loop)
    return [u["pos_rmse_m"] for u in run.summary()["uavs"]]


def flight_budget(mission: Mission, speed: float | None = None) -> float:
    """Wall seconds a whole flight may take: connect, goto, formation, landing."""
    return (60.0 + mission.duration_s + 60.0) / (speed or speed_for(mission)) + 30.0


async def fly_in_formation(
    emu: Emulator, tmp: Path, extra: list[str] | None = None
) -> tuple[asyncio.subprocess.Process, list[str]]:
    """``python -m gcs fly`` of the emulator's mission as a process, on its clock, logging to
    ``tmp``; returns once its stderr says "step formation" (the process and what it said)."""
    cmd = [sys.executable, "-m", "gcs", "fly", str(emu.path)]
    for url in emu.urls:
        cmd += ["--connect", url]
    cmd += ["--time-scale", str(emu.speed), "--clock", "vehicle"]
    # --json: the report on stdout as well; --no-plot: the figures are tested on their own.
    cmd += ["--log", str(tmp), "--no-status", "--no-plot", "--json", *(extra or [])]
    proc = await asyncio.create_subprocess_exec(
        *cmd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=ROOT
    )
    assert proc.stderr is not None and proc.stdout is not None
    seen: list[str] = []
    async with asyncio.timeout(flight_budget(load_mission(emu.path))):
        while "step formation" not in "".join(seen):
            line = (await proc.stderr.readline()).decode()
            assert line, "".join(seen)
            seen.append(line)
    return proc, seen
