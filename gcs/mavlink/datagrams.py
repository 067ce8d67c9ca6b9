"""The one asyncio UDP edge of the project: a socket handing each datagram to a callback.

The station's ``udpin``/``udpout`` carriers (:mod:`gcs.mavlink.carriers`) and the emulator's
vehicle and truth sockets (:mod:`sim.emulator.links`) are all a :class:`DatagramSocket`: what
they do with a datagram is theirs, opening, sending, ICMP errors and closing are here. An ICMP
"port unreachable" (nobody listening yet, a vehicle restarting) is counted and never fatal: PX4
keeps sending too.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import cast

Addr = tuple[str, int]
OnDatagram = Callable[[bytes, Addr], None]


class DatagramSocket(asyncio.DatagramProtocol):
    """One UDP socket: ``on_datagram(data, (host, port))`` for every datagram it receives."""

    def __init__(self, on_datagram: OnDatagram | None = None) -> None:
        self.on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None
        self.errors = 0  # ICMP errors reported (nobody listening at a destination)
        self.connected = False

    @classmethod
    async def open(
        cls,
        on_datagram: OnDatagram | None = None,
        *,
        local: Addr | None = None,
        remote: Addr | None = None,
    ) -> DatagramSocket:
        """Bind to ``local`` and/or connect to ``remote``; OSError (a busy port, an unknown
        host) as asyncio raises it."""
        sock = cls(on_datagram)
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: sock, local_addr=local, remote_addr=remote)
        sock.connected = remote is not None
        return sock

    @property
    def port(self) -> int:
        """The bound local port (useful after binding port 0)."""
        assert self.transport is not None, "port of a socket not open"
        return int(self.transport.get_extra_info("sockname")[1])

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # asyncio hands a datagram protocol its DatagramTransport (typed as the base's).
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.on_datagram is not None:
            self.on_datagram(data, (addr[0], addr[1]))

    def error_received(self, exc: Exception) -> None:
        self.errors += 1

    def send(self, data: bytes, addr: Addr | None = None) -> bool:
        """Send one datagram to ``addr`` (a connected socket: to its remote); False if closed."""
        if self.transport is None:
            return False
        if self.connected:
            self.transport.sendto(data)
        else:
            self.transport.sendto(data, addr)
        return True

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None
