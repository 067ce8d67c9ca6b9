"""The asyncio UDP edge of the emulator: sockets, datagram decoding, address bookkeeping.

Two layouts:

* per-vehicle (PX4 SITL multi-instance, the default): vehicle i binds ``local_base + i`` and
  sends to ``remote_base + i`` (capped at ``remote_max``, PX4's 14549) on the remote host until
  someone sends to it; from then on it replies to whoever sent to it last, as PX4 does;
* shared: every vehicle on one socket, told apart by system id as behind a MAVLink router;
  a message goes to the vehicle it targets (target_system 0 or no target: all of them) and every
  vehicle sends to the last address heard.

Datagrams that are not valid MAVLink are counted (``stats["malformed"]``) and dropped, never
fatal. Only the decoding happens here; what the messages mean is the fleet's business.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mav

Address = tuple[str, int]
Deliver = Callable[[int, Any], None]  # (vehicle index, decoded message)


def decode(data: bytes) -> list[Any] | None:
    """The MAVLink messages in one datagram, or None if any of it is not valid MAVLink. Each
    datagram is parsed on its own (PX4: one packet per datagram), so a truncated one cannot
    corrupt the next."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(data)
    except Exception:  # pymavlink raises MAVError and assorted struct errors on bad input
        return None
    if not msgs or any(m.get_type() == "BAD_DATA" for m in msgs):
        return None
    return msgs


class _Endpoint(asyncio.DatagramProtocol):
    """One UDP socket serving the vehicles ``indices``."""

    def __init__(self, link: Links, indices: list[int], default_remote: Address) -> None:
        self.link = link
        self.indices = indices
        self.remote = default_remote
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.link.stats["rx"] += 1
        msgs = decode(data)
        if msgs is None:
            self.link.stats["malformed"] += 1
            return
        self.remote = addr  # PX4 answers whoever spoke last
        for msg in msgs:
            target = getattr(msg, "target_system", 0)
            for i in self.indices:
                if len(self.indices) == 1 or target in (0, self.link.sysids[i]):
                    try:
                        self.link.deliver(i, msg)
                    except (ValueError, TypeError, AttributeError, OverflowError):
                        # A well-formed packet with absurd content: dropped, never fatal.
                        self.link.stats["malformed"] += 1

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable when nobody listens yet: expected, PX4 keeps sending too.
        self.link.stats["send_errors"] += 1

    def send(self, data: bytes) -> None:
        if self.transport is not None:
            self.transport.sendto(data, self.remote)
            self.link.stats["tx"] += 1


class Links:
    """Every vehicle's UDP endpoint; :meth:`send` routes a vehicle's datagram to its socket."""

    def __init__(self, sysids: list[int], deliver: Deliver) -> None:
        self.sysids = sysids
        self.deliver = deliver
        self.stats = {"rx": 0, "tx": 0, "malformed": 0, "send_errors": 0}
        self._by_vehicle: list[_Endpoint] = []

    async def open_per_vehicle(
        self, bind: str, local_base: int, remote_host: str, remote_base: int, remote_max: int
    ) -> None:
        """PX4's multi-instance layout; raises OSError (e.g. port in use) with the port named."""
        loop = asyncio.get_running_loop()
        for i in range(len(self.sysids)):
            remote = (remote_host, min(remote_base + i, remote_max))
            ep = _Endpoint(self, [i], remote)
            try:
                await loop.create_datagram_endpoint(
                    lambda ep=ep: ep, local_addr=(bind, local_base + i)
                )
            except OSError as exc:
                raise OSError(
                    exc.errno, f"cannot bind {bind}:{local_base + i}: {exc.strerror}"
                ) from exc
            self._by_vehicle.append(ep)

    async def open_shared(self, bind: str, port: int, remote: Address) -> None:
        """All vehicles on one socket, told apart by system id."""
        loop = asyncio.get_running_loop()
        ep = _Endpoint(self, list(range(len(self.sysids))), remote)
        try:
            await loop.create_datagram_endpoint(lambda: ep, local_addr=(bind, port))
        except OSError as exc:
            raise OSError(exc.errno, f"cannot bind {bind}:{port}: {exc.strerror}") from exc
        self._by_vehicle = [ep] * len(self.sysids)

    def local_ports(self) -> list[int]:
        """The bound port of each vehicle (useful with port 0 = any)."""
        return [ep.transport.get_extra_info("sockname")[1] for ep in self._by_vehicle]  # type: ignore[union-attr]

    def send(self, packets: list[tuple[int, bytes]]) -> None:
        for i, data in packets:
            self._by_vehicle[i].send(data)

    def close(self) -> None:
        for ep in set(self._by_vehicle):
            if ep.transport is not None:
                ep.transport.close()
