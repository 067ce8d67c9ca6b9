"""``python -m sim serve --signing-key FILE`` over real UDP: every vehicle signs what it sends and
obeys only packets signed with its key, as PX4 does with a key on its SD card
(docs/px4-conformance.md, "MAVLink 2 signing").

The ground station of :mod:`emulator_harness` signs with the right key; injectors are ground
stations of their own on other ports, sending to the vehicles' ports unsigned or signed with
another key, as a rogue ground station would.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import ROOT, Emulator, GroundStation, open_gcs
from pymavlink.dialects.v20 import common as mav
from udp_ports import free_udp_ports

from gcs.mavlink import px4
from gcs.mavlink.codec import PeerCodec, load_signing_key, signing_timestamp

SPEED = 3.0
KEY_HEX = "5a" * 16 + "c3" * 16  # the vehicles' key, as 64 hex digits in the key file
WRONG = bytes(range(32))
FORCE_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "signing.key"
    path.write_text(KEY_HEX + "\n")
    return path


def _command(sysid: int, command: int, *params: float) -> Any:
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    return mav.MAVLink_command_long_message(sysid, 1, command, 0, *p)


def _verifier(key: bytes) -> Any:
    """A pymavlink parser holding ``key`` and no allow_unsigned callback: it takes only packets
    signed with ``key``, in increasing timestamp order per stream."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    parser.signing.secret_key = key
    return parser


def _checked(parser: Any, datagrams: list[bytes]) -> tuple[int, list[str]]:
    """(packets ``parser`` accepted as signed, reasons of the refused) over ``datagrams``."""
    good, bad = 0, []
    for data in datagrams:
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                bad.append(str(msg.reason))
            elif msg.get_signed():
                good += 1
            else:
                bad.append(f"unsigned {msg.get_type()}")
    return good, bad


def _heartbeats(gcs: GroundStation, since: float, sysid: int = 1) -> list[Any]:
    return [r.msg for r in gcs.of_type("HEARTBEAT", since) if r.msg.get_srcSystem() == sysid]


def _acks(gcs: GroundStation, command: int, sysid: int = 1) -> list[int]:
    return [
        r.msg.result
        for r in gcs.of_type("COMMAND_ACK")
        if r.msg.command == command and r.msg.get_srcSystem() == sysid
    ]


def _stop_count(out: str, what: str) -> int:
    """A counter of the emulator's last line, e.g. ``rejected-by-signing 6``."""
    words = out.split()
    return int(words[words.index(what) + 1])


@pytest.mark.asyncio
@pytest.mark.timeout(90)
async def test_signed_vehicle_signs_everything_and_obeys_only_its_key(key_file: Path) -> None:
    key = load_signing_key(key_file)
    base = free_udp_ports(4)
    gcs = await open_gcs(base, base + 1)
    gcs.keep_raw = True
    gcs.sign_with(key)
    rogue = await open_gcs(base + 2, base + 1)  # unsigned, impersonating the GCS's ids
    forger = await open_gcs(base + 3, base + 1)  # signs, with another key
    forger.sign_with(WRONG)
    emu = Emulator.at(base, SPEED, "--signing-key", str(key_file))
    await emu.start()
    try:
        assert emu.banner.rstrip().endswith(", signing"), emu.banner
        await gcs.until(
            lambda: any(h.system_status == px4.SystemStatus.STANDBY for h in _heartbeats(gcs, 0)),
            30,
            "a ready (STANDBY) heartbeat",
        )
        # Everything the vehicle sent so far is signed with the key, timestamps increasing.
        sent = list(gcs.raw)
        good, bad = _checked(_verifier(key), sent)
        assert good == len(sent) > 100 and bad == [], (good, len(sent), bad[:3])
        assert _checked(_verifier(WRONG), sent[:50])[1] == ["Invalid signature"] * 50

        # Unsigned and wrongly signed: ARM, OFFBOARD, take-off, plus an unknown message id;
        # RADIO_STATUS is one of the few messages PX4 takes unsigned.
        t0 = gcs.clock
        mode_before = _heartbeats(gcs, 0)[-1].custom_mode
        rogue.send(_command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        rogue.send(_command(1, mav.MAV_CMD_DO_SET_MODE, 1, px4.MainMode.OFFBOARD))
        rogue.send(_command(1, mav.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7))
        unknown = bytearray(PeerCodec(255, 190).encode(_command(1, 400, 1)))
        unknown[7:10] = (60000).to_bytes(3, "little")  # a message id no dialect defines
        rogue.send_raw(bytes(unknown))
        rogue.send(mav.MAVLink_radio_status_message(200, 190, 90, 80, 30, 0, 0))
        forger.send(_command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        forger.send(_command(1, mav.MAV_CMD_DO_SET_MODE, 1, px4.MainMode.OFFBOARD))
        await gcs.until_time(t0 + 2.5, SPEED, "2.5 s after the injection")
        assert gcs.of_type("COMMAND_ACK") == []
        assert rogue.log == [] and forger.log == []  # nothing came back: replies not diverted
        after = _heartbeats(gcs, t0 + 0.1)
        assert len(after) >= 2
        assert all(not h.base_mode & px4.BaseMode.SAFETY_ARMED for h in after)
        assert all(h.custom_mode == mode_before for h in after)

        # The same commands signed with the key are answered and obeyed.
        gcs.send(_command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        await gcs.until(lambda: _acks(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM), 10, "ARM ACK")
        await gcs.until(
            lambda: any(h.base_mode & px4.BaseMode.SAFETY_ARMED for h in _heartbeats(gcs, t0)),
            10,
            "an armed heartbeat",
        )
        gcs.send(_command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0))
        gcs.send(_command(1, mav.MAV_CMD_DO_SET_MODE, 1, px4.MainMode.OFFBOARD))
        await gcs.until(lambda: _acks(gcs, mav.MAV_CMD_DO_SET_MODE), 10, "DO_SET_MODE ACK")
        t1 = gcs.clock
        await gcs.until(
            lambda: any(h.custom_mode == px4.Px4Mode.OFFBOARD for h in _heartbeats(gcs, t1)),
            10,
            "an OFFBOARD heartbeat",
        )
        assert _acks(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM) == [0, 0]
        assert _acks(gcs, mav.MAV_CMD_DO_SET_MODE) == [0]
        assert rogue.log == [] and forger.log == []
    finally:
        code, out, err = await emu.stop()
    assert code == 0, err
    # Six packets refused (three unsigned commands, the unknown id, two wrongly signed); the
    # unsigned RADIO_STATUS is taken, as PX4 takes it.
    assert _stop_count(out, "rejected-by-signing") == 6, out
    assert _stop_count(out, "malformed") == 0, out


@pytest.mark.asyncio
@pytest.mark.timeout(90)
async def test_a_forger_cannot_lock_out_the_key_and_setup_signing_is_ignored(
    key_file: Path,
) -> None:
    """On one shared port (as behind a router): a packet signed with another key and a
    timestamp ten minutes ahead, under the GCS's own ids, must not make the GCS's next packets
    look like replays; SETUP_SIGNING over UDP changes nothing (PX4 v1.17 takes it on USB only)."""
    key = load_signing_key(key_file)
    base = free_udp_ports(3)
    gcs = await open_gcs(base, base + 1)
    gcs.keep_raw = True
    gcs.sign_with(key)
    forger = await open_gcs(base + 2, base + 1)
    forged = PeerCodec(255, 190, WRONG)  # the GCS's ids, another key, ten minutes ahead
    forged.mav.signing.timestamp = signing_timestamp() + 600 * 100_000
    emu = Emulator.shared(base + 1, base, SPEED, "--signing-key", str(key_file), vehicles=2)
    await emu.start()
    try:
        await gcs.until(
            lambda: all(
                any(h.system_status == px4.SystemStatus.STANDBY for h in _heartbeats(gcs, 0, s))
                for s in (1, 2)
            ),
            30,
            "both vehicles ready",
        )
        gcs.send(_command(2, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        await gcs.until(lambda: _acks(gcs, mav.MAV_CMD_REQUEST_MESSAGE, 2), 10, "first ACK")
        forger.send_raw(forged.encode(_command(2, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)))
        new_key = list(os.urandom(32))
        gcs.send(mav.MAVLink_setup_signing_message(2, 1, new_key, signing_timestamp()))
        gcs.send(mav.MAVLink_setup_signing_message(1, 1, new_key, signing_timestamp()))
        t0 = gcs.clock
        gcs.send(_command(2, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        await gcs.until(lambda: _acks(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 2), 10, "ARM ACK")
        assert _acks(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 2) == [0]
        assert _acks(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == []  # nobody asked vehicle 1
        await gcs.until_time(t0 + 1.5, SPEED, "1.5 s after SETUP_SIGNING")
        # Both vehicles still sign with the key they started with.
        since = len(gcs.raw)
        await gcs.until(lambda: len(gcs.raw) > since + 100, 10, "100 more datagrams")
        good, bad = _checked(_verifier(key), gcs.raw)
        assert bad == [] and good == len(gcs.raw), bad[:3]
        assert {d[5] for d in gcs.raw[since:]} == {1, 2}  # header byte 5: the sender's sysid
        assert forger.log == []
    finally:
        code, out, err = await emu.stop()
    assert code == 0, err
    assert _stop_count(out, "rejected-by-signing") == 1, out


@pytest.mark.timeout(60)
def test_signing_key_option_and_its_mistakes(tmp_path: Path) -> None:
    def serve(*args: str) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, "-m", "sim", "serve", *args]
        return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=50)

    helped = serve("--help")
    assert helped.returncode == 0 and "--signing-key FILE" in helped.stdout
    missing = serve("--vehicles", "1", "--signing-key", str(tmp_path / "absent.key"))
    assert missing.returncode == 2
    assert missing.stderr.strip().splitlines() == [
        f"sim serve: error: signing key {tmp_path / 'absent.key'}: cannot read "
        "(No such file or directory)"
    ]
    (tmp_path / "empty.key").write_text("")
    empty = serve("--vehicles", "1", "--signing-key", str(tmp_path / "empty.key"))
    assert empty.returncode == 2 and "file is empty" in empty.stderr
    assert "Traceback" not in missing.stderr + empty.stderr
