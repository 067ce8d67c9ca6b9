"""The datagram edge over real UDP on 127.0.0.1: codec, tlog tap, malformed input, signing."""

from __future__ import annotations

import asyncio
import json
import logging
import socket
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from udp_ports import free_udp_ports

from gcs import px4
from gcs.link import (
    Endpoint,
    Link,
    LinkError,
    Tlog,
    load_signing_key,
    parse_url,
    signing_timestamp,
)
from gcs.vehicle import Vehicle

KEY = bytes(range(32))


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


def heartbeat() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(2, 12, 0x1D, px4.Px4Mode.AUTO_LOITER, 3, 3)


def raw_packet(msg: mavlink.MAVLink_message, sysid: int = 1, key: bytes | None = None) -> bytes:
    mav = mavlink.MAVLink(None, sysid, 1)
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
        ("udp://127.0.0.1:1", r"or serial:///dev/DEVICE\[:BAUD\]$"),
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
        ("serial://COM3:57600", "expected serial:///dev/DEVICE"),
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
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    kinds = []
    while (m := log.recv_match()) is not None:
        kinds.append((m.get_srcSystem(), m.get_type()))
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
        with caplog.at_level(logging.WARNING, logger="gcs.link"):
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
    from gcs.mission import load_mission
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
