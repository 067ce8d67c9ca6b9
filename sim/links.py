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

With a signing key (PX4 with a key on its SD card and MAV_SIGN_CFG enforcing it on every UDP
link, docs/px4-conformance.md "MAVLink 2 signing") a datagram is delivered only if every packet in
it carries a valid signature with that key, or is one of the messages PX4 takes unsigned
(:data:`UNSIGNED_ACCEPTED`); anything else is dropped and counted (``stats["rejected"]``). Only a
correctly signed datagram moves a vehicle's reply address, so an unsigned injector cannot divert
the telemetry either. Packets are decoded with the ground station's codec
(:class:`gcs.codec.PeerCodec`), one per socket, which also does the signing checks: signature
compared before timestamp (a forged future timestamp cannot lock the GCS out), unknown message
ids refused while a key is set, :data:`UNSIGNED_ACCEPTED` as its ``accept_unsigned``.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mav

from gcs import px4
from gcs.codec import PeerCodec, signing_rejection

Address = tuple[str, int]
Deliver = Callable[[int, Any], None]  # (vehicle index, decoded message)

# Messages PX4 accepts unsigned (or wrongly signed) while it enforces signing: the allowlist of
# v1.17's src/modules/mavlink/mavlink_sign_control.cpp. (v1.18 adds HEARTBEAT; a GCS heartbeat
# has no effect on the emulator either way.)
UNSIGNED_ACCEPTED = frozenset(
    {mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_ADSB_VEHICLE, mav.MAVLINK_MSG_ID_COLLISION}
)


def receiver(sysid: int, signing_key: bytes | None) -> PeerCodec:
    """The decoding codec of one socket serving vehicle ``sysid`` (or the first of a shared
    socket): without a key it takes every valid packet, with one only correctly signed packets
    and :data:`UNSIGNED_ACCEPTED`."""
    return PeerCodec(
        sysid, px4.MAV_COMP_ID_AUTOPILOT1, signing_key, accept_unsigned=UNSIGNED_ACCEPTED
    )


def decode(codec: PeerCodec, data: bytes) -> tuple[list[Any], str | None]:
    """(the messages of one datagram, None) or ([], why it was dropped: ``"malformed"`` or
    ``"rejected"`` by signing). Each datagram is parsed on its own (PX4: one packet per datagram),
    so a truncated one cannot corrupt the next; one bad packet drops the whole datagram."""
    msgs, errors = codec.decode(data)
    if errors:
        rejected = all(signing_rejection(e) is not None for e in errors)
        return [], "rejected" if rejected else "malformed"
    if not msgs:
        return [], "malformed"
    return msgs, None


class _Endpoint(asyncio.DatagramProtocol):
    """One UDP socket serving the vehicles ``indices``."""

    def __init__(self, link: Links, indices: list[int], default_remote: Address) -> None:
        self.link = link
        self.indices = indices
        self.remote = default_remote
        self.codec = receiver(link.sysids[indices[0]], link.signing_key)
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.link.stats["rx"] += 1
        msgs, dropped = decode(self.codec, data)
        if dropped is not None:
            self.link.stats[dropped] += 1
            return
        if self.link.signing_key is None or all(m.get_signed() for m in msgs):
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

    def __init__(
        self, sysids: list[int], deliver: Deliver, signing_key: bytes | None = None
    ) -> None:
        self.sysids = sysids
        self.deliver = deliver
        self.signing_key = signing_key  # MAVLink 2 secret key every vehicle enforces, or None
        self.stats = {"rx": 0, "tx": 0, "malformed": 0, "rejected": 0, "send_errors": 0}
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


class TruthLink(asyncio.DatagramProtocol):
    """Send-only: each vehicle's ground truth to ``remote_base + i`` on ``host`` (SIH's display
    link). One socket with an ephemeral source port for all vehicles: a listener does not care
    where it comes from, and emulators side by side never fight over a bound port."""

    def __init__(self, host: str, remote_base: int) -> None:
        self.host = host
        self.remote_base = remote_base
        self.transport: asyncio.DatagramTransport | None = None
        self.sent = 0

    @classmethod
    async def open(cls, host: str, remote_base: int) -> TruthLink:
        loop = asyncio.get_running_loop()
        link = cls(host, remote_base)
        await loop.create_datagram_endpoint(lambda: link, local_addr=(host, 0))
        return link

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def error_received(self, exc: Exception) -> None:
        pass  # nobody listening: expected, SIH keeps sending too

    def send(self, packets: list[tuple[int, bytes]]) -> None:
        if self.transport is None:
            return
        for i, data in packets:
            self.transport.sendto(data, (self.host, min(self.remote_base + i, 65535)))
            self.sent += 1

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
