"""The datagram edge over real UDP on 127.0.0.1: codec, tlog tap, malformed input, signing (the
codec's checks on real pymavlink packets, and what a link logs of them)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import socket
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from udp_ports import free_udp_ports
from waiting import until

from gcs.fleet import SPOOFED
from gcs.mavlink import link as link_module
from gcs.mavlink import px4
from gcs.mavlink.codec import (
    BAD_SIGNATURE,
    UNKNOWN_MESSAGE,
    PeerCodec,
    RejectionLog,
    Tlog,
    load_signing_key,
    signing_rejection,
    signing_timestamp,
)
from gcs.mavlink.fastcodec import HotStates
from gcs.mavlink.link import Link
from gcs.mavlink.urls import Endpoint, LinkError, parse_url
from gcs.vehicle import Vehicle

KEY = bytes(range(32))
WRONG = b"\x5a" * 32  # a forger's or a misconfigured GCS's key
TEN_MINUTES = 600 * 100_000  # in signing timestamp units (10 us)


def free_port() -> int:
    return free_udp_ports(1)


class Inbox:
    """Collects what a link decodes; await a condition instead of sleeping."""

    def __init__(self) -> None:
        self.messages: list[tuple[mavlink.MAVLink_message, tuple[str, int]]] = []
        self.event = asyncio.Event()

    def __call__(self, link: Link, msg: mavlink.MAVLink_message, addr: tuple[str, int]) -> None:
        self.messages.append((msg, addr))
        self.event.set()

    async def wait_for(self, count: int) -> None:
        async with asyncio.timeout(5):
            while len(self.messages) < count:
                self.event.clear()
                await self.event.wait()


def tlog_messages(path: Path) -> list[mavlink.MAVLink_message]:
    """Every message of a tlog, as mavutil (MAVProxy's reader) reads it."""
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


def heartbeat() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(2, 12, 0x1D, px4.Px4Mode.AUTO_LOITER, 3, 3)


def raw_packet(
    msg: mavlink.MAVLink_message, sysid: int = 1, key: bytes | None = None, compid: int = 1
) -> bytes:
    mav = mavlink.MAVLink(None, sysid, compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = signing_timestamp()
    return bytes(msg.pack(mav))


@pytest.mark.parametrize(
    ("url", "endpoint"),
    [
        ("udpin://127.0.0.1:14540", Endpoint("udpin", "127.0.0.1", 14540)),
        ("udpout://10.0.0.2:14550", Endpoint("udpout", "10.0.0.2", 14550)),
        ("tcpout://127.0.0.1:5760", Endpoint("tcpout", "127.0.0.1", 5760)),
        ("tcp://127.0.0.1:5760", Endpoint("tcpout", "127.0.0.1", 5760)),  # MAVSDK's legacy form
        ("tcpin://0.0.0.0:5760", Endpoint("tcpin", "0.0.0.0", 5760)),
        ("serial:///dev/ttyUSB0:57600", Endpoint("serial", "/dev/ttyUSB0", 57600)),
        ("serial:///dev/ttyACM0", Endpoint("serial", "/dev/ttyACM0", 57600)),
        (
            "serial_flowcontrol:///dev/ttyS1:921600",
            Endpoint("serial_flowcontrol", "/dev/ttyS1", 921600),
        ),
        ("serial://COM3:57600", Endpoint("serial", "COM3", 57600)),  # Windows, MAVSDK's spelling
        ("serial://com12", Endpoint("serial", "com12", 57600)),
        (  # a by-path name keeps its own colons; the baud is the last :DIGITS
            "serial:///dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0:115200",
            Endpoint("serial", "/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0", 115200),
        ),
    ],
)
def test_parse_url_accepts_mavsdk_spellings(url: str, endpoint: Endpoint) -> None:
    assert parse_url(url) == endpoint
    assert parse_url(endpoint.url) == endpoint


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("tcp:/x", "expected udpin://HOST:PORT, udpout://HOST:PORT, tcpin://HOST:PORT"),
        (
            "udp://127.0.0.1:1",
            r"or serial:///dev/DEVICE\[:BAUD\] \(serial://COMn\[:BAUD\] on Windows\)$",
        ),
        ("/dev/ttyUSB0", "expected udpin://HOST:PORT"),
        ("udpin://127.0.0.1", "expected HOST:PORT with a port in 1..65535"),
        ("udpin://:5", "expected HOST:PORT"),
        ("udpin://h:0", "port in 1..65535"),
        ("tcpout://127.0.0.1:70000", "port in 1..65535"),
        ("tcpin://127.0.0.1", "expected HOST:PORT"),
        ("tcpout://0.0.0.0:5760", r"0\.0\.0\.0 is for listening \(tcpin://0\.0\.0\.0:5760\)"),
        ("tcp://0.0.0.0:5760", "0.0.0.0 is for listening"),
        ("udpout://0.0.0.0:14550", r"listening \(udpin://0\.0\.0\.0:14550\)"),
        ("serial://dev/ttyUSB0:57600", r"expected serial:///dev/DEVICE\[:BAUD\] \(a path\)"),
        ("serial://dev/ttyUSB0", r"\(a path\) or serial://COMn\[:BAUD\]$"),
        ("serial://COM0:57600", "expected serial:///dev/DEVICE"),  # Windows counts from COM1
        ("serial://C:/dev/tty:57600", "expected serial:///dev/DEVICE"),
        ("serial://", "expected serial:///dev/DEVICE"),
        ("serial:///dev/ttyUSB0:12345", "baud 12345 is not a standard rate"),
    ],
)
def test_parse_url_refuses_with_one_line_naming_url_and_form(url: str, expected: str) -> None:
    with pytest.raises(LinkError, match=expected) as err:
        parse_url(url)
    message = str(err.value)
    assert message.startswith(f"connection {url!r}: ") and "\n" not in message


def test_key_file(tmp_path: Path) -> None:
    (tmp_path / "raw").write_bytes(KEY)
    (tmp_path / "hex").write_text(KEY.hex() + "\n")
    (tmp_path / "pass").write_text("correct horse\n")
    assert load_signing_key(tmp_path / "raw") == KEY == load_signing_key(tmp_path / "hex")
    assert len(load_signing_key(tmp_path / "pass")) == 32
    with pytest.raises(LinkError, match="cannot read"):
        load_signing_key(tmp_path / "missing")


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_udpin_udpout_roundtrip_and_tlog(tmp_path: Path) -> None:
    port = free_port()
    gcs_in, px4_in = Inbox(), Inbox()
    tlog = Tlog(tmp_path / "t.tlog")
    gcs = await Link(parse_url(f"udpin://127.0.0.1:{port}"), gcs_in, tlog=tlog).open()
    vehicle = await Link(
        parse_url(f"udpout://127.0.0.1:{port}"), px4_in, system_id=1, component_id=1
    ).open()
    try:
        assert gcs.send(heartbeat()) is False  # udpin: nobody heard yet, nowhere to send
        for _ in range(3):
            vehicle.send(heartbeat())
        await gcs_in.wait_for(3)
        msg, _ = gcs_in.messages[0]
        assert msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1
        assert gcs.send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        await px4_in.wait_for(1)
        cmd = px4_in.messages[0][0]
        assert cmd.command == 400 and cmd.get_srcSystem() == 255 and cmd.get_srcComponent() == 190
    finally:
        gcs.close()
        vehicle.close()
        tlog.close()
    kinds = [(m.get_srcSystem(), m.get_type()) for m in tlog_messages(tmp_path / "t.tlog")]
    assert kinds == [(1, "HEARTBEAT")] * 3 + [(255, "COMMAND_LONG")]


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_malformed_datagrams_are_counted_and_dropped(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = free_port()
    inbox = Inbox()
    gcs = await Link(parse_url(f"udpin://127.0.0.1:{port}"), inbox).open()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    good = raw_packet(heartbeat())
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF  # CRC
    try:
        with caplog.at_level(logging.WARNING, logger="gcs.mavlink.link"):
            for data in (b"hello, not mavlink", bytes(corrupt), good[:7], good):
                sock.sendto(data, ("127.0.0.1", port))
            await inbox.wait_for(1)
        assert gcs.malformed == 3 and len(inbox.messages) == 1
        peer = f"127.0.0.1:{sock.getsockname()[1]}"
        warnings = [r.getMessage() for r in caplog.records]
        assert len(warnings) == 3 and all(peer in w for w in warnings)
        assert any("CRC" in w for w in warnings)
    finally:
        sock.close()
        gcs.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_signing_rejects_unsigned_injection() -> None:
    """Signed GCS vs an unsigned injector: the injected packets never reach the vehicle state."""
    port = free_port()
    vehicle = Vehicle(1, 0)
    inbox = Inbox()

    def feed(link: Link, msg: mavlink.MAVLink_message, addr: tuple[str, int]) -> None:
        vehicle.handle(msg, 0.0)
        inbox(link, msg, addr)

    gcs = await Link(parse_url(f"udpin://127.0.0.1:{port}"), feed, signing_key=KEY).open()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    try:
        # The injector claims vehicle 1 is armed in POSCTL and acknowledges an arm command.
        fake = mavlink.MAVLink_heartbeat_message(2, 12, 0xD1, px4.Px4Mode.POSCTL, 5, 3)
        peer.sendto(raw_packet(fake), ("127.0.0.1", port))
        peer.sendto(
            raw_packet(mavlink.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190)),
            ("127.0.0.1", port),
        )
        wrong_key = raw_packet(fake, key=bytes(32))
        peer.sendto(wrong_key, ("127.0.0.1", port))
        # The real, signed vehicle says AUTO.LOITER, disarmed.
        peer.sendto(raw_packet(heartbeat(), key=KEY), ("127.0.0.1", port))
        await inbox.wait_for(1)
        assert len(inbox.messages) == 1 and gcs.malformed == 3
        assert vehicle.mode == "AUTO.LOITER" and not vehicle.armed and vehicle.ack(400) is None
        # And the GCS signs what it sends.
        assert gcs.send(heartbeat())
        data = await asyncio.wait_for(asyncio.get_running_loop().sock_recv(peer, 512), 5)
        assert data[0] == 0xFD and data[2] & mavlink.MAVLINK_IFLAG_SIGNED
    finally:
        peer.close()
        gcs.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_station_keeps_its_report_when_a_link_cannot_open(tmp_path: Path) -> None:
    """A port already taken: the error propagates, yet report.json and the tlog are written."""
    from gcs.core.mission import load_mission
    from gcs.station import Options, Station

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "tetrahedron.toml")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        url = f"udpin://127.0.0.1:{taken.getsockname()[1]}"
        station = Station(mission, Options(urls=[url], log_dir=tmp_path, live=False))
        with pytest.raises(LinkError, match=r"connection udpin://127\.0\.0\.1"):
            await station.run(tmp_path / "report.json")
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["outcome"] == "error" and "LinkError" in report["failure"]
    assert (tmp_path / "flight.tlog").exists() and (tmp_path / "ticks.csv").exists()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_the_schedule_starts_when_the_station_does_not_when_it_was_built(
    tmp_path: Path,
) -> None:
    """What happens before the first tick (numba compiling the law on a cold cache took 12.5 s
    at 254 vehicles) is no late tick: the schedule's first deadline is the clock's now, so the
    station neither counts 600 overruns nor skips them against the connect step."""

    from gcs.core.mission import load_mission
    from gcs.station import Options, Station

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "tetrahedron.toml")
    url = f"udpin://127.0.0.1:{free_udp_ports(1)}"
    station = Station(mission, Options(urls=[url], log_dir=tmp_path, live=False))
    station.clock.t0 -= 5.0  # built five seconds ago: 250 periods
    flight = asyncio.create_task(station.run())
    try:
        await until(lambda: len(station.recorder.jitter_ms) >= 10, 10.0, "ten ticks")
    finally:
        station._stop.set()
        report = await asyncio.wait_for(flight, 10.0)
    assert report["overruns"] < 50, report["overruns"]  # a loaded machine may skip a few
    assert report["phases"]["connect"]["skipped_ticks"] == report["overruns"]


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_global_position_is_read_until_every_vehicle_has_a_better_origin(
    tmp_path: Path,
) -> None:
    """GLOBAL_POSITION_INT only gives a vehicle its origin until HOME_POSITION (or PX4's own
    origin) has, and PX4 streams it at 50 Hz: the station's links hand it on while any vehicle
    may still use it, then count it unread, still in the tlog (gcs.vehicle.ORIGIN_FALLBACK_IDS)."""
    from gcs.core.mission import load_mission
    from gcs.station import Options, Station

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "tetrahedron.toml")
    port = free_udp_ports(1)
    url = f"udpin://127.0.0.1:{port}"
    station = Station(mission, Options(urls=[url], log_dir=tmp_path, live=False))
    flight = asyncio.create_task(station.run())
    socks = []
    for _ in range(mission.n):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))  # each vehicle its own address, as SITL instances
        socks.append(sock)
    vehicles = station.fleet.vehicles

    def send(sysids: list[int], *messages: mavlink.MAVLink_message) -> None:
        for sysid in sysids:
            for msg in messages:
                socks[sysid - 1].sendto(raw_packet(msg, sysid), ("127.0.0.1", port))

    def gpi(lat_e7: int) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_global_position_int_message(
            0, lat_e7, 85455940, 489000, 0, 0, 0, 0, 0
        )

    home = mavlink.MAVLink_home_position_message(
        473977433, 85455938, 489000, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0
    )
    everyone = list(mission.sysids())
    fallback = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    try:
        await until(lambda: station.links, 10.0, "the link open")
        link = station.links[0]
        lpn = mavlink.MAVLink_local_position_ned_message(0, 10.0, 0.0, -1.0, 0.0, 0.0, 0.0)
        send(everyone, heartbeat(), lpn, mavlink.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0))
        await until(lambda: all(v.position_at is not None for v in vehicles), 5.0, "states")
        send(everyone, gpi(473977420))
        await until(
            lambda: all(v.origin_source == "GLOBAL_POSITION_INT" for v in vehicles), 5.0, "GPI"
        )
        send(everyone[:-1], home)
        await until(
            lambda: all(v.origin_source == "HOME_POSITION" for v in vehicles[:-1]), 5.0, "homes"
        )
        assert fallback in link.wanted  # the last vehicle still takes its origin from it
        first = vehicles[-1].origin
        send(everyone[-1:], gpi(473977520))
        await until(lambda: vehicles[-1].origin != first, 5.0, "the last vehicle's new origin")
        send(everyone[-1:], home)
        await until(lambda: vehicles[-1].origin_source == "HOME_POSITION", 5.0, "its home")
        assert fallback not in link.wanted
        ignored = link.ignored
        send(everyone, gpi(473977620))
        await until(lambda: link.ignored == ignored + mission.n, 5.0, "GPIs counted unread")
        assert all(v.origin == pytest.approx((47.3977433, 8.5455938, 489.0)) for v in vehicles)
    finally:
        for sock in socks:
            sock.close()
        station._stop.set()
        await asyncio.wait_for(flight, 10.0)
    kinds = [m.get_type() for m in tlog_messages(tmp_path / "flight.tlog")]
    assert kinds.count("GLOBAL_POSITION_INT") == 2 * mission.n + 1  # every one kept


@contextlib.asynccontextmanager
async def tetrahedron_station(
    tmp_path: Path, peers: int
) -> AsyncIterator[tuple[Any, int, list[socket.socket]]]:
    """A station flying missions/tetrahedron.toml from one udpin link (its link open), its port,
    and ``peers`` sockets on 127.0.0.1 to play its vehicles; stopped and closed after."""
    from gcs.core.mission import load_mission
    from gcs.station import Options, Station

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "tetrahedron.toml")
    port = free_udp_ports(1)
    station = Station(
        mission, Options(urls=[f"udpin://127.0.0.1:{port}"], log_dir=tmp_path, live=False)
    )
    flight = asyncio.create_task(station.run())
    socks = []
    try:
        for _ in range(peers):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            socks.append(sock)
        await until(lambda: station.links, 10.0, "the link open")
        yield station, port, socks
    finally:
        for sock in socks:
            sock.close()
        station._stop.set()
        await asyncio.wait_for(flight, 10.0)


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_status_decoded_compiled_or_by_pymavlink_leaves_a_vehicle_the_same(
    tmp_path: Path,
) -> None:
    """HEARTBEAT, SYS_STATUS and EXTENDED_SYS_STATE in clean datagrams go the compiled way
    (gcs.mavlink.fastcodec, Vehicle.take); beside a corrupt frame, through pymavlink
    (Vehicle.handle). Two vehicles sent the same messages, one each way, connect alike and end
    with the same mode, armed state, pre-arm state, landed state and notices (a camera's
    heartbeat on their system id changes nothing); a spoofer's health and heartbeat, the
    compiled way, are dropped and counted."""
    corrupt = bytearray(raw_packet(highres_imu(), 2))
    corrupt[-1] ^= 0xFF

    def send(msg: mavlink.MAVLink_message, compid: int = 1) -> None:
        socks[0].sendto(raw_packet(msg, 1, compid=compid), ("127.0.0.1", port))
        socks[1].sendto(raw_packet(msg, 2, compid=compid) + bytes(corrupt), ("127.0.0.1", port))

    def mode(custom_mode: int, armed: bool) -> mavlink.MAVLink_message:
        base = 0x1D | (0x80 if armed else 0)
        return mavlink.MAVLink_heartbeat_message(2, 12, base, custom_mode, 4 if armed else 3, 3)

    def sys_status(health: int) -> mavlink.MAVLink_message:
        present = px4.SYS_STATUS_SENSORS_PRESENT
        return mavlink.MAVLink_sys_status_message(present, present, health, *[0] * 10)

    prearm, landed = px4.SYS_STATUS_PREARM_CHECK, mavlink.MAVLink_extended_sys_state_message
    async with tetrahedron_station(tmp_path, 3) as (station, port, socks):
        fast, slow = station.fleet.by_sysid[1], station.fleet.by_sysid[2]
        link = station.links[0]
        send(heartbeat())
        await until(lambda: fast.heartbeat_at and slow.heartbeat_at, 5.0, "heartbeats")
        loiter, offboard = int(px4.Px4Mode.AUTO_LOITER), int(px4.Px4Mode.OFFBOARD)
        dropped = station.fleet.dropped_by_kind(SPOOFED)
        for msg in (sys_status(prearm), mode(offboard, True)):  # a spoofer
            socks[2].sendto(raw_packet(msg, 1), ("127.0.0.1", port))
        await until(lambda: station.fleet.dropped_by_kind(SPOOFED) == dropped + 2, 5.0, "spoof")
        steps = [
            (sys_status(0), 1, (False, None, loiter, False)),
            (sys_status(prearm | 0xFF), 1, (True, None, loiter, False)),
            (mode(offboard, True), 1, (True, None, offboard, True)),
            (landed(0, 2), 1, (True, px4.LandedState.IN_AIR, offboard, True)),
            (mode(loiter, False), 100, (True, px4.LandedState.IN_AIR, offboard, True)),  # camera
            (sys_status(0xFF), 1, (False, px4.LandedState.IN_AIR, offboard, True)),
            (mode(loiter, False), 1, (False, px4.LandedState.IN_AIR, loiter, False)),
            (landed(0, 9), 1, (False, px4.LandedState.UNDEFINED, loiter, False)),  # no such state
        ]
        for msg, compid, state in steps:
            send(msg, compid)
            await until(
                lambda state=state: all(
                    (v.prearm_ok, v.landed_state, v.custom_mode, v.armed) == state
                    for v in (fast, slow)
                ),
                5.0,
                f"{msg.get_type()} taken both ways",
            )
        assert fast.prearm_ok is False and link.malformed == len(steps) + 1
    lines = (tmp_path / "events.log").read_text().splitlines()
    notes = {
        k: [line.split(f"vehicle {k}: ")[1] for line in lines if f"vehicle {k}: " in line]
        for k in (1, 2)
    }
    assert notes[1] == notes[2]
    assert [n for n in notes[1] if "pre-arm" in n] == ["pre-arm checks pass", "pre-arm checks fail"]
    assert [n for n in notes[1] if "armed" in n] == [
        "connected: AUTO.LOITER, disarmed",
        "OFFBOARD, armed, ACTIVE",
        "AUTO.LOITER, disarmed, STANDBY",
    ]


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_a_compiled_heartbeat_admits_the_messages_behind_it(tmp_path: Path) -> None:
    """A HEARTBEAT (decoded compiled) and a STATUSTEXT behind it in one datagram, for pymavlink:
    the heartbeat is taken first (a burst's hot messages go before its frames for pymavlink),
    so a vehicle's first one pins it for the text (not dropped as before its heartbeat), and a
    lost vehicle's, from a new address, moves it there before the text is admitted (not dropped
    as a spoofer's). Handed on after the burst's frames for pymavlink, the heartbeat came after
    the text in both cases."""
    from gcs.fleet import BEFORE_HEARTBEAT

    def text(words: bytes) -> bytes:
        return raw_packet(mavlink.MAVLink_statustext_message(6, words), 1)

    async with tetrahedron_station(tmp_path, 2) as (station, port, socks):
        vehicle = station.fleet.by_sysid[1]
        socks[0].sendto(raw_packet(heartbeat(), 1) + text(b"first"), ("127.0.0.1", port))
        await until(lambda: vehicle.statustexts, 5.0, "the text behind the first heartbeat")
        vehicle.lost = True
        socks[1].sendto(raw_packet(heartbeat(), 1) + text(b"moved"), ("127.0.0.1", port))
        await until(lambda: len(vehicle.statustexts) == 2, 5.0, "the text behind the move")
        assert [t for _, _, t in vehicle.statustexts] == ["first", "moved"]
        assert station.routes[1][1] == socks[1].getsockname()
        assert station.fleet.dropped_by_kind(BEFORE_HEARTBEAT) == 0
        assert station.fleet.dropped_by_kind(SPOOFED) == 0


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_setpoints_follow_a_vehicle_that_moved(tmp_path: Path) -> None:
    """The station works out where a tick's setpoints go once and keeps it while nothing
    changes; a lost vehicle heard again from a new address gets the same rows there at once."""
    from gcs import setpoints

    seen = [0, 0]

    def setpoints_at(k: int) -> int:
        """How many setpoints peer ``k`` has had so far."""
        socks[k].setblocking(False)
        with contextlib.suppress(BlockingIOError):
            while data := socks[k].recv(65535):
                for msg in mavlink.MAVLink(None).parse_buffer(data) or []:
                    seen[k] += msg.get_msgId() == setpoints.SET_POSITION_TARGET_LOCAL_NED
        return seen[k]

    async with tetrahedron_station(tmp_path, 2) as (station, port, socks):
        vehicle = station.fleet.by_sysid[1]
        batch = setpoints.hold("acceleration", [1], 0, 0.5)
        socks[0].sendto(raw_packet(heartbeat(), 1), ("127.0.0.1", port))
        await until(lambda: 1 in station.routes, 5.0, "the first heartbeat")
        station._send_batch(batch)
        station._send_batch(batch)
        await until(lambda: setpoints_at(0) == 2, 5.0, "two setpoints at the first port")
        vehicle.lost = True
        socks[1].sendto(raw_packet(heartbeat(), 1), ("127.0.0.1", port))
        await until(lambda: station.routes[1][1] == socks[1].getsockname(), 5.0, "the move")
        station._send_batch(batch)
        await until(lambda: setpoints_at(1) == 1, 5.0, "the setpoint at the new port")
        assert setpoints_at(0) == 2


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_states_follow_a_vehicle_that_moved_and_its_old_port_is_a_spoofer(
    tmp_path: Path,
) -> None:
    """A vehicle's states from its port are taken (a burst from one address: the station's
    table of pinned slots); lost and heard again from a new port, its states are taken there,
    and what still comes from the old port is dropped as a spoofer's, not taken from the table
    kept from before the move."""

    def position(x: float) -> bytes:
        return raw_packet(mavlink.MAVLink_local_position_ned_message(0, x, 0, -1, 0, 0, 0), 1)

    async with tetrahedron_station(tmp_path, 2) as (station, port, socks):
        vehicle = station.fleet.by_sysid[1]
        socks[0].sendto(raw_packet(heartbeat(), 1), ("127.0.0.1", port))
        await until(lambda: 1 in station.routes, 5.0, "the first heartbeat")
        for x in (1.0, 1.1):  # the first admits, the second comes through the table
            socks[0].sendto(position(x), ("127.0.0.1", port))
            await until(lambda x=x: vehicle.position_ned[0] == np.float32(x), 5.0, f"x = {x}")
        assert station._pinned_tables.keys() == {(station.links[0], socks[0].getsockname())}
        vehicle.lost = True
        socks[1].sendto(raw_packet(heartbeat(), 1), ("127.0.0.1", port))
        await until(lambda: station.routes[1][1] == socks[1].getsockname(), 5.0, "the move")
        socks[0].sendto(position(3.0), ("127.0.0.1", port))
        await until(lambda: station.fleet.dropped_by_kind(SPOOFED) == 1, 5.0, "the old port's")
        socks[1].sendto(position(2.0), ("127.0.0.1", port))
        await until(lambda: vehicle.position_ned[0] == 2.0, 5.0, "the state from the new port")
        socks[0].sendto(position(3.0), ("127.0.0.1", port))
        await until(lambda: station.fleet.dropped_by_kind(SPOOFED) == 2, 5.0, "the old port's")
        assert vehicle.position_ned[0] == 2.0


def test_a_heartbeat_beside_a_bad_frame_admits_the_states_behind_it() -> None:
    """A HEARTBEAT in a datagram with a corrupt frame (pymavlink's, whole) and a clean state
    behind it in the same burst (decoded compiled): the heartbeat is taken first, so a first one
    pins its vehicle for the state (not dropped as before its heartbeat) and a lost vehicle's
    from a new address moves it there (the state not dropped as a spoofer's). Handed on first,
    the clean state came before the heartbeat in both cases."""
    from gcs.core.mission import load_mission
    from gcs.fleet import BEFORE_HEARTBEAT
    from gcs.mavlink.burst import Burst
    from gcs.station import Options, Station

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "tetrahedron.toml")
    station = Station(mission, Options(live=False))
    url = parse_url("udpin://127.0.0.1:14550")  # never opened: bursts fed directly
    link = Link(url, station._on_message, wanted=station.wanted, on_states=station._on_states)
    station.links.append(link)
    corrupt = bytearray(raw_packet(highres_imu(), 1))
    corrupt[-1] ^= 0xFF
    vehicle = station.fleet.by_sysid[1]
    for x, addr in ((1.0, ("127.0.0.1", 20001)), (1.5, ("127.0.0.1", 20002))):
        lpn = mavlink.MAVLink_local_position_ned_message(100, x, 2.0, -3.0, 0.0, 0.0, 0.0)
        odd = raw_packet(heartbeat(), 1) + bytes(corrupt)
        link.received_datagrams(Burst.of([(odd, addr), (raw_packet(lpn, 1), addr)]))
        assert station.routes[1][1] == addr
        assert vehicle.position_ned.tolist() == [x, 2.0, -3.0]
        vehicle.lost = True
    assert station.fleet.dropped_by_kind(BEFORE_HEARTBEAT) == 0
    assert station.fleet.dropped_by_kind(SPOOFED) == 0
    assert link.malformed == 2


def kinds(codec: PeerCodec, packet: bytes) -> tuple[list[str], list[str]]:
    """(message types, rejection reasons) of one datagram through ``codec``."""
    msgs, errors = codec.decode(packet)
    return [m.get_type() for m in msgs], errors


def with_message_id(packet: bytes, msgid: int) -> bytes:
    """``packet`` (MAVLink 2) relabelled as message ``msgid``; its CRC and signature are left."""
    data = bytearray(packet)
    data[7:10] = msgid.to_bytes(3, "little")
    return bytes(data)


def signed_timestamp(packet: bytes) -> int:
    """The 48-bit timestamp of a signed MAVLink 2 packet (the 6 bytes before the signature)."""
    return int.from_bytes(packet[-12:-6], "little")


@pytest.mark.parametrize("stream", [False, True], ids=["datagrams", "stream"])
def test_a_forged_future_timestamp_does_not_lock_out_the_genuine_peer(stream: bool) -> None:
    """A packet with vehicle 1's ids and link id, another key and a timestamp ten minutes ahead
    (what an injector behind a router or on the same radio can send): rejected, and the genuine
    vehicle's next packets are still taken, since the signature is compared first."""
    gcs = PeerCodec(255, 190, KEY, stream=stream)
    vehicle = PeerCodec(1, 1, KEY)
    forger = PeerCodec(1, 1, WRONG)
    forger.mav.signing.timestamp = signing_timestamp() + TEN_MINUTES
    assert kinds(gcs, vehicle.encode(heartbeat())) == (["HEARTBEAT"], [])
    forged = forger.encode(heartbeat())
    assert kinds(gcs, forged) == ([], [BAD_SIGNATURE])
    for _ in range(3):
        msgs, errors = gcs.decode(vehicle.encode(heartbeat()))
        assert errors == [] and [m.get_type() for m in msgs] == ["HEARTBEAT"], errors
        assert msgs[0].get_signed()
    # Nor did the forged timestamp reach what the GCS signs with.
    assert gcs.mav.signing.timestamp < signed_timestamp(forged)
    # Replay protection still holds for genuine packets: the same packet twice is refused.
    packet = vehicle.encode(heartbeat())
    assert kinds(gcs, packet) == (["HEARTBEAT"], [])
    assert kinds(gcs, packet) == ([], [BAD_SIGNATURE])


def test_with_a_key_unknown_message_ids_are_rejected_and_the_allowlist_is_opt_in() -> None:
    """pymavlink hands over ids it has no definition for without checking their signature; with
    a key they are refused whatever they carry. Only a codec given ``accept_unsigned`` (the
    emulator's PX4 allowlist) takes those ids unsigned."""
    gcs = PeerCodec(255, 190, KEY)
    command = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    reason = f"{UNKNOWN_MESSAGE} 60000 (its signature cannot be checked)"
    for key in (None, KEY, WRONG):
        unknown = with_message_id(PeerCodec(1, 1, key).encode(command), 60000)
        assert kinds(gcs, unknown) == ([], [reason]), key
    assert signing_rejection(reason) == UNKNOWN_MESSAGE
    assert signing_rejection(BAD_SIGNATURE) == BAD_SIGNATURE
    assert signing_rejection("invalid MAVLink CRC in msgID 0 0x1234 should be 0x4321") is None
    # Without a key nothing is checked: the unknown message is handed over as before.
    unsigned_unknown = with_message_id(PeerCodec(1, 1).encode(command), 60000)
    assert kinds(PeerCodec(255, 190), unsigned_unknown) == (["UNKNOWN_60000"], [])

    radio = mavlink.MAVLink_radio_status_message(200, 190, 90, 80, 30, 0, 0)
    unsigned = PeerCodec(1, 1)
    allowing = PeerCodec(
        1, 1, KEY, accept_unsigned=frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
    )
    assert kinds(allowing, unsigned.encode(radio)) == (["RADIO_STATUS"], [])
    assert kinds(allowing, unsigned.encode(heartbeat())) == ([], [BAD_SIGNATURE])
    assert kinds(gcs, unsigned.encode(radio)) == ([], [BAD_SIGNATURE])


def test_signed_packets_keep_their_timestamp_on_the_wall_clock() -> None:
    """pymavlink adds one 10 us tick per packet sent; after an hour's flight that leaves the
    timestamp most of an hour behind, and a PX4 that restarted (its own timestamp on the wall
    clock) takes a new stream more than a minute behind for a replay. The codec never falls
    behind the wall clock."""
    codec = PeerCodec(255, 190, KEY)
    codec.mav.signing.timestamp = signing_timestamp() - 3600 * 100_000  # an hour of ticks behind
    before = signing_timestamp()
    packets = [codec.encode(heartbeat()) for _ in range(3)]
    stamps = [signed_timestamp(p) for p in packets]
    assert before <= stamps[0] < stamps[1] < stamps[2] <= signing_timestamp() + 2, stamps
    restarted = mavlink.MAVLink(None)  # a vehicle that has never heard this GCS: a new stream
    restarted.signing.secret_key = KEY
    restarted.signing.timestamp = signing_timestamp()
    got = [m.get_type() for p in packets for m in restarted.parse_buffer(p) or []]
    assert got == ["HEARTBEAT"] * 3
    # Ahead of the wall clock (raised by a genuine peer's timestamps) it keeps counting up.
    codec.mav.signing.timestamp = signing_timestamp() + TEN_MINUTES
    ahead = signed_timestamp(codec.encode(heartbeat()))
    assert ahead > signing_timestamp() + TEN_MINUTES - 100 * 100_000


def test_rejection_log_logs_the_first_at_once_then_one_summary_per_period() -> None:
    now = 100.0
    rejections = RejectionLog(5.0, clock=lambda: now)
    vehicle, other = ("127.0.0.1", 14580), ("127.0.0.1", 14581)
    assert rejections.note(vehicle, [BAD_SIGNATURE]) == ([BAD_SIGNATURE], None)
    for i in range(1, 50):  # 4.9 s of a flood: counted, nothing to log
        now = 100.0 + i * 0.1
        assert rejections.note(vehicle, [BAD_SIGNATURE]) == ([], None)
    # Another peer, and another reason from the same peer: each first one at once.
    assert rejections.note(other, [BAD_SIGNATURE]) == ([BAD_SIGNATURE], None)
    assert rejections.note(vehicle, [UNKNOWN_MESSAGE, BAD_SIGNATURE]) == ([UNKNOWN_MESSAGE], None)
    now = 105.0
    new, summary = rejections.note(vehicle, [BAD_SIGNATURE, UNKNOWN_MESSAGE])
    assert new == [] and summary is not None
    assert summary.count == 52 and summary.reasons == {BAD_SIGNATURE: 51, UNKNOWN_MESSAGE: 1}
    assert str(summary) == (
        "52 more rejected in the last 5 s (Invalid signature x51, unknown message id x1)"
    )
    # At most one summary per period: the next is due 5 s after this one.
    now = 109.9
    assert rejections.note(vehicle, [BAD_SIGNATURE]) == ([], None)
    now = 110.0
    new, summary = rejections.note(vehicle, [BAD_SIGNATURE])
    assert new == [] and summary is not None and str(summary).startswith("2 more rejected")
    # Closing: what is still held comes out, once.
    now = 111.5
    rejections.note(vehicle, [BAD_SIGNATURE])
    (flushed,) = rejections.flush()
    assert flushed[0] == vehicle and str(flushed[1]).startswith("1 more rejected in the last 1.5 s")
    assert rejections.flush() == []


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_wrong_key_flood_logs_once_then_summaries_and_counts_everything(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A vehicle signing with another key than the GCS's: thousands of datagrams a minute, one
    warning line for the first and one summary every 5 s (injected clock), every one counted.
    Each batch ends with a genuine packet from the same socket, so awaiting it means the batch
    was read (loopback UDP from one socket to one socket keeps its order)."""
    port = free_port()
    inbox = Inbox()
    now = 0.0
    gcs = await Link(parse_url(f"udpin://127.0.0.1:{port}"), inbox, signing_key=KEY).open()
    gcs.rejections = RejectionLog(clock=lambda: now)
    genuine = PeerCodec(1, 1, KEY)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    peer = f"127.0.0.1:{sock.getsockname()[1]}"
    url = f"udpin://127.0.0.1:{port}"

    async def batch(wrong: int, received: int) -> list[str]:
        for _ in range(wrong):
            sock.sendto(raw_packet(heartbeat(), key=WRONG), ("127.0.0.1", port))
        sock.sendto(genuine.encode(heartbeat()), ("127.0.0.1", port))
        await inbox.wait_for(received)
        return [r.getMessage() for r in caplog.records if r.name == "gcs.mavlink.link"]

    try:
        with caplog.at_level(logging.WARNING, logger="gcs.mavlink.link"):
            (first,) = await batch(50, 1)
            assert first.startswith(f"{url}: rejected by signing from {peer} (")
            assert (
                f": {BAD_SIGNATURE}; further rejections from it are summarised every 5 s" in first
            )
            now = 5.0
            warnings = await batch(1, 2)
            assert warnings[1:] == [
                f"{url}: {peer}: 50 more rejected in the last 5 s (Invalid signature x50)"
            ]
            assert len(await batch(2, 3)) == 2  # within the period: held
            gcs.close()
        warnings = [r.getMessage() for r in caplog.records if r.name == "gcs.mavlink.link"]
        assert warnings[2:] == [
            f"{url}: {peer}: 2 more rejected in the last 0 s (Invalid signature x2)"
        ]
        assert gcs.malformed == 53 and gcs.received == 3
    finally:
        sock.close()
        gcs.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_gcs_without_a_key_hints_once_per_peer_that_signs(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """pymavlink without a key takes signed packets unchecked, so the link hears a signing
    vehicle, which then ignores the unsigned commands: one hint per peer says why."""
    port = free_port()
    inbox = Inbox()
    gcs = await Link(parse_url(f"udpin://127.0.0.1:{port}"), inbox).open()
    signing, plain = PeerCodec(1, 1, KEY), PeerCodec(2, 1)
    signer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    unsigned = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    signer.bind(("127.0.0.1", 0))
    unsigned.bind(("127.0.0.1", 0))
    try:
        with caplog.at_level(logging.WARNING, logger="gcs.mavlink.link"):
            for _ in range(3):
                signer.sendto(signing.encode(heartbeat()), ("127.0.0.1", port))
                unsigned.sendto(plain.encode(heartbeat()), ("127.0.0.1", port))
            await inbox.wait_for(6)
        assert sorted(m.get_srcSystem() for m, _ in inbox.messages) == [1, 1, 1, 2, 2, 2]
        assert [r.getMessage() for r in caplog.records if r.name == "gcs.mavlink.link"] == [
            f"udpin://127.0.0.1:{port}: 127.0.0.1:{signer.getsockname()[1]} signs its packets "
            "(MAVLink 2 signing); if commands go unanswered, pass --signing-key"
        ]
        assert gcs.malformed == 0
    finally:
        signer.close()
        unsigned.close()
        gcs.close()


def test_a_flood_from_many_ports_keeps_a_bounded_set_of_peers() -> None:
    """Issue 10: bounded memory per peer. Garbage and heartbeats from thousands of source ports
    keep at most MAX_PEERS codecs and rejection records; the newest peer is always kept."""
    inbox = Inbox()
    gcs = Link(parse_url("udpin://127.0.0.1:14550"), inbox)  # never opened: bytes fed directly
    good = raw_packet(heartbeat())
    for port in range(5000):
        gcs.received_bytes(good if port % 2 else b"garbage", ("127.0.0.1", 20000 + port))
    assert len(gcs.peers) == link_module.MAX_PEERS
    assert ("127.0.0.1", 24999) in gcs.peers and len(inbox.messages) == 2500
    assert len(gcs.rejections._peers) <= link_module.MAX_PEERS


def highres_imu() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_highres_imu_message(7, *([0.5] * 13), 0x1FFF)


# The hot messages' columns (gcs.mavlink.fastcodec's docstring); None: NaN (no time).
HOT_FIELDS = {
    "LOCAL_POSITION_NED": ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"),
    "ATTITUDE": ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "HEARTBEAT": (
        None,
        *("custom_mode", "type", "autopilot", "base_mode", "system_status", "mavlink_version"),
    ),
}


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_fast_link_hands_on_what_pymavlink_would_and_drops_the_rest_unparsed(
    tmp_path: Path,
) -> None:
    """With a wanted set and on_states (gcs.mavlink.fastcodec): the hot messages (states,
    heartbeats) go to on_states with pymavlink's values, bit for bit, in order; other wanted
    messages as pymavlink objects, in order; unwanted ones counted and kept in the tlog; a
    datagram with anything odd in it takes the pymavlink path whole and is reported as before.
    (A burst's hot messages are handed on before its other messages, so each type is in order;
    the types are not interleaved in arrival order.)"""
    port = free_port()
    got: list[tuple[str, int, int, list[float]]] = []
    arrived = asyncio.Event()

    def on_message(link: Link, msg: mavlink.MAVLink_message, addr: tuple[str, int]) -> None:
        got.append((msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), []))
        arrived.set()

    def on_states(link: Link, hot: HotStates, addrs: list[tuple[str, int]]) -> None:
        assert len(addrs) == len(hot.ids) and set(addrs) == {sock.getsockname()}
        for (_, msgid, sysid, compid), values in zip(
            hot.ids.tolist(), hot.values.tolist(), strict=True
        ):
            got.append((mavlink.mavlink_map[msgid].msgname, sysid, compid, values))
        arrived.set()

    ids = ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE")
    wanted = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in ids)
    tlog = Tlog(tmp_path / "t.tlog")
    url = parse_url(f"udpin://127.0.0.1:{port}")
    gcs = await Link(url, on_message, tlog=tlog, wanted=wanted, on_states=on_states).open()
    lpn = mavlink.MAVLink_local_position_ned_message(1234, 1.5, -2.25, -3.1, 0.1, 0.0, -0.7)
    att = mavlink.MAVLink_attitude_message(1250, 0.01, -0.02, 3.1, 0.0, 0.0, 0.0)  # trimmed zeros
    packets = [raw_packet(m, sysid=3) for m in (lpn, heartbeat(), highres_imu(), att)]
    bundle = b"".join(packets[:3])  # several frames in one datagram, as PX4 may send them
    corrupt = bytearray(packets[0])
    corrupt[-1] ^= 0xFF
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    try:
        for data in (*packets, bundle, bytes(corrupt) + packets[3]):
            sock.sendto(data, ("127.0.0.1", port))
        async with asyncio.timeout(5):
            while len(got) < 6:
                arrived.clear()
                await arrived.wait()
        reference = PeerCodec(255, 190)
        expected = [m for data in (*packets, bundle, packets[3]) for m in reference.decode(data)[0]]
        expected = [m for m in expected if m.get_type() in ids]
        # Each type in order: the hot ones (decoded compiled, each burst's handed on ahead of
        # its frames for pymavlink), and the state beside the corrupt frame (pymavlink), the
        # last.
        hot = [g for g in got if g[3]]
        assert [g[0] for g in got if not g[3]] == [expected[-1].get_type()]
        pairs = [(g, expected[-1]) for g in got if not g[3]]
        for kind in ids:
            of_kind = [m for m in expected[:-1] if m.get_type() == kind]
            assert [g[0] for g in hot if g[0] == kind] == [kind] * len(of_kind)
            pairs += zip([g for g in hot if g[0] == kind], of_kind, strict=True)
        assert len(pairs) == len(got) == len(expected)
        for (kind, sysid, compid, values), msg in pairs:
            assert kind == msg.get_type()
            assert (sysid, compid) == (msg.get_srcSystem(), msg.get_srcComponent())
            if values:  # else a state in a datagram with a bad frame: on_message, from pymavlink
                fields = [math.nan if f is None else getattr(msg, f) for f in HOT_FIELDS[kind]]
                # exact: float32 fields as pymavlink gives them
                np.testing.assert_array_equal(values[:7], fields)
        assert sum(1 for g in got if g[3]) == 5  # all but the one beside the corrupt frame
        assert gcs.ignored == 2 and gcs.malformed == 1
        assert gcs.received == len(got) + gcs.ignored
    finally:
        sock.close()
        gcs.close()
        tlog.close()
    kinds = [m.get_type() for m in tlog_messages(tmp_path / "t.tlog")]
    assert kinds.count("HIGHRES_IMU") == 2 and len(kinds) == gcs.received


def test_ctrl_c_sends_the_landing_commands_at_once() -> None:
    """Ctrl-C in flight: every vehicle's NAV_LAND leaves with the interrupt (as far as the
    tick's command budget goes: here it has room for all), not with whatever comes next (a
    burst from that vehicle, the next tick: a period later on a link read on arrival)."""
    from gcs.core.mission import load_mission
    from gcs.sequence import Phase
    from gcs.station import Options, Station

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "tetrahedron.toml")
    station = Station(mission, Options(urls=[], live=False))
    station.sequence.phase = Phase.FORMATION
    for vehicle in station.fleet.vehicles:
        vehicle.commanded = True
    assert station.fleet.command_budget is not None
    station.fleet.command_budget.refill()  # as at the start of a tick
    sent: dict[int, list[int]] = {}

    def flush_vehicle(vehicle: Vehicle) -> None:  # what the station sends it, by command
        out, _ = vehicle.drain()
        sent.setdefault(vehicle.sysid, []).extend(getattr(m, "command", -1) for m in out)

    station._flush_vehicle = flush_vehicle  # type: ignore[method-assign]
    station._interrupt()
    assert station.sequence.phase == Phase.LAND
    assert all(mavlink.MAV_CMD_NAV_LAND in sent.get(v.sysid, []) for v in station.fleet.vehicles)


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_a_ctrl_c_queued_as_the_flight_ends_is_dropped(tmp_path: Path) -> None:
    """A SIGINT that asyncio had queued when the flight ended (here by an exception) reaches
    the handler after ``run`` closed its logs: it does nothing, where it wrote to a closed
    events log inside a loop callback."""
    from gcs.core.mission import load_mission
    from gcs.station import EVENTS_LOG, Options, Station

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "tetrahedron.toml")
    url = f"udpin://127.0.0.1:{free_udp_ports(1)}"
    station = Station(mission, Options(urls=[url], live=False, log_dir=tmp_path))

    async def fails() -> None:
        raise RuntimeError("an airborne step failed")

    station._schedule = fails  # type: ignore[method-assign]
    with pytest.raises(RuntimeError, match="airborne step"):
        await station.run()
    logged = (tmp_path / EVENTS_LOG).read_text()
    station._interrupt()  # as the queued callback would run it
    assert (tmp_path / EVENTS_LOG).read_text() == logged
    assert not station.sequence.aborted
