"""The asyncio UDP edge of the emulator: sockets, datagram decoding, address bookkeeping.

Two layouts:

* per-vehicle (PX4 SITL multi-instance, the default): vehicle i binds ``local_base + i`` and
  sends to ``remote_base + i`` (capped at ``remote_max``, PX4's 14549) on the remote host until
  someone sends to it; from then on it replies to whoever sent to it last, as PX4 does;
* shared: every vehicle on one socket, told apart by system id as behind a MAVLink router;
  a message goes to the vehicle it targets (target_system 0 or no target: all of them) and every
  vehicle sends to the last address heard.

Datagrams that are not valid MAVLink are counted (``stats["malformed"]``) and dropped, never
fatal; only what fails to decode counts so. Only the decoding happens here; what the messages
mean is the fleet's business.

With a signing key (PX4 with a key on its SD card and MAV_SIGN_CFG enforcing it on every UDP
link, docs/px4-conformance.md "MAVLink 2 signing") a datagram is delivered only if every packet in
it carries a valid signature with that key, or is one of the messages PX4 takes unsigned
(:data:`UNSIGNED_ACCEPTED`); anything else is dropped and counted (``stats["rejected"]``). Only a
correctly signed datagram moves a vehicle's reply address, so an unsigned injector cannot divert
the telemetry either. Packets are decoded with the ground station's codec
(:class:`gcs.mavlink.codec.PeerCodec`), one per socket, which also does the signing checks:
signature
compared before timestamp (a forged future timestamp cannot lock the GCS out), unknown message
ids refused while a key is set, :data:`UNSIGNED_ACCEPTED` as its ``accept_unsigned``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink.dialects.v20 import common as mav

from gcs.mavlink import fastcodec, px4
from gcs.mavlink.burst import Burst
from gcs.mavlink.codec import PeerCodec, signing_rejection
from gcs.mavlink.datagrams import DatagramSocket

Address = tuple[str, int]
Deliver = Callable[[int, Any], None]  # (vehicle index, decoded message)
# (vehicle indices, their SET_POSITION_TARGET_LOCAL_NED as fastcodec.payloads rows, in order)
DeliverSetpoints = Callable[[list[int], np.ndarray], None]
# Datagrams a burst from which numpy reads the setpoints: measured, one datagram costs 12 us in
# pymavlink and 54 us in numpy, 254 cost 3 ms and 0.19 ms.
FAST_BURST = 8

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


class _Endpoint:
    """One UDP socket serving the vehicles ``indices``."""

    def __init__(self, link: Links, indices: list[int], default_remote: Address) -> None:
        self.link = link
        self.indices = indices
        self.index_of = {link.sysids[i]: i for i in indices}
        self.remote = default_remote
        self.codec = receiver(link.sysids[indices[0]], link.signing_key)
        self.socket: DatagramSocket | None = None

    async def open(self, local: Address) -> None:
        fast = self.link.deliver_setpoints is not None and self.link.signing_key is None
        if fast:  # compiled now (seconds on a cold cache), not while the vehicles fly
            fastcodec.warm_up()
        try:
            if fast:
                self.socket = await DatagramSocket.open(local=local, on_batch=self.received_batch)
            else:
                self.socket = await DatagramSocket.open(self.received, local=local)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot bind {local[0]}:{local[1]}: {exc.strerror}") from exc

    def received(self, data: bytes, addr: Address) -> None:
        self.link.stats["rx"] += 1
        msgs, dropped = decode(self.codec, data)
        if dropped is not None:
            self.link.stats[dropped] += 1
            return
        if self.link.signing_key is None or all(m.get_signed() for m in msgs):
            self.remote = addr  # PX4 answers whoever spoke last
        for msg in msgs:
            # Every handler takes any value a decoded message can carry (absurd ones are
            # ignored or refused as PX4 does: tests/sim/test_sim_handlers.py), so an exception
            # here is a bug of ours and propagates.
            target = getattr(msg, "target_system", 0)
            if len(self.indices) == 1:
                self.link.deliver(self.indices[0], msg)
            elif target == 0:  # a broadcast: every vehicle on the port
                for i in self.indices:
                    self.link.deliver(i, msg)
            elif (index := self.index_of.get(target)) is not None:
                self.link.deliver(index, msg)

    def received_batch(self, batch: Burst) -> None:
        """A burst of datagrams, in order, as :meth:`received` takes each, but a datagram that
        is one clean SET_POSITION_TARGET_LOCAL_NED (every setpoint of a healthy ground station)
        for one of this socket's vehicles is read without a message object: split, checked and
        read in numpy (:func:`gcs.mavlink.fastcodec.decode_datagrams`, ``payloads``), a run of
        them handed to the fleet in one call (a burst of :data:`FAST_BURST` or more). Without a
        signing key only."""
        deliver = self.link.deliver_setpoints
        assert deliver is not None
        found = None
        if len(batch) >= FAST_BURST:  # pymavlink is the cheaper for a few (one vehicle's port)
            found = fastcodec.decode_datagrams(batch.data, batch.ends)
        if found is None or not len(found.frames.msgid):
            for data, addr in batch:
                self.received(data, addr)
            return
        frames, setpoint = found.frames, mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        per_datagram = np.bincount(found.datagram, minlength=len(batch))
        first = np.searchsorted(found.datagram, np.arange(len(batch)))
        first = np.minimum(first, len(frames.msgid) - 1)
        fast = np.flatnonzero(found.clean & (per_datagram == 1) & (frames.msgid[first] == setpoint))
        rows = fastcodec.payloads(batch.data, frames, first[fast], setpoint)
        targets = rows["target_system"].tolist()
        if len(self.indices) == 1:  # one vehicle: PX4 takes its own id and 0 (MavFace.handle)
            mine = {0: self.indices[0], self.link.sysids[self.indices[0]]: self.indices[0]}
        else:  # a broadcast goes the message way, to every vehicle on the port
            mine = self.index_of
        vehicle_of = {
            d: (k, v)
            for k, (d, target) in enumerate(zip(fast.tolist(), targets, strict=True))
            if (v := mine.get(target)) is not None
        }
        run: list[tuple[int, int]] = []  # (row, vehicle) of the setpoints waiting, in order

        def hand_on() -> None:
            if run:
                deliver([v for _, v in run], rows[[k for k, _ in run]])
                run.clear()

        for d, addr in enumerate(batch.addrs):
            taken = vehicle_of.get(d)
            if taken is None:
                hand_on()
                self.received(batch[d][0], addr)
                continue
            self.link.stats["rx"] += 1
            self.remote = addr  # PX4 answers whoever spoke last (no key: every valid datagram)
            run.append(taken)
        hand_on()

    def send(self, datagrams: list[bytes]) -> None:
        if self.socket is not None:
            self.link.stats["tx"] += self.socket.send_all(datagrams, self.remote)


class Links:
    """Every vehicle's UDP endpoint; :meth:`send` routes a vehicle's datagram to its socket."""

    def __init__(
        self,
        sysids: list[int],
        deliver: Deliver,
        signing_key: bytes | None = None,
        deliver_setpoints: DeliverSetpoints | None = None,
    ) -> None:
        self.sysids = sysids
        self.deliver = deliver
        self.deliver_setpoints = deliver_setpoints  # None: every message through ``deliver``
        self.signing_key = signing_key  # MAVLink 2 secret key every vehicle enforces, or None
        self.stats = {"rx": 0, "tx": 0, "malformed": 0, "rejected": 0}
        self._by_vehicle: list[_Endpoint] = []
        self._shared: _Endpoint | None = None  # the one endpoint of every vehicle, if shared

    async def open_per_vehicle(
        self, bind: str, local_base: int, remote_host: str, remote_base: int, remote_max: int
    ) -> None:
        """PX4's multi-instance layout; raises OSError (e.g. port in use) with the port named,
        the sockets already open closed again."""
        for i in range(len(self.sysids)):
            ep = _Endpoint(self, [i], (remote_host, min(remote_base + i, remote_max)))
            try:
                await ep.open((bind, local_base + i))
            except OSError:
                self.close()
                self._by_vehicle = []
                raise
            self._by_vehicle.append(ep)

    async def open_shared(self, bind: str, port: int, remote: Address) -> None:
        """All vehicles on one socket, told apart by system id."""
        ep = _Endpoint(self, list(range(len(self.sysids))), remote)
        await ep.open((bind, port))
        self._by_vehicle = [ep] * len(self.sysids)
        self._shared = ep

    def local_ports(self) -> list[int]:
        """The bound port of each vehicle (useful with port 0 = any)."""
        assert all(ep.socket for ep in self._by_vehicle), "local_ports() before opening"
        return [ep.socket.port for ep in self._by_vehicle if ep.socket is not None]

    def send(self, packets: list[tuple[int, bytes]]) -> None:
        if self._shared is not None:
            self._shared.send([data for _, data in packets])
            return
        for i, data in packets:
            self._by_vehicle[i].send([data])

    @property
    def send_errors(self) -> int:
        """ICMP errors of every socket (nobody listening yet: expected, PX4 keeps sending)."""
        return sum(ep.socket.errors for ep in set(self._by_vehicle) if ep.socket is not None)

    def close(self) -> None:
        for ep in set(self._by_vehicle):
            if ep.socket is not None:
                ep.socket.close()


class TruthLink:
    """Send-only: each vehicle's ground truth to ``remote_base + i`` on ``host`` (SIH's display
    link). One socket with an ephemeral source port for all vehicles: a listener does not care
    where it comes from, and emulators side by side never fight over a bound port. Nobody
    listening is expected: SIH keeps sending too."""

    def __init__(self, host: str, remote_base: int, socket: DatagramSocket) -> None:
        self.host = host
        self.remote_base = remote_base
        self.socket = socket
        self.sent = 0

    @classmethod
    async def open(cls, host: str, remote_base: int) -> TruthLink:
        return cls(host, remote_base, await DatagramSocket.open(local=(host, 0)))

    def send(self, packets: list[tuple[int, bytes]]) -> None:
        for i, data in packets:
            if self.socket.send(data, (self.host, min(self.remote_base + i, 65535))):
                self.sent += 1

    def close(self) -> None:
        self.socket.close()
