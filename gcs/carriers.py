"""What moves a :class:`gcs.link.Link`'s bytes: a UDP socket, a TCP connection or server, a serial
port (asyncio, no threads).

* ``udpin`` replies to whichever address a system last spoke from (what PX4's API link expects:
  it sends from 14580+i to the GCS on 14540+i); ``udpout`` sends to its fixed remote.
* ``tcpout`` reconnects with a back-off whenever the connection is refused or lost; ``tcpin``
  takes one peer at a time (a radio bridge, mavlink-router).
* A serial port is opened in raw mode with the standard library (``os`` + ``termios``) and
  reopened after an unplug.

A stream holds a bounded queue of unsent bytes; past it new packets are dropped and counted.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import os
import socket
import termios
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar, cast

from gcs.codec import Addr
from gcs.urls import LinkError, baud_constant

if TYPE_CHECKING:
    from gcs.link import Link

log = logging.getLogger("gcs.link")  # one logger for all a link says, whatever carries it

# Stream links: back-off between reconnection attempts (doubling), and how long one TCP connect
# may take before it counts as failed (an unreachable host would otherwise hang for minutes).
RECONNECT_FIRST_S = 0.25
RECONNECT_MAX_S = 2.0
CONNECT_TIMEOUT_S = 5.0
# A tcpin peer silent this long may be replaced by a new connection: after a radio drop the old
# connection often stays half-open (it looks alive to us) while the bridge has already redialled.
# 3 s is also when the station gives a silent vehicle up ("link lost").
SILENT_PEER_S = 3.0
# Bytes a stream may hold unsent before new packets are dropped: a setpoint queued behind a slow
# radio is worse than none (PX4 keeps the last one for COM_OF_LOSS_T). A serial port holds a
# quarter second at its baud rate (10 bits a byte), TCP a few dozen packets beyond the kernel's
# own socket buffer.
SERIAL_QUEUE_S = 0.25
TCP_QUEUE_BYTES = 16384
MIN_QUEUE_BYTES = 512  # at least one whole packet (280 bytes at most)
DROP_WARNING_PERIOD_S = 5.0


def _describe(exc: BaseException) -> str:
    """An OS error as a user reads it ("Connection refused"), without errno noise."""
    if isinstance(exc, TimeoutError):
        return f"no answer within {CONNECT_TIMEOUT_S:g} s"
    if isinstance(exc, socket.gaierror):
        return f"cannot resolve the host ({exc.strerror})"
    if isinstance(exc, ConnectionError) and exc.errno is not None:
        return os.strerror(exc.errno)  # asyncio's own text repeats the address we print anyway
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc) or type(exc).__name__


class _Carrier:
    """What a :class:`Link` needs of its transport (the link's codecs and counters stay there)."""

    stream: ClassVar[bool]
    point_to_point: bool

    def __init__(self, link: Link) -> None:
        self.link = link
        self.endpoint = link.endpoint

    async def open(self) -> None:
        raise NotImplementedError

    def target(self, addr: Addr | None) -> Addr | None:
        """Where a packet for ``addr`` (None: the default peer) goes; None if nowhere."""
        raise NotImplementedError

    def send(self, packet: bytes, target: Addr) -> bool:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def _error(self, exc: BaseException) -> LinkError:
        return LinkError(f"connection {self.endpoint.url}: {_describe(exc)}")


class _Datagrams(_Carrier, asyncio.DatagramProtocol):
    """One UDP socket carrying any number of vehicles, told apart by their system id."""

    stream = False

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.outbound = self.endpoint.scheme == "udpout"
        self.point_to_point = self.outbound
        self.transport: asyncio.DatagramTransport | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        where = (self.endpoint.host, self.endpoint.port)
        try:
            if self.outbound:
                await loop.create_datagram_endpoint(lambda: self, remote_addr=where)
            else:
                await loop.create_datagram_endpoint(lambda: self, local_addr=where)
        except OSError as exc:
            raise self._error(exc) from None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: Addr) -> None:
        self.link.received_bytes(data, (addr[0], addr[1]))

    def target(self, addr: Addr | None) -> Addr | None:
        if addr is not None:
            return addr
        if self.outbound:
            return (self.endpoint.host, self.endpoint.port)
        peers = self.link.peers
        return next(iter(peers)) if len(peers) == 1 else None

    def send(self, packet: bytes, target: Addr) -> bool:
        if self.transport is None:
            return False
        if self.outbound:
            self.transport.sendto(packet)
        else:
            self.transport.sendto(packet, target)
        return True

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while a vehicle restarts: not fatal, the vehicle will reappear.
        log.debug("%s: %s", self.endpoint.url, exc)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None


class _Stream(_Carrier):
    """One byte stream to one peer at a time: who it is, when it last spoke, outages, and the
    bound on what may wait unsent. Subclasses move the bytes."""

    stream = True
    point_to_point = True
    queue_limit = TCP_QUEUE_BYTES

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.peer: Addr | None = None
        self.last_heard = 0.0
        self.connections = 0
        self.closed = False
        self._down_since: float | None = None
        self._drop_warned = -DROP_WARNING_PERIOD_S

    def target(self, addr: Addr | None) -> Addr | None:
        return self.peer

    def send(self, packet: bytes, target: Addr) -> bool:
        if self._queued() + len(packet) > max(self.queue_limit, MIN_QUEUE_BYTES):
            self.link.dropped += 1
            now = time.monotonic()
            if now - self._drop_warned >= DROP_WARNING_PERIOD_S:
                self._drop_warned = now
                log.warning(
                    "connection %s: the link carries less than the GCS sends; "
                    "%d packets dropped so far (lower --rate or raise the baud rate)",
                    self.endpoint.url,
                    self.link.dropped,
                )
            return False
        return self._write(packet)

    def _attached(self, peer: Addr) -> None:
        """A connection to ``peer`` is up."""
        self.peer = peer
        self.last_heard = time.monotonic()
        self.link.new_connection(peer)
        if self._down_since is not None:
            log.warning(
                "connection %s: connected to %s:%d%s after %.1f s",
                self.endpoint.url,
                peer[0],
                peer[1],
                " again" if self.connections else "",
                time.monotonic() - self._down_since,
            )
            self._down_since = None
        else:
            log.info("connection %s: connected to %s:%d", self.endpoint.url, peer[0], peer[1])
        self.connections += 1

    def _data(self, data: bytes) -> None:
        assert self.peer is not None
        self.last_heard = time.monotonic()
        self.link.received_bytes(data, self.peer)

    def _lost(self, reason: str) -> None:
        """The connection failed or ended (or never came up): report once per outage."""
        self._hang_up()
        self.peer = None
        if self.closed:
            return
        if self._down_since is None:
            self._down_since = time.monotonic()
            log.warning("connection %s: %s; %s", self.endpoint.url, reason, self._next_step)
        self._on_lost()

    _next_step = "reconnecting"

    def _on_lost(self) -> None:
        """What follows a loss (a client redials; a server waits for the next peer)."""

    def _queued(self) -> int:
        raise NotImplementedError

    def _write(self, packet: bytes) -> bool:
        raise NotImplementedError

    def _hang_up(self) -> None:
        """Release the current connection's resources (nothing to report)."""
        raise NotImplementedError

    def close(self) -> None:
        self.closed = True
        self._hang_up()
        self.peer = None


class _Redial(_Stream):
    """A stream this GCS opens itself (TCP client, serial port): reopened with a doubling
    back-off after every loss, as long as the link is not closed."""

    # Errors of the first attempt that are the user's to fix (then open() fails at once);
    # anything else is retried in the background.
    fatal_at_open: ClassVar[tuple[type[OSError], ...]] = (OSError,)

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self._redial_task: asyncio.Task[None] | None = None

    async def _dial(self) -> None:
        """One attempt to connect; OSError if it failed."""
        raise NotImplementedError

    async def open(self) -> None:
        try:
            await self._dial()
        except self.fatal_at_open as exc:
            raise self._error(exc) from None
        except OSError as exc:
            self._lost(_describe(exc))

    def _on_lost(self) -> None:
        if self._redial_task is None or self._redial_task.done():
            self._redial_task = asyncio.get_running_loop().create_task(self._redial())

    async def _redial(self) -> None:
        delay = RECONNECT_FIRST_S
        while not self.closed and self.peer is None:
            await asyncio.sleep(delay)  # back-off, not synchronisation
            if self.closed:
                return
            try:
                await self._dial()
            except OSError as exc:
                log.debug("connection %s: %s", self.endpoint.url, _describe(exc))
                delay = min(2 * delay, RECONNECT_MAX_S)

    def close(self) -> None:
        super().close()
        if self._redial_task is not None:
            self._redial_task.cancel()


class _TcpConnection(asyncio.Protocol):
    """One TCP connection; it speaks for its carrier only while it is the carrier's current one
    (a refused or replaced connection still closes on its own)."""

    def __init__(self, carrier: _Tcp) -> None:
        self.carrier = carrier
        self.transport: asyncio.Transport | None = None
        self.peer: Addr = ("?", 0)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)
        name = transport.get_extra_info("peername")
        if name:
            self.peer = (str(name[0]), int(name[1]))
        self.carrier._incoming(self)

    def data_received(self, data: bytes) -> None:
        if self.carrier.connection is self:
            self.carrier._data(data)

    def connection_lost(self, exc: Exception | None) -> None:
        if self.carrier.connection is self:
            self.carrier.connection = None
            self.carrier._lost(_describe(exc) if exc else "closed by the peer")


class _Tcp(_Stream):
    """The TCP side shared by client and server: the current connection and its buffer.
    (asyncio sets TCP_NODELAY on its sockets, so Nagle never holds a setpoint back.)"""

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.connection: _TcpConnection | None = None

    def _incoming(self, connection: _TcpConnection) -> None:
        self.connection = connection
        self._attached(connection.peer)

    def _queued(self) -> int:
        transport = self.connection.transport if self.connection else None
        return transport.get_write_buffer_size() if transport else 0

    def _write(self, packet: bytes) -> bool:
        if self.connection is None or self.connection.transport is None:
            return False
        self.connection.transport.write(packet)
        return True

    def _hang_up(self) -> None:
        connection, self.connection = self.connection, None
        if connection is not None and connection.transport is not None:
            connection.transport.abort()


class _TcpClient(_Redial, _Tcp):
    """``tcpout://``: connects to the peer, reconnects after a refusal or a loss."""

    # A host name that does not resolve is a typo; a refusal may be a bridge still starting.
    fatal_at_open = (socket.gaierror,)

    async def _dial(self) -> None:
        loop = asyncio.get_running_loop()
        async with asyncio.timeout(CONNECT_TIMEOUT_S):
            await loop.create_connection(
                lambda: _TcpConnection(self), self.endpoint.host, self.endpoint.port
            )


class _TcpServer(_Tcp):
    """``tcpin://``: listens and keeps one peer at a time. A new connection is refused while
    the current peer is talking and replaces it once it has been silent :data:`SILENT_PEER_S`
    (or has gone)."""

    _next_step = "waiting for a new connection"

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.server: asyncio.Server | None = None
        self.silent_after_s = SILENT_PEER_S

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self.server = await loop.create_server(
                lambda: _TcpConnection(self), self.endpoint.host, self.endpoint.port
            )
        except OSError as exc:
            raise self._error(exc) from None

    def _incoming(self, connection: _TcpConnection) -> None:
        url, new = self.endpoint.url, connection.peer
        if self.connection is not None and self.peer is not None:
            silent = time.monotonic() - self.last_heard
            if silent < self.silent_after_s:
                log.warning(
                    "connection %s: refused %s:%d, %s:%d is connected", url, *new, *self.peer
                )
                assert connection.transport is not None
                connection.transport.close()
                return
            log.warning(
                "connection %s: %s:%d replaces %s:%d, silent for %.1f s",
                url,
                *new,
                *self.peer,
                silent,
            )
            self._hang_up()
        super()._incoming(connection)

    def close(self) -> None:
        super().close()
        if self.server is not None:
            self.server.close()
            self.server = None


def _raw_serial_attributes(attrs: list[Any], speed: int, rtscts: bool) -> None:
    """Raw 8N1 at ``speed`` in ``termios.tcgetattr``'s list, in place: no echo, no line editing,
    no CR/LF translation, no XON/XOFF (MAVLink is binary), ``CLOCAL`` (no modem lines)."""
    iflag, oflag, cflag, lflag = attrs[:4]
    iflag &= ~(
        termios.IGNBRK
        | termios.BRKINT
        | termios.PARMRK
        | termios.ISTRIP
        | termios.INLCR
        | termios.IGNCR
        | termios.ICRNL
        | termios.IXON
        | termios.IXOFF
        | termios.IXANY
    )
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
    cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL | (termios.CRTSCTS if rtscts else 0)
    attrs[0:6] = [iflag, oflag, cflag, lflag, speed, speed]
    attrs[6][termios.VMIN] = 0
    attrs[6][termios.VTIME] = 0


class _Serial(_Redial):
    """``serial:///dev/DEVICE:BAUD``: a non-blocking file descriptor in raw mode, read through
    the event loop's reader; writes that the port cannot take at once wait in a buffer flushed
    by the event loop's writer. The device is reopened after it disappears (a USB radio
    re-plugged)."""

    _next_step = "reopening"

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._unsent = bytearray()
        self.queue_limit = int(self.endpoint.port / 10 * SERIAL_QUEUE_S)

    async def _dial(self) -> None:
        path, baud = self.endpoint.host, self.endpoint.port
        try:
            fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except PermissionError as exc:
            hint = "the user needs the serial devices' group: dialout on Debian and Ubuntu"
            raise PermissionError(exc.errno, f"{exc.strerror} ({hint})") from None
        try:
            attrs = termios.tcgetattr(fd)
            speed = baud_constant(baud)
            assert speed is not None  # parse_url checked it
            _raw_serial_attributes(attrs, speed, self.endpoint.scheme == "serial_flowcontrol")
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            code = exc.args[0] if exc.args else errno.ENOTTY
            raise OSError(code, f"not a serial port ({os.strerror(code)})") from None
        except BaseException:
            os.close(fd)
            raise
        self.fd, self._loop = fd, asyncio.get_running_loop()
        self._loop.add_reader(fd, self._readable)
        self._attached((path, baud))

    def _readable(self) -> None:
        assert self.fd is not None
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:  # EIO: unplugged, or the pty's other side closed
            self._lost(_describe(exc))
            return
        if not data:
            self._lost("the device hung up")
            return
        self._data(data)

    def _queued(self) -> int:
        return len(self._unsent)

    def _write(self, packet: bytes) -> bool:
        if self.fd is None:
            return False
        if self._unsent:
            self._unsent += packet  # behind what is already waiting, in order
            return True
        try:
            written = os.write(self.fd, packet)
        except BlockingIOError:
            written = 0
        except OSError as exc:
            self._lost(_describe(exc))
            return False
        if written < len(packet):
            self._unsent += packet[written:]
            assert self._loop is not None
            self._loop.add_writer(self.fd, self._writable)
        return True

    def _writable(self) -> None:
        assert self.fd is not None
        try:
            written = os.write(self.fd, self._unsent)
        except BlockingIOError:
            return
        except OSError as exc:
            self._lost(_describe(exc))
            return
        del self._unsent[:written]
        if not self._unsent and self._loop is not None:
            self._loop.remove_writer(self.fd)

    def _hang_up(self) -> None:
        fd, self.fd = self.fd, None
        self._unsent.clear()
        if fd is not None:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(fd)
                self._loop.remove_writer(fd)
            os.close(fd)


CARRIERS: dict[str, Callable[[Link], _Carrier]] = {
    "udpin": _Datagrams,
    "udpout": _Datagrams,
    "tcpin": _TcpServer,
    "tcpout": _TcpClient,
    "serial": _Serial,
    "serial_flowcontrol": _Serial,
}
