"""End to end over real UDP: the ground station flies the bundled emulator (its own process).

Each test starts ``python -m sim serve`` on ports of its own (so tests never share a socket) at
``--speed`` SPEED, and flies it with :class:`gcs.station.Station` in this process, its clock scaled
by the same factor, or with ``python -m gcs fly`` as a process (Ctrl-C). Fault knobs go through
the emulator's control port. Every wait is a condition with a timeout.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import socket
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
    fly_in_formation,
    formation_time,
    mission_of,
    offline_rmse,
    station_for,
)
from pymavlink.dialects.v20 import common as mavlink
from udp_ports import free_udp_ports
from waiting import until

from gcs.mavlink import px4

pytestmark = pytest.mark.slow


def settled(report: dict[str, Any]) -> list[float]:
    """Each vehicle's final error: the mean error vector over the formation's last second (one
    sample of the estimate's wander does not decide it; gcs.report.FINAL_WINDOW_S)."""
    return [v["final_mean_pos_err_m"] for v in report["vehicles"]]


@pytest.mark.asyncio
@pytest.mark.timeout(300)
@pytest.mark.parametrize("command", ["acceleration", "attitude", "velocity"])
@pytest.mark.parametrize("name", ["tetrahedron", "octahedron", "cube"])
async def test_improved_law_flies_every_mission_and_command(
    emulator: Callable[..., Any], tmp_path: Path, name: str, command: str
) -> None:
    """Issue 9's bar against the PX4-like emulator (SIH's drag, lag and estimate): every shipped
    paper shape with every setpoint type, the improved law, landed and disarmed, no goto
    failure, every vehicle's RMSE after 10 s < 0.15 m and final error < 0.10 m."""
    mission = mission_of(name)
    emu = await emulator(mission, MISSIONS / f"{name}.toml")
    station = station_for(mission, emu, tmp_path, command)
    report = await asyncio.wait_for(station.run(tmp_path / "report.json"), flight_budget(mission))
    assert report["outcome"] == "ok", (report["failure"], station.console.file.getvalue())
    assert report["landed_disarmed"] and report["released"] == []
    assert json.loads((tmp_path / "report.json").read_text())["mission"] == name
    after = [v["pos_rmse_after_10s_m"] for v in report["vehicles"]]
    print(f"\n{name} {command}: RMSE after 10 s {after}, last second {settled(report)}")
    assert all(a is not None and a < 0.15 for a in after), after
    assert all(f is not None and f < 0.10 for f in settled(report)), settled(report)
    # Tick jitter is the host's timer wake-ups times the emulator's speed (40-60 ms at p99 on a
    # noisy 2-core VM at speed 1.5): reported, measured in `python -m bench gcs`, not a bar.


@pytest.mark.asyncio
@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", ["tetrahedron", "octahedron", "cube"])
async def test_paper_law_flies_and_lands_under_drag(
    emulator: Callable[..., Any], tmp_path: Path, name: str
) -> None:
    """The paper's law as printed against the PX4-like emulator: it flies every shape and lands;
    under SIH's drag it holds metres off (docs/laws.md, "The paper law under drag"): the errors
    are reported, and must stay below the geofence's reach."""
    mission = mission_of(name, "paper")
    emu = await emulator(mission, MISSIONS / f"{name}.toml")
    station = station_for(mission, emu, tmp_path, "acceleration")
    report = await asyncio.wait_for(station.run(), flight_budget(mission))
    assert report["outcome"] == "ok", report["failure"]
    assert report["landed_disarmed"] and report["released"] == []
    after = [v["pos_rmse_after_10s_m"] for v in report["vehicles"]]
    print(f"\npaper law, {name}: RMSE after 10 s {after}, final {settled(report)}")
    assert all(a is not None and a < 10.0 for a in after), after


@pytest.mark.asyncio
@pytest.mark.timeout(300)
async def test_gusts_loss_and_jitter_improved_law_holds(
    emulator: Callable[..., Any], tmp_path: Path
) -> None:
    """Gusts of 1.5 m/s^2 (RMS of the gust vector's magnitude: 0.87 m/s^2 per axis, docs/gcs.md),
    10 % loss each way and 30 ms jitter on every link, on top of the PX4-like vehicle: the
    improved law's RMSE after 10 s stays below 0.30 m."""
    mission = mission_of("octahedron", duration=20.0)
    # Real time: the disturbances are this test's subject, not the host's timer noise that a
    # faster emulator multiplies (RMSE max 0.23 m at speed 1, 0.27-0.43 m at 1.5 on a noisy VM).
    emu = await emulator(mission, MISSIONS / "octahedron.toml", ["--wind", "0.87"], speed=1.0)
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
    report = await asyncio.wait_for(station.run(), flight_budget(mission, emu.speed))
    assert report["outcome"] == "ok", report["failure"]
    assert report["landed_disarmed"]
    after = [v["pos_rmse_after_10s_m"] for v in report["vehicles"]]
    print(f"\ngusts, loss, jitter: RMSE after 10 s {after}")
    assert all(a is not None and a < 0.30 for a in after), after


@pytest.mark.asyncio
@pytest.mark.timeout(300)
async def test_ideal_emulator_flight_matches_the_offline_study(
    emulator: Callable[..., Any], tmp_path: Path
) -> None:
    """``sim serve --ideal`` (Eq. 4's vehicle, the truth as estimate): the flight's RMSE within
    20 % of the offline study of the same mission on the same attitude loop, vehicle by vehicle
    (docs/gcs.md, "Flights against the study"). A study under other conditions does not match:
    the check can fail."""
    mission = mission_of("cube", "paper")
    emu = await emulator(mission, MISSIONS / "cube.toml", ["--ideal"])
    station = station_for(mission, emu, tmp_path, "acceleration")
    report = await asyncio.wait_for(station.run(), flight_budget(mission))
    assert report["outcome"] == "ok", report["failure"]
    ours = np.array([v["pos_rmse_m"] for v in report["vehicles"]])
    ref = np.array(offline_rmse(mission, "ideal"))
    assert np.all(np.abs(ours / ref - 1.0) <= 0.2), (ours, ref)
    other = np.array(offline_rmse(mission, "mission"))
    assert not np.all(np.abs(ours / other - 1.0) <= 0.2), (ours, other)


@pytest.mark.asyncio
@pytest.mark.timeout(300)
async def test_one_shared_port_with_discovery(emulator: Callable[..., Any], tmp_path: Path) -> None:
    """The whole fleet behind one UDP endpoint (as behind a MAVLink router), slots given to
    system ids in the order their heartbeats arrive."""
    base = mission_of("tetrahedron")
    mission = base.model_copy(update={"gcs": base.gcs.model_copy(update={"assign": "discovery"})})
    emu = await emulator(mission, MISSIONS / "tetrahedron.toml", shared=True)
    station = station_for(mission, emu, tmp_path, "acceleration")
    report = await asyncio.wait_for(station.run(), flight_budget(mission))
    assert report["outcome"] == "ok", report["failure"]
    assert len(station.links) == 1 and report["landed_disarmed"]
    assert sorted(v["sysid"] for v in report["vehicles"]) == [1, 2, 3, 4]
    assert all(f is not None and f < 0.10 for f in settled(report)), settled(report)


@pytest.mark.asyncio
@pytest.mark.timeout(300)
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
    # The formation flew to its end without vehicle 4: degraded, not ok (docs/security.md).
    assert report["outcome"] == "degraded" and report["reasons"] == {"4": ["link lost"]}, report
    others = [f for k, f in enumerate(settled(report)) if k != 3]
    assert all(f is not None and f < 0.10 for f in others), others
    assert "link lost" in station.console.file.getvalue()


@pytest.mark.asyncio
@pytest.mark.timeout(300)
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
    others = [f for k, f in enumerate(settled(report)) if k != 1]
    assert all(f is not None and f < 0.10 for f in others), others


@pytest.mark.asyncio
@pytest.mark.timeout(300)
async def test_ctrl_c_lands_everyone(emulator: Callable[..., Any], tmp_path: Path) -> None:
    """SIGINT to a ``python -m gcs fly`` process mid-formation: everyone lands, exit code 130."""
    mission = mission_of("tetrahedron")
    emu = await emulator(mission, MISSIONS / "tetrahedron.toml")
    proc, _ = await fly_in_formation(emu, tmp_path, ["--law", "improved"])
    proc.send_signal(signal.SIGINT)
    stdout, stderr = await asyncio.wait_for(proc.communicate(), flight_budget(mission))
    assert proc.returncode == 130, stderr.decode()
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["outcome"] == "aborted" and report["landed_disarmed"]
    assert "Ctrl-C: landing all vehicles" in stderr.decode()
    assert json.loads(stdout)["outcome"] == "aborted"
    assert (tmp_path / "flight.tlog").stat().st_size > 0 and (tmp_path / "ticks.csv").exists()


async def _demo(name: str, log: Path, *extra: str) -> tuple[bytes, bytes]:
    """``python -m gcs demo`` of a shipped mission on private ports at speed 2, exit code 0;
    its stdout and stderr."""
    mission = mission_of(name)
    gcs_base, vehicle_base = free_udp_ports(mission.n), free_udp_ports(mission.n)
    cmd = [sys.executable, "-m", "gcs", "demo", str(MISSIONS / f"{name}.toml")]
    cmd += ["--speed", "2", "--no-status", "--log", str(log), *extra]
    cmd += [f"--connect=udpin://127.0.0.1:{gcs_base + i}" for i in range(mission.n)]
    cmd += [f"--sim-arg=--local-port={vehicle_base}", f"--sim-arg=--remote-port={gcs_base}"]
    cmd += ["--sim-arg=--remote-port-max=65535"]
    proc = await asyncio.create_subprocess_exec(
        *cmd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=ROOT
    )
    stdout, stderr = await asyncio.wait_for(proc.communicate(), flight_budget(mission) + 120.0)
    assert proc.returncode == 0, stderr.decode()[-3000:]
    return stdout, stderr


@pytest.mark.asyncio
@pytest.mark.timeout(300)
async def test_demo_sets_the_flight_beside_the_study(tmp_path: Path) -> None:
    """``python -m gcs demo`` (the README's main command) on private ports: it starts the
    emulator, flies, lands, and reports every vehicle's RMSE beside the offline study's."""
    stdout, stderr = await _demo("tetrahedron", tmp_path, "--no-plot", "--json")
    report = json.loads(stdout)
    assert report == json.loads((tmp_path / "report.json").read_text())
    assert report["study"] == {"conditions": "px4", "law": "improved", "adjacency": "constant"}
    ratios = [v["pos_rmse_m"] / v["study_pos_rmse_m"] for v in report["vehicles"]]
    assert all(abs(r - 1.0) <= 0.2 for r in ratios), ratios
    # The table's column heads wrap on an 80-column pipe: look for the word, not the layout.
    assert "study" in stderr.decode().split("ok: logs and report in")[0]


@pytest.mark.asyncio
@pytest.mark.timeout(400)
async def test_the_cube_demo_tells_its_flight_in_about_40_lines(tmp_path: Path) -> None:
    """What a person reads after ``python -m gcs demo`` (the cube, 8 vehicles): events of many
    vehicles as one line each, the report as its table, and a last line with the outcome and
    where the logs, figures and report are; every notice is still in events.log, the report in
    report.json, and the figures are written."""
    stdout, stderr = await _demo("cube", tmp_path)
    lines = (stdout + stderr).decode().splitlines()
    print("\n".join(lines))
    assert len(lines) <= 40, len(lines)
    assert lines[-1] == f"ok: logs, figures and report in {tmp_path}"
    assert any(line.startswith("vehicles 1-8: ") and "OFFBOARD, armed" in line for line in lines)
    events = (tmp_path / "events.log").read_text()
    for sysid in range(1, 9):
        assert f"vehicle {sysid}: connected" in events
        assert f"vehicle {sysid}: local origin from" in events  # a detail: the log only
    assert "local origin" not in "\n".join(lines)
    assert json.loads((tmp_path / "report.json").read_text())["outcome"] == "ok"
    assert (tmp_path / "mission.toml").read_text().startswith("# ")
    for name in ("flight-trajectories.png", "flight-errors.png", "flight-link.png"):
        assert (tmp_path / name).stat().st_size > 40_000, name


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_leaving_gives_every_vehicle_its_default_streams_back(
    emulator: Callable[..., Any], tmp_path: Path
) -> None:
    """``--streams minimal`` turns HIGHRES_IMU (50 Hz in PX4's defaults) off on connection;
    the station, stopped once every vehicle acknowledged its streams, sends interval 0 as it
    leaves: asked from the station's own ports afterwards, each vehicle reports the default
    period again (it would report -1, off, had nothing been restored)."""
    mission = mission_of("tetrahedron")
    emu = await emulator(mission, MISSIONS / "tetrahedron.toml")
    station = station_for(mission, emu, tmp_path, "acceleration", streams="minimal")
    flight = asyncio.create_task(station.run())
    interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    await until(
        lambda: all(
            v.ack(interval) == px4.AckResult.ACCEPTED and not v.awaiting(interval)
            for v in station.fleet.vehicles
        ),
        30.0,
        "every vehicle's streams acknowledged",
    )
    flight.cancel()
    with pytest.raises(asyncio.CancelledError):
        await flight
    highres = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
    for i, sysid in enumerate(mission.sysids()):
        reply = await ask_interval(emu.gcs_base + i, emu.vehicle_base + i, sysid, highres)
        assert reply == round(1e6 / px4.DEFAULT_STREAM_RATES_HZ["HIGHRES_IMU"]), (sysid, reply)


async def ask_interval(port: int, vehicle_port: int, sysid: int, msg_id: int) -> int:
    """GET_MESSAGE_INTERVAL of ``msg_id`` from 127.0.0.1:``port``; the MESSAGE_INTERVAL's
    interval_us (asked again every 0.5 s, for 10 s: UDP)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # The station's socket closes once its reader task has let go of it, a loop turn later.
    await until(lambda: _bound(sock, port), 5.0, f"port {port} free")
    sock.setblocking(False)
    codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    codec.robust_parsing = True
    ask = mavlink.MAVLink_command_long_message(
        sysid, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, msg_id, 0, 0, 0, 0, 0, 0
    ).pack(codec)
    try:
        async with asyncio.timeout(10.0):
            while True:
                sock.sendto(ask, ("127.0.0.1", vehicle_port))
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(0.5):
                        return await _interval_reply(sock, codec, msg_id)
    except TimeoutError:
        raise AssertionError(f"no MESSAGE_INTERVAL from system {sysid} in 10 s") from None
    finally:
        sock.close()


def _bound(sock: socket.socket, port: int) -> bool:
    try:
        sock.bind(("127.0.0.1", port))
    except OSError:
        return False
    return True


async def _interval_reply(sock: socket.socket, codec: mavlink.MAVLink, msg_id: int) -> int:
    loop = asyncio.get_running_loop()
    while True:
        for msg in codec.parse_buffer(await loop.sock_recv(sock, 4096)) or []:
            if msg.get_type() == "MESSAGE_INTERVAL" and msg.message_id == msg_id:
                return int(msg.interval_us)
