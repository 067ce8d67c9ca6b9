"""End to end with MAVLink 2 signing: the bundled emulator started with ``--signing-key`` (every
vehicle signs and obeys only its key, as PX4 with a key on its SD card) flown by the ground
station holding the same key, while a rogue ground station tries to take vehicle 1 over.

The vehicle-side counterpart of ``tests/gcs/test_gcs_link.py::test_signing_rejects_unsigned_
injection`` (there the GCS drops an unsigned injector; here the vehicles do). The rogue is a real
UDP socket with a plain pymavlink encoder, sending to vehicle 1's own port under the GCS's
system and component ids. Every wait is a condition with a timeout.
"""

from __future__ import annotations

import asyncio
import json
import socket
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from e2e_harness import (
    MISSIONS,
    ROOT,
    Emulator,
    flight_budget,
    formation_time,
    mission_of,
    station_for,
)
from pymavlink.dialects.v20 import common as mav
from waiting import until

from gcs.mavlink import px4
from gcs.mavlink.codec import load_signing_key, read_tlog
from gcs.station import Station

pytestmark = pytest.mark.slow

KEY_HEX = "a7" * 8 + "3c" * 8 + "e1" * 8 + "59" * 8
# The rogue's traffic, one round every ROGUE_PERIOD_S of wall time, from formation time
# ROGUE_FROM_S to ROGUE_TO_S (the formation lasts 15 s; the GCS lands everyone after it).
ROGUE_PERIOD_S = 0.02
ROGUE_FROM_S, ROGUE_TO_S = 2.0, 11.0
FORCE_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in the air


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "signing.key"
    path.write_text(KEY_HEX + "\n")
    return path


def _setpoint(target: int, type_mask: int, p: tuple[float, ...], a: tuple[float, ...]) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED to ``target``: position ``p`` and acceleration ``a`` (NED)."""
    return mav.MAVLink_set_position_target_local_ned_message(
        0, target, 1, mav.MAV_FRAME_LOCAL_NED, type_mask, *p, 0, 0, 0, *a, 0, 0
    )


def _rogue_round(target: int) -> list[Any]:
    """What a rogue GCS sends to take vehicle ``target`` over: land, force-disarm, POSCTL, and
    setpoints that would throw it 100 m away or accelerate it flat out."""
    nan = float("nan")
    return [
        mav.MAVLink_command_long_message(target, 1, mav.MAV_CMD_NAV_LAND, 0, *[nan] * 7),
        mav.MAVLink_command_long_message(
            target, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE_DISARM, 0, 0, 0, 0, 0
        ),
        mav.MAVLink_command_long_message(
            target, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, px4.MainMode.POSCTL, 0, 0, 0, 0, 0
        ),
        _setpoint(target, 0b0000_1111_1111_1000, (100.0, -100.0, -40.0), (0, 0, 0)),  # position
        _setpoint(target, 2111, (0, 0, 0), (30.0, -30.0, -20.0)),  # acceleration only
    ]


async def _rogue(port: int, station: Station, flight: asyncio.Future[Any]) -> int:
    """Send rogue rounds to 127.0.0.1:``port`` while the formation clock is in the rogue's
    window; returns how many datagrams went out."""
    encoder = mav.MAVLink(None, srcSystem=255, srcComponent=190)  # the GCS's ids, no key
    sent = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        while ROGUE_FROM_S <= formation_time(station) < ROGUE_TO_S and not flight.done():
            for msg in _rogue_round(1):
                sock.sendto(msg.pack(encoder), ("127.0.0.1", port))
                encoder.seq = (encoder.seq + 1) % 256
                sent += 1
            await asyncio.sleep(ROGUE_PERIOD_S)  # paces the traffic; no state is awaited
    return sent


def _offboard_until_landed(tlog: Path, sysid: int) -> tuple[int, list[str]]:
    """(vehicle ``sysid``'s heartbeats from its first armed OFFBOARD one until the GCS sent it
    NAV_LAND, the states other than armed OFFBOARD among them)."""
    seen, other, flying = 0, [], False
    for _, msg in read_tlog(tlog):
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcSystem() == sysid and msg.get_srcComponent() == 1:
            armed = bool(msg.base_mode & px4.BaseMode.SAFETY_ARMED)
            offboard = msg.custom_mode == px4.Px4Mode.OFFBOARD
            flying = flying or (armed and offboard)
            if flying:
                seen += 1
                if not (armed and offboard):
                    other.append(f"{px4.mode_name(msg.custom_mode)} base_mode {msg.base_mode:#x}")
        elif (
            kind == "COMMAND_LONG"
            and msg.get_srcSystem() == 255
            and msg.target_system == sysid
            and msg.command == mav.MAV_CMD_NAV_LAND
        ):
            break
    return seen, other


def _stop_count(lines: list[str], what: str) -> int:
    """A counter of the emulator's last line (``sim serve: stopped ... rejected-by-signing N``)."""
    words = lines[-1].split()
    return int(words[words.index(what) + 1])


async def _stopped(emu: Emulator) -> list[str]:
    """Stop the emulator; its output once the last line is in."""
    await emu.stop()
    await until(lambda: "stopped at" in "".join(emu.output), 10, "the emulator's last line")
    return [line for line in emu.output if line.startswith("sim serve: stopped")]


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_signed_flight_shrugs_off_an_unsigned_rogue(
    emulator: Callable[..., Any], tmp_path: Path, key_file: Path
) -> None:
    mission = mission_of("tetrahedron", duration=15.0)
    emu = await emulator(
        mission, MISSIONS / "tetrahedron.toml", extra=["--signing-key", str(key_file)]
    )
    assert emu.output[0].rstrip().endswith(", signing"), emu.output
    station = station_for(mission, emu, tmp_path, "acceleration", load_signing_key(key_file))
    flight = asyncio.ensure_future(station.run(tmp_path / "report.json"))
    await until(
        lambda: formation_time(station) >= ROGUE_FROM_S or flight.done(),
        flight_budget(mission),
        f"formation t >= {ROGUE_FROM_S} s",
    )
    assert not flight.done(), flight.result()["failure"]
    sent = await _rogue(emu.vehicle_base, station, flight)
    report = await asyncio.wait_for(flight, flight_budget(mission))
    lines = await _stopped(emu)

    assert report["outcome"] == "ok", (report["reasons"], station.console.file.getvalue())
    assert report["landed_disarmed"] and report["released"] == [], report
    finals = [v["final_mean_pos_err_m"] for v in report["vehicles"]]
    assert all(f is not None and f < 0.10 for f in finals), finals
    # Vehicle 1 flew armed in OFFBOARD from its first OFFBOARD heartbeat until the GCS landed it.
    seen, other = _offboard_until_landed(tmp_path / "flight.tlog", 1)
    assert seen >= 15 and other == [], (seen, other)
    # Every rogue datagram was counted and refused; the GCS's own signed traffic never was.
    assert sent >= 100, sent
    assert _stop_count(lines, "rejected-by-signing") == sent, (sent, lines)
    assert _stop_count(lines, "malformed") == 0, lines
    assert report["malformed_datagrams"] == 0  # and the GCS took every vehicle packet


@pytest.mark.asyncio
@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("gcs_key", "failure"),
    [
        # Every vehicle packet fails the GCS's signature check: nothing is ever heard.
        ("wrong", "connect: vehicle 1 (slot 0): no HEARTBEAT"),
        # Without a key the GCS hears the signed vehicles (signatures are not checked) but they
        # drop its unsigned commands: the first step that needs an answer fails.
        (None, "offboard: vehicle 1 (slot 0) did not enter OFFBOARD within 5 s"),
    ],
)
async def test_gcs_without_the_key_fails_cleanly(
    emulator: Callable[..., Any],
    tmp_path: Path,
    key_file: Path,
    gcs_key: str | None,
    failure: str,
) -> None:
    """``python -m gcs fly`` against signed vehicles with another key, or none: exit code 1 and
    one failure line naming the vehicle and the step, no traceback."""
    mission = mission_of("tetrahedron", duration=15.0)
    emu = await emulator(
        mission, MISSIONS / "tetrahedron.toml", extra=["--signing-key", str(key_file)]
    )
    cmd = [sys.executable, "-m", "gcs", "fly", str(MISSIONS / "tetrahedron.toml")]
    for url in emu.urls:
        cmd += ["--connect", url]
    if gcs_key is not None:
        wrong = tmp_path / "wrong.key"
        wrong.write_text("not the vehicles' passphrase\n")
        cmd += ["--signing-key", str(wrong)]
    # Vehicle clock at the emulator's speed while vehicles are heard; with nothing heard the GCS
    # clock runs at --time-scale, so the 30 s connect timeout passes in 3 wall seconds.
    scale = emu.speed if gcs_key is None else 10.0
    cmd += ["--clock", "vehicle", "--time-scale", str(scale), "--log", str(tmp_path / "log")]
    cmd += ["--no-status", "--no-plot", "--json"]
    proc = await asyncio.create_subprocess_exec(
        *cmd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=ROOT
    )
    out, err = await asyncio.wait_for(proc.communicate(), 90)
    stderr = err.decode()
    assert proc.returncode == 1, stderr[-2000:]
    assert "Traceback" not in stderr
    report = json.loads(out)  # stdout is the report alone
    assert report["outcome"] == "failed" and report["failure"].startswith(failure), report
    assert report["landed_disarmed"], report
    assert "flight failed: " in stderr
    if gcs_key is not None:
        assert "Invalid signature" in stderr  # the dropped-datagram warnings say why
    lines = await _stopped(emu)
    # With another key the GCS never hears a vehicle, so it never sends; without a key its
    # requests and commands reach the vehicles unsigned and are refused.
    assert (_stop_count(lines, "rejected-by-signing") > 0) == (gcs_key is None), lines
