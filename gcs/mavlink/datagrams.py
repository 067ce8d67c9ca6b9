"""The one asyncio UDP edge of the project: a socket handing each datagram to a callback.

The station's ``udpin``/``udpout`` carriers (:mod:`gcs.mavlink.carriers`) and the emulator's
vehicle and truth sockets (:mod:`sim.emulator.links`) are all a :class:`DatagramSocket`: what
they do with a datagram is theirs, opening, sending, ICMP errors and closing are here. An ICMP
"port unreachable" (nobody listening yet, a vehicle restarting) is counted and never fatal: PX4
keeps sending too.

Reading is batched: one wake-up of the event loop drains every datagram the socket holds
(up to :data:`BATCH`), where asyncio's datagram transport takes one per loop iteration. A
swarm's states arrive in bursts, 500 datagrams per 20 ms period at 254 vehicles; a loop
iteration per datagram was a fifth of the station's CPU. The socket is watched with
``loop.add_reader`` for as long as it is open: one readiness callback per wake-up, where
``loop.sock_recvfrom`` re-registered the descriptor and woke a task for every burst (about
40 us each, most of the station's CPU at 8 vehicles, whose bursts are one vehicle's two
states). A loop without readiness callbacks (the Windows proactor) gets the
``sock_recvfrom`` reader instead. A batch goes to ``on_batch`` as one
:class:`gcs.mavlink.burst.Burst`: its datagrams end to end in one array, read where they lie.

A socket that has had a burst (a read of :data:`BURST` datagrams or more) reads with
``recvmmsg`` from then on (:mod:`gcs.mavlink.recvmmsg`: 64 datagrams per system call, the same
datagrams and addresses; Linux, IPv4), where one ``recvfrom`` per datagram was a third
of the station's CPU at 254 vehicles; a socket that gets a datagram at a time (a vehicle's own
port) keeps ``recvfrom`` and no buffers.

The station may *pace* a socket (:meth:`DatagramSocket.pace`): no readiness callback at all,
every datagram read at the start of each control tick (:meth:`DatagramSocket.read_now`). A state
is only used at the next tick, so none is used later; each wake-up of a Python process costs
far more than its work (cold caches: about 200 us of CPU to take one vehicle's two states,
against 35 us in a tight loop), and a fleet that sends at its own times wakes the station once
per datagram or two. Pacing is the station's decision (gcs.station: it needs the kernel's
buffer to hold a period's traffic).

Sending a batch (:meth:`DatagramSocket.send_frames`: a tick's setpoints, frames end to end) to
one address takes one ``sendmsg`` per run of up to 64 equal-sized datagrams, which the kernel
cuts into those datagrams (UDP segmentation offload), or one ``sendmmsg`` per 1,024 where that
is refused (gcs.mavlink.sendmmsg; Linux, IPv4): at 254 vehicles 0.25 ms and 1.11 ms, where a
``sendto`` each took 1.70 ms.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable
from itertools import accumulate

from gcs.mavlink import recvmmsg, sendmmsg
from gcs.mavlink.burst import Addr, Burst, split

OnDatagram = Callable[[bytes, Addr], None]
OnBatch = Callable[[Burst], None]
# Datagrams taken in one wake-up before the reader lets other tasks run (the control tick).
BATCH = 512
MAX_DATAGRAM = 65535
# Datagrams in one read that make a socket read with recvmmsg from then on.
BURST = 8
# Receive buffer asked of the kernel (it caps the request at net.core.rmem_max): Linux's default
# (208 KiB) holds about 256 small datagrams, half of one 20 ms burst from 254 vehicles.
RECEIVE_BUFFER = 4 << 20
# What one small datagram (a MAVLink packet) takes of a receive buffer on Linux: the packet, its
# socket buffer and bookkeeping (208 KiB hold about 256 of them).
DATAGRAM_FOOTPRINT = 832


class DatagramSocket:
    """One UDP socket: ``on_datagram(data, (host, port))`` for every datagram it receives, or
    ``on_batch(burst)`` once per wake-up with every datagram it read (a
    :class:`gcs.mavlink.burst.Burst`)."""

    def __init__(
        self,
        sock: socket.socket,
        on_datagram: OnDatagram | None,
        connected: bool,
        on_batch: OnBatch | None = None,
    ) -> None:
        self.sock: socket.socket | None = sock
        self.on_datagram = on_datagram
        self.on_batch = on_batch
        self.connected = connected
        self.errors = 0  # ICMP errors reported (nobody listening at a destination)
        self.wakeups = 0  # reads that found datagrams: datagrams / wakeups is the batch size
        self.datagrams = 0  # read since it opened, on readiness or by read_now
        self._reader: asyncio.Task[None] | None = None  # without add_reader (proactor)
        self._loop: asyncio.AbstractEventLoop | None = None  # watching the socket (add_reader)
        self.paced = False  # read by its owner (read_now), not on readiness
        self.bursts: recvmmsg.BurstReader | None = None  # after a burst (Linux, IPv4)
        self.writer: sendmmsg.BurstWriter | None = None  # from a large send on (Linux, IPv4)

    @classmethod
    async def open(
        cls,
        on_datagram: OnDatagram | None = None,
        *,
        local: Addr | None = None,
        remote: Addr | None = None,
        on_batch: OnBatch | None = None,
    ) -> DatagramSocket:
        """Bind to ``local`` and/or connect to ``remote``; OSError (a busy port, an unknown
        host) as the socket calls raise it."""
        loop = asyncio.get_running_loop()
        host, port = remote or local or ("127.0.0.1", 0)
        infos = await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        if not infos:
            raise OSError(f"no address for {host}")
        family = infos[0][0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
            if local is not None:
                sock.bind(local)
            if remote is not None:
                sock.connect(infos[0][4])  # a UDP connect only sets the peer: no waiting
        except OSError:
            sock.close()
            raise
        if recvmmsg.available(sock):  # compiled now, not at the first burst, mid-flight
            Burst.warm_up()
        self = cls(sock, on_datagram, remote is not None, on_batch)
        try:
            loop.add_reader(sock.fileno(), self._readable, sock)
            self._loop = loop
        except NotImplementedError:
            self._reader = loop.create_task(self._read(sock), name=f"udp {sock.getsockname()}")
        return self

    @property
    def port(self) -> int:
        """The bound local port (useful after binding port 0)."""
        assert self.sock is not None, "port of a socket not open"
        return int(self.sock.getsockname()[1])

    @property
    def can_pace(self) -> bool:
        """Whether :meth:`pace` may take reading over (a loop with readiness callbacks)."""
        return self._loop is not None

    def pace(self, paced: bool) -> None:
        """``paced``: no reading on readiness; the owner reads with :meth:`read_now` (once a
        control tick: one wake-up a period where every burst cost one). Unpaced: as opened."""
        sock, loop = self.sock, self._loop
        if sock is None or loop is None or paced == self.paced:
            return
        self.paced = paced
        if paced:
            loop.remove_reader(sock.fileno())
        else:
            loop.add_reader(sock.fileno(), self._readable, sock)

    def read_now(self) -> int:
        """Read and deliver what the socket held when read, in batches of up to BATCH; returns
        how many datagrams (for the owner's check that a period's worth fits the kernel's
        buffer)."""
        count = 0
        while self.sock is not None:
            burst = self._drain(self.sock, [])
            if not burst:
                break
            count += len(burst)
            self.wakeups += 1
            self._deliver(burst)
            if len(burst) < BATCH:
                break  # it held no more than that: what came since is the next tick's
        return count

    @property
    def buffer_datagrams(self) -> int:
        """About how many small datagrams the kernel's receive buffer holds (its SO_RCVBUF over
        a small datagram's footprint, :data:`DATAGRAM_FOOTPRINT`); 0 once closed."""
        if self.sock is None:
            return 0
        return self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // DATAGRAM_FOOTPRINT

    def _readable(self, sock: socket.socket) -> None:
        """The socket holds datagrams: up to BATCH of them, then the loop's other callbacks
        (the control tick) run before the next wake-up takes the rest."""
        burst = self._drain(sock, [])
        if burst:
            self.wakeups += 1
            self._deliver(burst)

    async def _read(self, sock: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        while self.sock is not None:
            try:
                data, addr = await loop.sock_recvfrom(sock, MAX_DATAGRAM)
            except (ConnectionRefusedError, ConnectionResetError):
                self.errors += 1  # ICMP port unreachable for an earlier send (Linux, Windows)
                continue
            self.wakeups += 1
            burst = self._drain(sock, [(data, (addr[0], addr[1]))])
            self._deliver(burst)
            if len(burst) == BATCH:
                await asyncio.sleep(0)  # a full batch: let the control tick run first

    def _drain(self, sock: socket.socket, first: list[tuple[bytes, Addr]]) -> Burst:
        """``first`` and what the socket holds, without waiting, up to BATCH datagrams."""
        if self.bursts is not None:
            return self._drain_bursts(first)
        batch, recvfrom = first, sock.recvfrom
        while len(batch) < BATCH:
            try:
                data, addr = recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                break
            except (ConnectionRefusedError, ConnectionResetError):
                self.errors += 1  # ICMP port unreachable for an earlier send (Linux, Windows)
                continue
            batch.append((data, (addr[0], addr[1])))
        if len(batch) >= BURST and recvmmsg.available(sock):
            self.bursts = recvmmsg.BurstReader(sock)
        return Burst.of(batch)

    def _drain_bursts(self, first: list[tuple[bytes, Addr]]) -> Burst:
        """:meth:`_drain` by recvmmsg: the same datagrams, many per system call."""
        assert self.bursts is not None
        parts, count = ([Burst.of(first)] if first else []), len(first)
        while count < BATCH:
            try:
                got = self.bursts.read(BATCH - count)
            except (ConnectionRefusedError, ConnectionResetError):
                self.errors += 1  # ICMP port unreachable for an earlier send (Linux)
                continue
            if not got:
                break
            parts.append(got)
            count += len(got)
            if len(got) < recvmmsg.PER_CALL:
                # The socket was empty (one more call would find nothing, 7 us), or an ICMP
                # error cut the read short: then what is behind it is the next read's.
                break
        return Burst.joined(parts)

    def _deliver(self, burst: Burst) -> None:
        self.datagrams += len(burst)
        if self.on_batch is not None:
            self._guarded(self.on_batch, burst)  # a bug loses the rest of its burst
            return
        for data, addr in burst:
            if self.sock is None or self.on_datagram is None:
                return  # closed by the handler
            self._guarded(self.on_datagram, data, addr)

    @staticmethod
    def _guarded(handler: Callable[..., None], *args: object) -> None:
        try:
            handler(*args)
        except Exception as exc:  # a bug in a handler: shown with its traceback, reading goes on
            asyncio.get_running_loop().call_exception_handler(
                {"message": "exception in a datagram handler", "exception": exc}
            )

    def send(self, data: bytes, addr: Addr | None = None) -> bool:
        """Send one datagram to ``addr`` (a connected socket: to its remote); False if closed
        or the kernel's buffer is full (UDP: the datagram is lost, as on the wire)."""
        return self._send_each([data], addr) == 1

    def send_all(self, datagrams: list[bytes], addr: Addr | None = None) -> int:
        """:meth:`send` of each datagram in turn until the kernel's buffer is full; returns how
        many went (the first ones). A batch of :attr:`sendmmsg.BurstWriter.burst` or more goes
        as :meth:`send_frames` sends it (the emulator's streams of many vehicles to one port)."""
        writer = self._writer(addr, len(datagrams))
        if writer is None:
            return self._send_each(datagrams, addr)
        return self._send_by(writer, b"".join(datagrams), list(accumulate(map(len, datagrams))))

    def send_frames(self, data: bytes, ends: list[int], addr: Addr | None = None) -> int:
        """:meth:`send_all` of the datagrams ``data[ends[k-1]:ends[k]]`` (frames end to end, as
        gcs.mavlink.packer.frames makes them): a batch of :attr:`sendmmsg.BurstWriter.burst`
        datagrams or more by segments or sendmmsg (gcs.mavlink.sendmmsg: the same datagrams and
        count; errors counted once a call at most)."""
        writer = self._writer(addr, len(ends))
        if writer is None:
            return self._send_each(split(data, ends), addr)
        return self._send_by(writer, data, ends)

    def _writer(self, addr: Addr | None, count: int) -> sendmmsg.BurstWriter | None:
        """The writer aimed at ``addr`` (a connected socket: its peer) for a batch of ``count``,
        if one sends it better than a sendto each (Linux, IPv4, a dotted address)."""
        sock = self.sock
        if count < sendmmsg.SEGMENT_BURST or sock is None or not sendmmsg.available(sock):
            return None
        if addr is None and not self.connected:
            return None
        if self.writer is None:
            self.writer = sendmmsg.BurstWriter(sock)
        if count < self.writer.burst or not self.writer.aim(None if self.connected else addr):
            return None
        return self.writer

    def _send_by(self, writer: sendmmsg.BurstWriter, data: bytes, ends: list[int]) -> int:
        sent, errors = writer.send(data, ends)
        self.errors += errors
        return sent

    def _send_each(self, datagrams: list[bytes], addr: Addr | None) -> int:
        """A sendto (on a connected socket a send) each, until the kernel's buffer is full."""
        sock = self.sock
        if sock is None or (addr is None and not self.connected):
            return 0
        target = None if self.connected else addr
        sent = 0
        for data in datagrams:
            try:
                if target is None:
                    sock.send(data)  # connected
                else:
                    sock.sendto(data, target)
            except BlockingIOError:
                break
            except OSError:
                self.errors += 1  # mostly the ICMP error of an earlier datagram, told on this one
            sent += 1
        return sent

    def close(self) -> None:
        sock, self.sock = self.sock, None
        self.bursts = self.writer = None  # their buffers go with it
        reader, self._reader = self._reader, None
        loop, self._loop = self._loop, None
        if sock is None:
            return
        if loop is not None and not loop.is_closed() and not self.paced:
            loop.remove_reader(sock.fileno())  # the loop forgets the descriptor before it closes
        if reader is None or reader.done():
            sock.close()
        else:
            # Closed once the reader has let go of it: the loop forgets its file descriptor
            # first, so a socket opened next under the same number is not unwatched by mistake.
            reader.cancel()
            reader.add_done_callback(lambda _: sock.close())
