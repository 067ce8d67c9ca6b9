"""Stream links over real sockets and a real pty: ``tcpout://``, ``tcpin://``, ``serial://``.

The far side is always real MAVLink 2 bytes from pymavlink (a PX4-like HEARTBEAT, what the GCS
sends decoded back): an asyncio TCP server or client in the test, or the master side of
``os.openpty()`` whose slave the GCS opens as its serial port. Every wait is a condition with a
timeout. The last test flies the bundled emulator through MAVProxy over TCP.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import sys
import termios
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio
import serial
from e2e_harness import MISSIONS, flight_budget, mission_of, station_for
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from test_gcs_link import KEY, Inbox, heartbeat, raw_packet
from udp_ports import free_tcp_port
from waiting import until

from gcs.mavlink import carriers
from gcs.mavlink.codec import Tlog
from gcs.mavlink.link import Link
from gcs.mavlink.urls import LinkError, parse_url


def command_long() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


class Decoder:
    """What the GCS sent, decoded by pymavlink on the far side (a stream: bytes may split)."""

    def __init__(self, key: bytes | None = None) -> None:
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
        self.messages: list[mavlink.MAVLink_message] = []
        self.bad = 0

    def feed(self, data: bytes) -> None:
        for msg in self.mav.parse_buffer(data) or []:
            if isinstance(msg, mavlink.MAVLink_bad_data):
                self.bad += 1
            else:
                self.messages.append(msg)

    def of_type(self, kind: str) -> list[mavlink.MAVLink_message]:
        return [m for m in self.messages if m.get_type() == kind]


class Peer:
    """One TCP connection of the test's side: write raw bytes, decode what arrives."""

    def __init__(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, key: bytes | None
    ) -> None:
        self.reader, self.writer = reader, writer
        self.decoder = Decoder(key)
        self.eof = asyncio.Event()
        self._task = asyncio.get_running_loop().create_task(self._read())

    async def _read(self) -> None:
        while data := await self.reader.read(4096):
            self.decoder.feed(data)
        self.eof.set()

    async def write(self, data: bytes) -> None:
        self.writer.write(data)
        await self.writer.drain()

    async def close(self) -> None:
        self.writer.close()
        with contextlib.suppress(ConnectionError):
            await self.writer.wait_closed()
        self._task.cancel()


class Server:
    """An asyncio TCP server on 127.0.0.1 standing in for a vehicle or a radio bridge."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        self.port, self.key = port, key
        self.peers: list[Peer] = []
        self.server: asyncio.Server | None = None

    async def start(self) -> Server:
        async def accept(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            self.peers.append(Peer(reader, writer, self.key))

        self.server = await asyncio.start_server(accept, "127.0.0.1", self.port)
        return self

    async def stop(self) -> None:
        if self.server is not None:
            self.server.close()
        for peer in self.peers:
            await peer.close()


@pytest_asyncio.fixture
async def servers() -> AsyncIterator[Callable[..., Any]]:
    started: list[Server] = []

    async def start(port: int, key: bytes | None = None) -> Server:
        server = await Server(port, key).start()
        started.append(server)
        return server

    yield start
    for server in started:
        await server.stop()


@pytest_asyncio.fixture
async def links() -> AsyncIterator[Callable[..., Any]]:
    """Open GCS links, each closed at the end of the test."""
    opened: list[Link] = []

    async def open_link(url: str, on_message: Inbox, **kwargs: Any) -> Link:
        link = Link(parse_url(url), on_message, **kwargs)
        opened.append(link)
        return await link.open()

    yield open_link
    for link in opened:
        link.close()


def warnings_of(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "gcs.mavlink.link"]


# ---------------------------------------------------------------------------------- tcpout
@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_tcpout_both_ways_split_packets_garbage_and_tlog(
    servers: Callable[..., Any],
    links: Callable[..., Any],
    caplog: pytest.LogCaptureFixture,
    tmp_path: Path,
) -> None:
    port = free_tcp_port()
    server = await servers(port)
    inbox = Inbox()
    tlog = Tlog(tmp_path / "t.tlog")
    with caplog.at_level(logging.WARNING, logger="gcs.mavlink.link"):
        link = await links(f"tcpout://127.0.0.1:{port}", inbox, tlog=tlog)
        await until(lambda: server.peers, 5, "the GCS to connect")
        px4 = server.peers[0]
        assert link.point_to_point and link.default_peer == ("127.0.0.1", port)

        for _ in range(3):
            await px4.write(raw_packet(heartbeat()))
        await inbox.wait_for(3)
        assert all(
            m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m, _ in inbox.messages
        )

        # One packet in three writes: the codec keeps each piece until the packet is whole.
        packet = raw_packet(heartbeat())
        codec = link.peers[("127.0.0.1", port)]
        for cut in (3, 12):
            await px4.write(packet[codec.pending : cut])
            await until(lambda c=cut: codec.pending == c, 5, f"the GCS to read {cut} bytes")
        await px4.write(packet[12:])
        await inbox.wait_for(4)

        # Garbage, a bad CRC, garbage glued to a good packet: dropped and counted, link alive.
        corrupt = bytearray(packet)
        corrupt[-1] ^= 0xFF
        for k, data in enumerate((b"hello, not mavlink", bytes(corrupt), b"\x00\x01junk" + packet)):
            await px4.write(data)
            await until(lambda k=k: link.malformed == k + 1, 5, f"rejected chunk {k + 1}")
        await inbox.wait_for(5)
        assert link.malformed == 3 and link.received == 5

    assert link.send(command_long())
    await until(lambda: px4.decoder.of_type("COMMAND_LONG"), 5, "the command at the server")
    cmd = px4.decoder.of_type("COMMAND_LONG")[0]
    assert cmd.command == 400 and (cmd.get_srcSystem(), cmd.get_srcComponent()) == (255, 190)
    assert link.sent == 1 and px4.decoder.bad == 0
    # Logged: the first of each kind (a bad prefix, a bad CRC); the second bad prefix waits for
    # the peer's next summary.
    warnings = warnings_of(caplog)
    assert len(warnings) == 2 and all(f"127.0.0.1:{port}" in w for w in warnings), warnings
    assert any("CRC" in w for w in warnings)
    # The tlog holds whole packets, however the stream cut them: what mavlogdump reads.
    tlog.close()
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    kinds = []
    while (m := log.recv_match()) is not None:
        kinds.append(m.get_type())
    assert kinds == ["HEARTBEAT"] * 5 + ["COMMAND_LONG"]


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_tcpout_signed_drops_unsigned_and_signs_its_own(
    servers: Callable[..., Any], links: Callable[..., Any]
) -> None:
    port = free_tcp_port()
    server = await servers(port, KEY)
    inbox = Inbox()
    link = await links(f"tcp://127.0.0.1:{port}", inbox, signing_key=KEY)  # MAVSDK's legacy form
    assert link.endpoint.scheme == "tcpout"
    await until(lambda: server.peers, 5, "the GCS to connect")
    px4 = server.peers[0]
    # An unsigned injection and one signed with the wrong key, in one write with the real one.
    await px4.write(
        raw_packet(heartbeat())
        + raw_packet(command_long(), key=bytes(32))
        + raw_packet(heartbeat(), key=KEY)
    )
    await inbox.wait_for(1)
    assert len(inbox.messages) == 1 and link.malformed == 2
    assert link.send(heartbeat())
    await until(lambda: px4.decoder.messages, 5, "the GCS heartbeat")
    assert px4.decoder.bad == 0  # the server's decoder holds the key: the signature checked
    assert px4.decoder.messages[0].get_signed()


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_tcpout_reports_a_refusal_and_reconnects_when_the_server_returns(
    servers: Callable[..., Any], links: Callable[..., Any], caplog: pytest.LogCaptureFixture
) -> None:
    port = free_tcp_port()
    url = f"tcpout://127.0.0.1:{port}"
    inbox = Inbox()
    with caplog.at_level(logging.WARNING, logger="gcs.mavlink.link"):
        # Nobody listens yet: open() still succeeds, reports once and keeps trying.
        link = await links(url, inbox)
        assert link.default_peer is None and not link.send(heartbeat())
        assert warnings_of(caplog) == [f"connection {url}: Connection refused; reconnecting"]

        server = await servers(port)
        await until(lambda: server.peers, 10, "the GCS to reconnect")
        await server.peers[0].write(raw_packet(heartbeat()))
        await inbox.wait_for(1)

        # The server goes away for good; the link notices, then finds it again once it is back.
        await server.stop()
        await until(lambda: link.default_peer is None, 5, "the link to notice the loss")
        assert not link.send(heartbeat())
        assert f"connection {url}: closed by the peer; reconnecting" in warnings_of(caplog)
        again = await servers(port)
        await until(lambda: again.peers, 10, "the GCS to reconnect again")
        await again.peers[0].write(raw_packet(heartbeat()))
        await inbox.wait_for(2)
        assert link.send(command_long())
        await until(lambda: again.peers[0].decoder.messages, 5, "a command after reconnecting")
    connected = [w for w in warnings_of(caplog) if f"connected to 127.0.0.1:{port}" in w]
    assert len(connected) == 2 and "again after" in connected[1], warnings_of(caplog)


# ---------------------------------------------------------------------------------- tcpin
async def connect(port: int, key: bytes | None = None) -> Peer:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    return Peer(reader, writer, key)


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_tcpin_keeps_one_peer_and_takes_the_next_when_it_goes(
    links: Callable[..., Any], caplog: pytest.LogCaptureFixture
) -> None:
    port = free_tcp_port()
    inbox = Inbox()
    link = await links(f"tcpin://127.0.0.1:{port}", inbox)
    assert link.default_peer is None and not link.send(heartbeat())

    bridge = await connect(port)
    await until(lambda: link.default_peer is not None, 5, "the GCS to accept")
    await bridge.write(raw_packet(heartbeat()))
    await inbox.wait_for(1)
    assert link.send(command_long())
    await until(lambda: bridge.decoder.of_type("COMMAND_LONG"), 5, "the command at the bridge")

    # A second connection while the first one talks is refused (closed at once).
    with caplog.at_level(logging.WARNING, logger="gcs.mavlink.link"):
        intruder = await connect(port)
        await asyncio.wait_for(intruder.eof.wait(), 5)
    assert any("refused" in w for w in warnings_of(caplog))
    await bridge.write(raw_packet(heartbeat()))
    await inbox.wait_for(2)

    # The bridge hangs up; its successor is taken and both directions work.
    await bridge.close()
    await until(lambda: link.default_peer is None, 5, "the link to notice the hang-up")
    successor = await connect(port)
    await until(lambda: link.default_peer is not None, 5, "the GCS to accept the successor")
    await successor.write(raw_packet(heartbeat(), sysid=2))
    await inbox.wait_for(3)
    assert inbox.messages[-1][0].get_srcSystem() == 2
    assert link.send(heartbeat())
    await until(lambda: successor.decoder.messages, 5, "the heartbeat at the successor")

    # A peer that has fallen silent (a half-open connection after a radio drop) is replaced.
    link.carrier.silent_after_s = 0.0  # type: ignore[attr-defined]
    redialled = await connect(port)
    await asyncio.wait_for(successor.eof.wait(), 5)
    await redialled.write(raw_packet(heartbeat(), sysid=3))
    await inbox.wait_for(4)
    assert link.send(command_long())
    await until(lambda: redialled.decoder.messages, 5, "the command at the new peer")
    for peer in (intruder, successor, redialled):
        await peer.close()


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_tcpin_on_a_busy_port_is_a_link_error() -> None:
    port = free_tcp_port()
    taken = await asyncio.start_server(lambda r, w: None, "127.0.0.1", port)
    try:
        with pytest.raises(LinkError, match=rf"connection tcpin://127\.0\.0\.1:{port}: "):
            await Link(parse_url(f"tcpin://127.0.0.1:{port}"), Inbox()).open()
    finally:
        taken.close()


# ---------------------------------------------------------------------------------- serial
class Pty:
    """The far end of a pseudo-terminal: the GCS opens the slave's path as a serial port."""

    def __init__(self) -> None:
        self.master, slave = os.openpty()
        self.path = os.ttyname(slave)
        os.close(slave)  # the GCS opens it by path; the pty lives while the master is open
        os.set_blocking(self.master, False)
        self.decoder = Decoder()
        asyncio.get_running_loop().add_reader(self.master, self._readable)

    def _readable(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            self.decoder.feed(os.read(self.master, 65536))

    def pause_reading(self) -> None:
        asyncio.get_running_loop().remove_reader(self.master)

    def resume_reading(self) -> None:
        asyncio.get_running_loop().add_reader(self.master, self._readable)

    def write(self, data: bytes) -> None:
        os.write(self.master, data)  # a few bytes: the pty takes them at once

    def close(self) -> None:
        if self.master >= 0:
            asyncio.get_running_loop().remove_reader(self.master)
            os.close(self.master)
            self.master = -1


@pytest_asyncio.fixture
async def pty() -> AsyncIterator[Pty]:
    p = Pty()
    yield p
    p.close()


# Bytes a cooked terminal would eat or change (CR, LF, XON, XOFF, Ctrl-C, DEL) inside a packet.
TERMINAL_BYTES = 0x0D0A1113


@pytest.fixture(params=["watched", "polled"])
def watching(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Both ways a serial port is read: the event loop watching its descriptor (Linux), and
    polled every SERIAL_POLL_S where the loop cannot watch it (Windows, some macOS drivers)."""
    if request.param == "polled":
        monkeypatch.setattr(carriers, "_watch", lambda loop, fd, callback: False)
    return str(request.param)


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_serial_on_a_pty_both_ways_raw_and_split(
    pty: Pty, links: Callable[..., Any], watching: str
) -> None:
    inbox = Inbox()
    link = await links(f"serial://{pty.path}:57600", inbox)
    assert link.default_peer == (pty.path, 57600) and link.point_to_point
    attrs = termios.tcgetattr(pty.master)
    assert attrs[4] == attrs[5] == termios.B57600  # the slave's speed, read from the master side
    assert not attrs[3] & (termios.ICANON | termios.ECHO | termios.ISIG)

    tricky = mavlink.MAVLink_heartbeat_message(2, 12, 0x03, TERMINAL_BYTES, 0x7F, 3)
    pty.write(raw_packet(tricky))
    await inbox.wait_for(1)
    assert inbox.messages[0][0].custom_mode == TERMINAL_BYTES and inbox.messages[0][1] == (
        pty.path,
        57600,
    )

    packet = raw_packet(heartbeat())
    codec = link.peers[(pty.path, 57600)]
    pty.write(packet[:5])
    await until(lambda: codec.pending == 5, 5, "the GCS to read the first 5 bytes")
    pty.write(packet[5:] + b"noise" + packet[:2])
    await inbox.wait_for(2)
    pty.write(packet[2:])
    await inbox.wait_for(3)
    assert link.malformed == 1

    # The other way, with the same terminal-sensitive bytes (OPOST would turn LF into CR LF).
    assert link.send(tricky) and link.send(command_long())
    await until(lambda: len(pty.decoder.messages) == 2, 5, "the GCS's packets on the master")
    assert pty.decoder.messages[0].custom_mode == TERMINAL_BYTES and pty.decoder.bad == 0
    assert pty.decoder.messages[1].get_srcSystem() == 255


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_serial_that_cannot_keep_up_drops_new_packets_whole(
    pty: Pty, links: Callable[..., Any], caplog: pytest.LogCaptureFixture, watching: str
) -> None:
    """Nobody reads the radio: the port's buffer fills, the GCS's queue (a quarter second at
    the baud rate) fills, then new packets are dropped and counted; what was queued arrives in
    order and intact once the far side reads again."""
    link = await links(f"serial://{pty.path}:9600", Inbox())
    assert link.carrier.watched == (watching == "watched")
    pty.pause_reading()
    with caplog.at_level(logging.WARNING, logger="gcs.mavlink.link"):
        for _ in range(3000):
            link.send(heartbeat())
    assert link.dropped > 0 and link.sent + link.dropped == 3000
    assert any("carries less than the GCS sends" in w for w in warnings_of(caplog))
    pty.resume_reading()
    await until(lambda: len(pty.decoder.messages) == link.sent, 10, "every queued packet")
    seqs = [m.get_seq() for m in pty.decoder.messages]
    assert pty.decoder.bad == 0 and seqs == [k % 256 for k in range(link.sent)]


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_serial_device_that_goes_away_is_reported_not_fatal(
    pty: Pty, links: Callable[..., Any], caplog: pytest.LogCaptureFixture, watching: str
) -> None:
    inbox = Inbox()
    url = f"serial_flowcontrol://{pty.path}"  # no baud: 57600
    link = await links(url, inbox)
    assert link.endpoint.url == f"serial_flowcontrol://{pty.path}:57600"
    pty.write(raw_packet(heartbeat()))
    await inbox.wait_for(1)
    with caplog.at_level(logging.WARNING, logger="gcs.mavlink.link"):
        pty.close()  # the radio is unplugged
        await until(lambda: link.default_peer is None, 5, "the link to notice")
    assert not link.send(heartbeat())
    # Linux says "hung up" (EOF) for a pty, "Input/output error" for a USB adapter unplugged.
    (warning,) = warnings_of(caplog)
    assert warning.startswith(f"connection {link.endpoint.url}: ") and warning.endswith(
        "; reopening"
    )


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_serial_mistakes_are_link_errors(tmp_path: Path) -> None:
    missing = tmp_path / "ttyUSB9"
    with pytest.raises(LinkError, match=rf"serial://{missing}:57600: No such file or directory"):
        await Link(parse_url(f"serial://{missing}"), Inbox()).open()
    plain = tmp_path / "file"
    plain.write_bytes(b"")
    with pytest.raises(LinkError, match="not a serial port"):
        await Link(parse_url(f"serial://{plain}:115200"), Inbox()).open()


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_serial_without_a_descriptor_is_polled_through_pyserial(
    links: Callable[..., Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A port with no file descriptor (Windows' COM ports) is read and written through
    pyserial's own calls, polled: here pyserial's loop:// port, which hands back what is written
    to it, stands in for one."""
    ports: list[Any] = []

    def open_loopback(path: str, baud: int, rtscts: bool) -> Any:
        ports.append(serial.serial_for_url("loop://", baud, timeout=0))  # writes never block it
        return ports[-1]

    monkeypatch.setattr(carriers, "_open_serial", open_loopback)
    inbox = Inbox()
    link = await links("serial://COM7:115200", inbox)
    assert link.carrier.fd is None and not link.carrier.watched
    assert link.send(heartbeat()) and link.send(command_long())
    await inbox.wait_for(2)  # our own packets, back through the loop
    assert [m.get_type() for m, _ in inbox.messages] == ["HEARTBEAT", "COMMAND_LONG"]
    assert inbox.messages[0][1] == ("COM7", 115200) and link.malformed == 0
    link.close()
    assert not ports[0].is_open


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_serial_without_pyserial_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where pyserial cannot be imported (nor termios, which it needs on POSIX), a serial URL is
    refused in one line; nothing fails at import."""
    monkeypatch.setitem(sys.modules, "serial", None)  # import serial -> ImportError
    with pytest.raises(LinkError, match=r"serial ports need pyserial here") as err:
        parse_url("serial:///dev/ttyUSB0:57600")
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------------------------- flight
@pytest.mark.slow
@pytest.mark.asyncio
@pytest.mark.timeout(180)
async def test_tetrahedron_flies_over_tcp_through_mavproxy(
    emulator: Callable[..., Any], tmp_path: Path
) -> None:
    """The emulator's four vehicles behind one UDP endpoint, MAVProxy (a real router) relaying
    it to a TCP server, the GCS flying the mission as that server's TCP client."""
    mission = mission_of("tetrahedron", duration=10.0)
    emu = await emulator(mission, MISSIONS / "tetrahedron.toml", shared=True)
    port = free_tcp_port()
    proxy = await asyncio.create_subprocess_exec(
        "mavproxy.py",
        "--non-interactive",
        "--master",
        f"udpin:{emu.urls[0].removeprefix('udpin://')}",
        "--out",
        f"tcpin:127.0.0.1:{port}",
        # A relay only: no stream requests, no modules fetching parameters or missions, and a
        # system id of its own (255 is the GCS's).
        "--streamrate=-1",
        "--default-modules=",
        "--source-system=250",
        "--no-state",
        cwd=tmp_path,
        stdin=asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.DEVNULL,
    )
    try:
        station = station_for(mission, emu, tmp_path, "acceleration")
        station.options.urls = [f"tcpout://127.0.0.1:{port}"]
        report = await asyncio.wait_for(station.run(), flight_budget(mission))
    finally:
        proxy.terminate()
        try:
            await asyncio.wait_for(proxy.wait(), 15)
        except TimeoutError:
            proxy.kill()
            await proxy.wait()
    assert report["outcome"] == "ok", (report["failure"], station.console.file.getvalue())
    assert report["landed_disarmed"] and report["released"] == []
    assert station.links[0].endpoint.scheme == "tcpout"
    assert report["malformed_datagrams"] == 0 and report["messages_dropped"] == 0
    assert sorted(v["sysid"] for v in report["vehicles"]) == [1, 2, 3, 4]
    finals = [v["final_mean_pos_err_m"] for v in report["vehicles"]]
    assert all(f is not None and f < 0.10 for f in finals), finals
