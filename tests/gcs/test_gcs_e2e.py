"""End to end over real UDP: the ground station flies the bundled emulator (its own process).

Each test starts ``python -m sim serve`` on ports of its own (so tests never share a socket) at
``--speed`` SPEED, and flies it with :class:`gcs.station.Station` in this process, its clock scaled
by the same factor, or with ``python -m gcs fly`` as a process (Ctrl-C). Fault knobs go through
the emulator's control port. Every wait is a condition with a timeout.
"""

from __future__ import annotations

import asyncio
import json
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_harness import (
    MISSIONS,
    ROOT,
    flight_budget,
    formation_time,
    mission_of,
    offline_rmse,
    station_for,
    until,
)
from udp_ports import free_udp_ports

pytestmark = pytest.mark.slow


@pytest.mark.asyncio
@pytest.mark.timeout(240)
@pytest.mark.parametrize("law", ["paper", "improved"])
@pytest.mark.parametrize(
    ("command", "adjacency"), [("acceleration", "constant"), ("attitude", "weighted")]
)
@pytest.mark.parametrize("name", ["tetrahedron", "octahedron", "cube"])
async def test_mission_flies_converges_and_lands(
    emulator: Callable[..., Any], tmp_path: Path, name: str, command: str, adjacency: str, law: str
) -> None:
    """Each paper mission under both laws, both commands and both adjacency modes (paired, to
    keep CI short)."""
    mission = mission_of(name, law).with_adjacency(adjacency)
    emu = await emulator(mission, MISSIONS / f"{name}.toml")
    station = station_for(mission, emu, tmp_path, command)
    report = await asyncio.wait_for(station.run(tmp_path / "report.json"), flight_budget(mission))
    assert report["outcome"] == "ok", (report["failure"], station.console.file.getvalue())
    assert report["landed_disarmed"] and report["released"] == []
    assert json.loads((tmp_path / "report.json").read_text())["mission"] == name
    finals = [v["final_pos_err_m"] for v in report["vehicles"]]
    assert all(f is not None and f < 0.10 for f in finals), finals
    # Every vehicle's RMSE within 20 % of the offline study of the same mission, law and
    # adjacency, its vehicles flying the attitude loop the emulator's fly (docs/gcs.md,
    # "Flights against the study"; measured: within a few per cent).
    ours = np.array([v["pos_rmse_m"] for v in report["vehicles"]])
    ref = np.array(offline_rmse(mission, "px4"))
    assert np.all(np.abs(ours / ref - 1.0) <= 0.2), (ours, ref)
    if law == "improved":
        # Against the study under the law's own attitude loop (25 rad/s, not the emulator's
        # 20): the fleet's RMSE still within 20 %. The paper's slow attitude gains make the
        # paper law's study another flight (0.4-1.05x), so that one is only reported.
        mine = np.array(offline_rmse(mission))
        fleet_ratio = np.sqrt(np.mean(ours**2)) / np.sqrt(np.mean(mine**2))
        assert 0.8 <= fleet_ratio <= 1.2, (ours, mine)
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


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_demo_sets_the_flight_beside_the_study(tmp_path: Path) -> None:
    """``python -m gcs demo`` (the README's main command) on private ports: it starts the
    emulator, flies, lands, and reports every vehicle's RMSE beside the offline study's."""
    mission = mission_of("tetrahedron", "paper")
    gcs_base, vehicle_base = free_udp_ports(mission.n), free_udp_ports(mission.n)
    cmd = [sys.executable, "-m", "gcs", "demo", str(MISSIONS / "tetrahedron.toml")]
    cmd += ["--speed", "2", "--no-status", "--log", str(tmp_path)]
    cmd += [f"--connect=udpin://127.0.0.1:{gcs_base + i}" for i in range(mission.n)]
    cmd += [f"--sim-arg=--local-port={vehicle_base}", f"--sim-arg=--remote-port={gcs_base}"]
    cmd += ["--sim-arg=--remote-port-max=65535"]
    proc = await asyncio.create_subprocess_exec(
        *cmd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=ROOT
    )
    stdout, stderr = await asyncio.wait_for(proc.communicate(), flight_budget(mission))
    assert proc.returncode == 0, stderr.decode()[-3000:]
    report = json.loads(stdout)
    assert report == json.loads((tmp_path / "report.json").read_text())
    assert report["study"] == {"attitude_loop": "px4", "law": "paper", "adjacency": "constant"}
    ratios = [v["pos_rmse_m"] / v["study_pos_rmse_m"] for v in report["vehicles"]]
    assert all(abs(r - 1.0) <= 0.2 for r in ratios), ratios
    assert "/ study" in stderr.decode()
