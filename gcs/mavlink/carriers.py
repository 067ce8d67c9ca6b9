"""What moves a :class:`gcs.mavlink.link.Link`'s bytes: a UDP socket, a TCP connection or server, a
serial
port (asyncio, no threads).

* ``udpin`` replies to whichever address a system last spoke from (what PX4's API link expects:
  it sends from 14580+i to the GCS on 14540+i); ``udpout`` sends to its fixed remote.
* ``tcpout`` reconnects with a back-off whenever the connection is refused or lost; ``tcpin``
  takes one peer at a time (a radio bridge, mavlink-router).
* A serial port is opened with pyserial (raw 8N1, RTS/CTS for ``serial_flowcontrol``) and
  reopened after an unplug; the event loop watches its descriptor where it can (Linux, most of
  macOS), and polls it every :data:`SERIAL_POLL_S` where it cannot (Windows).

A stream holds a bounded queue of unsent bytes; past it new packets are dropped and counted.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import select
import socket
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, ClassVar, cast

from gcs.mavlink.codec import Addr
from gcs.mavlink.datagrams import DatagramSocket
from gcs.mavlink.urls import LinkError

if TYPE_CHECKING:
    import serial

    from gcs.mavlink.link import Link

log = logging.getLogger("gcs.mavlink.link")  # one logger for all a link says, whatever carries it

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
# Where the event loop cannot watch a serial port (Windows' proactor loop has no readers; macOS'
# kqueue refuses some tty drivers) it is read this often: 29 bytes at 57600 baud, well inside a
# 20 ms control tick.
SERIAL_POLL_S = 0.005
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

    def send_all(self, packets: list[bytes], target: Addr) -> int:
        """:meth:`send` of each packet in turn until one does not go; how many went."""
        return next(
            (k for k, packet in enumerate(packets) if not self.send(packet, target)), len(packets)
        )

    def send_frames(self, data: bytes, ends: list[int], target: Addr) -> int:
        """:meth:`send_all` of the packets ``data[ends[k-1]:ends[k]]`` (frames end to end; a
        datagram carrier's: a stream's go through pymavlink, Link.send_batch)."""
        raise NotImplementedError

    def pace(self, paced: bool) -> bool:
        """Read only when told (:meth:`read_now`) if ``paced``; False if this carrier cannot
        (a byte stream: it reads as bytes come, and a split packet waits for its rest)."""
        return False

    def read_now(self) -> tuple[int, int]:
        """Read and deliver what waits (a paced carrier); (datagrams read since it opened, now
        or on arrival; about how many the kernel buffer holds)."""
        return 0, 0

    def close(self) -> None:
        raise NotImplementedError

    def _error(self, exc: BaseException) -> LinkError:
        return LinkError(f"connection {self.endpoint.url}: {_describe(exc)}")


class _Datagrams(_Carrier):
    """One UDP socket carrying any number of vehicles, told apart by their system id."""

    stream = False

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.outbound = self.endpoint.scheme == "udpout"
        self.point_to_point = self.outbound
        self.socket: DatagramSocket | None = None

    async def open(self) -> None:
        where = (self.endpoint.host, self.endpoint.port)
        try:
            self.socket = await DatagramSocket.open(
                local=None if self.outbound else where,
                remote=where if self.outbound else None,
                on_batch=self.link.received_datagrams,
            )
        except OSError as exc:
            raise self._error(exc) from None

    def target(self, addr: Addr | None) -> Addr | None:
        if addr is not None:
            return addr
        if self.outbound:
            return (self.endpoint.host, self.endpoint.port)
        peers = self.link.peers
        return next(iter(peers)) if len(peers) == 1 else None

    def send(self, packet: bytes, target: Addr) -> bool:
        return self.socket is not None and self.socket.send(packet, target)

    def send_all(self, packets: list[bytes], target: Addr) -> int:
        return 0 if self.socket is None else self.socket.send_all(packets, target)

    def send_frames(self, data: bytes, ends: list[int], target: Addr) -> int:
        return 0 if self.socket is None else self.socket.send_frames(data, ends, target)

    def pace(self, paced: bool) -> bool:
        if self.socket is None or not self.socket.can_pace:
            return False
        self.socket.pace(paced)
        return True

    def read_now(self) -> tuple[int, int]:
        if self.socket is None:
            return 0, 0
        self.socket.read_now()
        return self.socket.datagrams, self.socket.buffer_datagrams

    def close(self) -> None:
        if self.socket is not None:
            self.socket.close()
            self.socket = None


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


def _open_serial(path: str, baud: int, rtscts: bool) -> serial.Serial:
    """``path`` opened with pyserial, raw 8N1 at ``baud`` (no echo, no line editing, no CR/LF
    translation, no XON/XOFF: MAVLink is binary), non-blocking both ways (timeouts 0). OSError
    with one line for the user if it cannot be."""
    import serial  # pyserial: only when a serial link opens (it imports termios on POSIX)

    try:
        return serial.Serial(path, baud, timeout=0, write_timeout=0, rtscts=rtscts)
    except serial.SerialException as exc:
        raise _serial_error(exc) from None


def _serial_error(exc: OSError) -> OSError:
    """pyserial's open failure as a user reads it: ``No such file or directory``, ``Permission
    denied`` with the fix, ``not a serial port (...)`` for a file that is no terminal."""
    if exc.errno in (errno.EACCES, errno.EPERM):
        hint = "the user needs the serial devices' group: dialout on Debian and Ubuntu"
        return PermissionError(exc.errno, f"{os.strerror(exc.errno)} ({hint})")
    if exc.errno is not None:
        return OSError(exc.errno, os.strerror(exc.errno))
    cause = exc.__context__  # pyserial configures the port with termios: termios.error(errno, text)
    code = cause.args[0] if cause is not None and cause.args else None
    if isinstance(code, int):
        return OSError(code, f"not a serial port ({os.strerror(code)})")
    return OSError(errno.EIO, str(exc))  # Windows: pyserial's own words name the port and why


class _Serial(_Redial):
    """``serial:///dev/DEVICE:BAUD`` (``serial://COM3:BAUD``): a pyserial port, non-blocking.
    On POSIX its descriptor is read and written directly (pyserial's own non-blocking write
    spins while the port's buffer is full, pyserial issue #280), through the event loop's reader
    and writer where the loop can watch it, polled every :data:`SERIAL_POLL_S` otherwise (as on
    Windows, where pyserial's reads and writes are used). Writes the port cannot take at once
    wait in a buffer. The device is reopened after it disappears (a USB radio re-plugged)."""

    _next_step = "reopening"

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.port: serial.Serial | None = None
        self.fd: int | None = None  # POSIX: the port's descriptor
        self.watched = False  # the event loop calls us when the port is readable / writable
        self._loop: asyncio.AbstractEventLoop | None = None
        self._poll: asyncio.TimerHandle | None = None
        self._unsent = bytearray()
        self.queue_limit = int(self.endpoint.port / 10 * SERIAL_QUEUE_S)

    async def _dial(self) -> None:
        path, baud = self.endpoint.host, self.endpoint.port
        port = _open_serial(path, baud, self.endpoint.scheme == "serial_flowcontrol")
        self.port, self._loop = port, asyncio.get_running_loop()
        self.fd = _descriptor(port)
        self.watched = self.fd is not None and _watch(self._loop, self.fd, self._readable)
        if not self.watched:
            self._poll = self._loop.call_later(SERIAL_POLL_S, self._polled)
        self._attached((path, baud))

    def _readable(self) -> None:
        try:
            data = self._read()
        except OSError as exc:  # EIO: unplugged, or the pty's other side closed
            self._lost(_describe(exc))
            return
        if data is None:
            self._lost("the device hung up")
        elif data:
            self._data(data)

    def _read(self) -> bytes | None:
        """What the port holds now (b"" if nothing), None at end of file (hung up)."""
        assert self.port is not None
        if self.fd is None:
            return bytes(self.port.read(self.port.in_waiting))
        # pyserial leaves VMIN at 0, so reading an idle port gives b"" like a hang-up: unless
        # the event loop said it is readable, ask first.
        if not self.watched and not select.select([self.fd], [], [], 0)[0]:
            return b""
        try:
            return os.read(self.fd, 4096) or None
        except BlockingIOError:
            return b""

    def _write_some(self, data: bytes | bytearray) -> int:
        """Bytes of ``data`` the port took now (OSError if it is gone)."""
        assert self.port is not None
        if self.fd is None:
            return int(self.port.write(data) or 0)  # Windows: queued by the driver
        try:
            return os.write(self.fd, data)
        except BlockingIOError:
            return 0

    def _polled(self) -> None:
        port, self._poll = self.port, None
        self._readable()
        if self._unsent and self.port is port:
            self._writable()
        if self.port is port and port is not None and self._loop is not None:
            self._poll = self._loop.call_later(SERIAL_POLL_S, self._polled)

    def _queued(self) -> int:
        if self.fd is not None or self.port is None:
            return len(self._unsent)
        try:  # Windows: what the driver took and has not sent yet counts too
            return len(self._unsent) + int(self.port.out_waiting)
        except OSError:  # gone: the next read says so
            return len(self._unsent)

    def _write(self, packet: bytes) -> bool:
        if self.port is None:
            return False
        if self._unsent:
            self._unsent += packet  # behind what is already waiting, in order
            return True
        try:
            written = self._write_some(packet)
        except OSError as exc:
            self._lost(_describe(exc))
            return False
        if written < len(packet):
            self._unsent += packet[written:]
            if self.watched:
                assert self._loop is not None and self.fd is not None
                self._loop.add_writer(self.fd, self._writable)
        return True

    def _writable(self) -> None:
        try:
            written = self._write_some(self._unsent)
        except OSError as exc:
            self._lost(_describe(exc))
            return
        del self._unsent[:written]
        if not self._unsent and self.watched and self._loop is not None:
            assert self.fd is not None
            self._loop.remove_writer(self.fd)

    def _hang_up(self) -> None:
        port, self.port = self.port, None
        self._unsent.clear()
        if self._poll is not None:
            self._poll.cancel()
            self._poll = None
        if port is None:
            return
        if self.watched and self._loop is not None and not self._loop.is_closed():
            assert self.fd is not None
            self._loop.remove_reader(self.fd)
            self._loop.remove_writer(self.fd)
        self.fd, self.watched = None, False
        with contextlib.suppress(OSError):  # an unplugged device may refuse even this
            port.close()


def _descriptor(port: serial.Serial) -> int | None:
    """The port's file descriptor on POSIX; None where it has none (Windows)."""
    try:
        fd = port.fileno()
    except (OSError, ValueError, AttributeError):  # io.UnsupportedOperation is both
        return None
    return fd if isinstance(fd, int) else None


def _watch(loop: asyncio.AbstractEventLoop, fd: int, callback: Callable[[], None]) -> bool:
    """Have ``loop`` call ``callback`` whenever ``fd`` is readable; False if it cannot watch it
    (Windows' proactor loop, a kqueue that refuses the tty driver)."""
    try:
        loop.add_reader(fd, callback)
    except (NotImplementedError, OSError, ValueError):
        return False
    return True


CARRIERS: dict[str, Callable[[Link], _Carrier]] = {
    "udpin": _Datagrams,
    "udpout": _Datagrams,
    "tcpin": _TcpServer,
    "tcpout": _TcpClient,
    "serial": _Serial,
    "serial_flowcontrol": _Serial,
}
