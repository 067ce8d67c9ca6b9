"""A user-space UDP impairment proxy between a ground station and the emulator (a test fixture).

Why: the test kernel has no ``netem``/``tbf`` qdiscs, and the station's behaviour on a bad link
(loss, latency, reordering, duplicates, a slow telemetry radio) is what a real flight gets. So the
impairment lives in the test process, on the event loop, between the two UDP ends.

Topology, per pair ``(listen_port, forward_port)``::

    emulator vehicle i           proxy                                    station
    127.0.0.1:A+i  ──down──▶  listen_port (emulator-facing)  ─┐
                                                              ├─ ephemeral ──▶  udpin :forward_port
    127.0.0.1:A+i  ◀──up────  listen_port  ◀──────────────────┘  (station-facing)

``python -m sim serve --local-port A --remote-port P --remote-port-max 65535`` sends vehicle i's
telemetry to ``P+i``; with ``pairs=port_pairs(P, Q, n)`` the proxy listens there and forwards to
``udpin://127.0.0.1:Q+i``. The station answers whoever spoke to it (the station-facing socket);
those replies go back from ``P+i`` to the address the emulator's datagrams came from, so both
ends see an ordinary UDP peer. ``--shared-port S --shared-remote 127.0.0.1:P`` is one pair.

"down" is emulator → station (telemetry), "up" station → emulator (commands); each direction of
each pair is a :class:`Lane` with its own :class:`Impairment`, random generator and
:class:`Stats`. A lane is, in this order (netem then tbf then the wire)::

    loss → duplication → token bucket (rate, burst, bounded byte queue) → delay + jitter
         → reorder (hold one packet back behind the next) → sendto

Every random draw for a packet (loss, duplicate, jitter, reorder) happens when it arrives, from a
:class:`random.Random` seeded per lane, so a given packet sequence meets the same fate on every run.
Timing is the loop's ``call_at``/``call_later`` (one pending timer per stage, not one per packet),
and a clean lane forwards inline: the cost is a few function calls per datagram.
"""

from __future__ import annotations

import asyncio
import heapq
import random
import socket
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields, replace
from typing import Any, Self

Address = tuple[str, int]
Send = Callable[[bytes], bool]  # False when there is nowhere to send yet

MAVLINK2_MAX = 280  # bytes: the longest MAVLink 2 frame (10 header + 255 payload + 2 crc + 13 sig)
SLACK = 1e-4  # s: a timer firing this early counts as on time (the loop runs handles early by
# its clock resolution, and a re-arm for a few ns would only cost an iteration)
RCVBUF = 1 << 20  # bytes asked for each socket: a loop stall must not become kernel drops


@dataclass(frozen=True, slots=True)
class Impairment:
    """What one direction of the link does to datagrams; the default is a perfect link.

    ``delay`` + uniform ``[0, jitter]`` s per packet (so ``delay`` is the minimum; jitter larger
    than the packet spacing reorders by itself). ``reorder``: probability that a packet is held
    back and sent right after the next one (or alone after ``hold`` s if none comes).
    ``rate`` (bytes/s, None = unlimited) is a token bucket of depth ``burst`` bytes feeding a FIFO
    of at most ``queue`` bytes, as ``tc tbf``: a packet waits there until the bucket has its size
    in tokens, and one that would overflow the queue is dropped. The bucket may go into debt for
    a packet larger than ``burst``, so such packets pass too and the long-run rate stays exact.
    """

    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    reorder: float = 0.0
    hold: float = 0.1
    duplicate: float = 0.0
    rate: float | None = None
    burst: int = MAVLINK2_MAX
    queue: int = 64 * 1024

    def __post_init__(self) -> None:
        for name in ("loss", "reorder", "duplicate"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} is a probability, got {getattr(self, name)}")
        if min(self.delay, self.jitter, self.hold) < 0:
            raise ValueError("delay, jitter and hold are non-negative seconds")
        if self.rate is not None and (self.rate <= 0 or self.burst <= 0 or self.queue < 0):
            raise ValueError("rate and burst must be positive, queue non-negative")

    @classmethod
    def radio(cls, baud: int = 57600, *, queue_s: float = 0.25, **changes: Any) -> Impairment:
        """A SiK-style telemetry radio at serial rate ``baud``: ``baud / 10`` bytes/s (8N1: ten
        bits on the wire per byte), a bucket of one full MAVLink 2 frame, a queue of ``queue_s``
        seconds' worth of bytes (1440 B at 57600); ``changes`` adds e.g. ``loss`` or ``delay``.

        What a real SiK radio (ArduPilot/SiK firmware, 3DR/Holybro/RFD900) does, and how this
        simplifies it: the serial port feeds a byte FIFO (1850 B on the Si1000 boards, 1024 B on
        the Si1030 ones; ~0.3 s at 57600) that drains into the air at the *air* rate (default
        64 kbit/s), which both ends share half-duplex in TDM turns with frequency hopping, so each
        direction gets somewhat under half of it minus framing and ECC overhead. A full FIFO
        drops bytes (or stalls the sender with RTS/CTS), and with MAVLink framing on the radio
        injects RADIO_STATUS (``txbuf`` = free buffer %) so the autopilot can throttle its
        streams. Here instead: whole datagrams, each direction its own bucket at the serial rate
        (no shared air time, no TDM latency: add ``delay``/``jitter``), no RADIO_STATUS, and
        overflow drops the datagram that does not fit rather than a torn tail of bytes.
        """
        rate = baud / 10.0
        return replace(cls(rate=rate, queue=int(rate * queue_s)), **changes)


@dataclass(slots=True)
class Stats:
    """Counts of one lane (or a sum of lanes): ``received`` datagrams in; ``forwarded``/``bytes``
    out (duplicates included); ``lost`` to ``loss``; ``duplicated`` extra copies; ``reordered``
    sent after a packet that entered later (jitter or ``reorder``); ``overflow`` dropped by the
    full rate-limit queue; ``unroutable`` replies before the emulator spoke; the longest wait in
    the rate-limit queue, ``max_queue_delay`` (s)."""

    received: int = 0
    forwarded: int = 0
    bytes: int = 0
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    overflow: int = 0
    unroutable: int = 0
    max_queue_delay: float = 0.0

    def __add__(self, other: Stats) -> Stats:
        out = Stats()
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            setattr(out, f.name, max(a, b) if f.name == "max_queue_delay" else a + b)
        return out


class Lane:
    """One direction of one pair: the impairment pipeline of the module docstring.

    Stages hand packets on as ``(data, wait, hold)``: its delay (drawn on arrival) and whether
    the reorder stage holds it back. Each stage has at most one pending timer.
    """

    def __init__(self, impairment: Impairment, rng: random.Random, send: Send) -> None:
        self.impairment = impairment
        self.stats = Stats()
        self._rng = rng
        self._send = send
        self._loop = asyncio.get_running_loop()
        # token bucket: tokens in bytes (negative = debt), FIFO of (arrival, data, wait, hold)
        self._tokens = float(impairment.burst)
        self._stamp = self._loop.time()
        self._fifo: deque[tuple[float, bytes, float, bool]] = deque()
        self._fifo_bytes = 0
        self._drain: asyncio.TimerHandle | None = None
        # delay line: heap of (due, entry number, data, hold)
        self._line: list[tuple[float, int, bytes, bool]] = []
        self._entered = 0
        self._latest_out = -1
        self._wake: asyncio.TimerHandle | None = None
        # reorder: the packet held back and the timer that gives up waiting for a successor
        self._held: bytes | None = None
        self._release: asyncio.TimerHandle | None = None

    def push(self, data: bytes) -> None:
        """A datagram in: every random decision about it is drawn here, in arrival order."""
        imp, rng = self.impairment, self._rng
        self.stats.received += 1
        if imp.loss and rng.random() < imp.loss:
            self.stats.lost += 1
            return
        copies = 1
        if imp.duplicate and rng.random() < imp.duplicate:
            self.stats.duplicated += 1
            copies = 2
        for _ in range(copies):
            wait = imp.delay + (rng.uniform(0.0, imp.jitter) if imp.jitter else 0.0)
            hold = bool(imp.reorder) and rng.random() < imp.reorder
            self._shape(data, wait, hold)

    def close(self) -> None:
        """Drop whatever is in flight (and its timers)."""
        for timer in (self._drain, self._wake, self._release):
            if timer is not None:
                timer.cancel()
        self._fifo.clear()
        self._line.clear()
        self._held = None

    # token bucket --------------------------------------------------------------------------

    def _shape(self, data: bytes, wait: float, hold: bool) -> None:
        imp = self.impairment
        if imp.rate is None:
            self._delay(data, wait, hold)
            return
        now = self._loop.time()
        if not self._fifo:
            self._refill(now)
            if self._tokens + 1e-6 >= min(len(data), imp.burst):
                self._tokens -= len(data)
                self._delay(data, wait, hold)
                return
        if self._fifo_bytes + len(data) > imp.queue:
            self.stats.overflow += 1
            return
        self._fifo.append((now, data, wait, hold))
        self._fifo_bytes += len(data)
        if self._drain is None:
            self._arm_drain()

    def _refill(self, now: float) -> None:
        imp = self.impairment
        rate = imp.rate or 0.0
        self._tokens = min(float(imp.burst), self._tokens + (now - self._stamp) * rate)
        self._stamp = now

    def _arm_drain(self) -> None:
        imp = self.impairment
        need = min(len(self._fifo[0][1]), imp.burst) - self._tokens
        rate = imp.rate or float("inf")  # rate lifted by set(): drain at once
        self._drain = self._loop.call_later(max(need / rate, 0.0), self._on_drain)

    def _on_drain(self) -> None:
        self._drain = None
        now = self._loop.time()
        self._refill(now)
        burst = self.impairment.burst
        while self._fifo and (
            self.impairment.rate is None or self._tokens + 1e-6 >= min(len(self._fifo[0][1]), burst)
        ):
            arrived, data, wait, hold = self._fifo.popleft()
            self._fifo_bytes -= len(data)
            self._tokens -= len(data)
            self.stats.max_queue_delay = max(self.stats.max_queue_delay, now - arrived)
            self._delay(data, wait, hold)
        if self._fifo:
            self._arm_drain()

    # delay line ----------------------------------------------------------------------------

    def _delay(self, data: bytes, wait: float, hold: bool) -> None:
        if wait <= 0.0 and not self._line:
            self._emit(data, hold)  # the common clean case: no heap, no timer
            return
        due = self._loop.time() + wait
        heapq.heappush(self._line, (due, self._entered, data, hold))
        self._entered += 1
        if self._wake is None or due < self._wake.when():
            if self._wake is not None:
                self._wake.cancel()
            self._wake = self._loop.call_at(due, self._on_wake)

    def _on_wake(self) -> None:
        self._wake = None
        now = self._loop.time() + SLACK
        while self._line and self._line[0][0] <= now:
            _, entered, data, hold = heapq.heappop(self._line)
            if entered < self._latest_out:
                self.stats.reordered += 1
            else:
                self._latest_out = entered
            self._emit(data, hold)
        if self._line:
            self._wake = self._loop.call_at(self._line[0][0], self._on_wake)

    # reorder and the wire --------------------------------------------------------------------

    def _emit(self, data: bytes, hold: bool) -> None:
        if self._held is not None:
            held, self._held = self._held, None
            if self._release is not None:
                self._release.cancel()
            self._out(data)
            self._out(held)
            self.stats.reordered += 1
        elif hold:
            self._held = data
            self._release = self._loop.call_later(self.impairment.hold, self._give_up)
        else:
            self._out(data)

    def _give_up(self) -> None:
        held, self._held = self._held, None
        if held is not None:
            self._out(held)

    def _out(self, data: bytes) -> None:
        if self._send(data):
            self.stats.forwarded += 1
            self.stats.bytes += len(data)
        else:
            self.stats.unroutable += 1


class _Socket(asyncio.DatagramProtocol):
    """A UDP socket handing each datagram to ``on_datagram``; ICMP errors are ignored (nobody
    listening yet is normal: the emulator and PX4 keep sending too)."""

    def __init__(self, on_datagram: Callable[[bytes, Address], None]) -> None:
        self.on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        sock = transport.get_extra_info("socket")
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)  # capped at rmem_max

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        pass


class Link:
    """One emulator ↔ station pair: the emulator-facing socket on ``listen_port``, a
    station-facing socket on an ephemeral ``station_port``, and a :class:`Lane` each way."""

    def __init__(
        self,
        host: str,
        listen_port: int,
        forward_port: int,
        down: Impairment,
        up: Impairment,
        seed: str,
    ) -> None:
        self.host = host
        self.listen_port = listen_port
        self.forward_port = forward_port
        self.vehicle: Address | None = None  # where the emulator's datagrams come from
        self.station_port = 0
        self.down = Lane(down, random.Random(f"{seed}/down"), self.to_station)
        self.up = Lane(up, random.Random(f"{seed}/up"), self.to_emulator)
        self._emulator_side = _Socket(self._from_emulator)
        self._station_side = _Socket(self._from_station)

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(
            lambda: self._emulator_side, local_addr=(self.host, self.listen_port)
        )
        await loop.create_datagram_endpoint(lambda: self._station_side, local_addr=(self.host, 0))
        assert self._station_side.transport is not None
        self.station_port = self._station_side.transport.get_extra_info("sockname")[1]

    def to_station(self, data: bytes) -> bool:
        assert self._station_side.transport is not None
        self._station_side.transport.sendto(data, (self.host, self.forward_port))
        return True

    def to_emulator(self, data: bytes) -> bool:
        if self.vehicle is None or self._emulator_side.transport is None:
            return False
        self._emulator_side.transport.sendto(data, self.vehicle)
        return True

    def close(self) -> None:
        self.down.close()
        self.up.close()
        for side in (self._emulator_side, self._station_side):
            if side.transport is not None:
                side.transport.close()

    def _from_emulator(self, data: bytes, addr: Address) -> None:
        self.vehicle = addr  # like PX4 and the station: answer whoever spoke last
        self.down.push(data)

    def _from_station(self, data: bytes, addr: Address) -> None:
        self.up.push(data)


def port_pairs(listen_base: int, forward_base: int, n: int) -> list[tuple[int, int]]:
    """``[(listen_base + i, forward_base + i) for i < n]``: the per-vehicle layout of ``sim
    serve`` (``--remote-port listen_base``) and the station (``udpin`` on ``forward_base + i``)."""
    return [(listen_base + i, forward_base + i) for i in range(n)]


class ImpairmentProxy:
    """The proxy for ``pairs`` of (emulator-facing listen port, station port forwarded to).

    ``impairment`` applies to both directions unless ``up``/``down`` override it; ``seed``
    seeds every lane's generator (pair i's: ``"{seed}/{i}/down"``, ``".../up"``). Use as
    ``async with ImpairmentProxy(...) as proxy:``; read ``proxy.down``/``proxy.up`` (fleet sums)
    or ``proxy.links[i].down.stats``; change the link mid-test with :meth:`set`.
    """

    def __init__(
        self,
        pairs: Iterable[tuple[int, int]],
        impairment: Impairment | None = None,
        *,
        up: Impairment | None = None,
        down: Impairment | None = None,
        seed: int = 0,
        host: str = "127.0.0.1",
    ) -> None:
        both = impairment or Impairment()
        self.pairs = list(pairs)
        self.seed = seed
        self.host = host
        self._down, self._up = down or both, up or both
        self.links: list[Link] = []

    @property
    def urls(self) -> list[str]:
        """The station's connection URLs: ``udpin`` on each forward port."""
        return [f"udpin://{self.host}:{forward}" for _, forward in self.pairs]

    @property
    def down(self) -> Stats:
        """Emulator → station counts, summed over the pairs."""
        return sum((link.down.stats for link in self.links), Stats())

    @property
    def up(self) -> Stats:
        """Station → emulator counts, summed over the pairs."""
        return sum((link.up.stats for link in self.links), Stats())

    async def start(self) -> Self:
        """Bind every socket (OSError if a listen port is taken; nothing stays bound then)."""
        try:
            for i, (listen, forward) in enumerate(self.pairs):
                link = Link(self.host, listen, forward, self._down, self._up, f"{self.seed}/{i}")
                self.links.append(link)
                await link.open()
        except BaseException:
            self.close()
            raise
        return self

    def set(
        self,
        impairment: Impairment | None = None,
        *,
        up: Impairment | None = None,
        down: Impairment | None = None,
    ) -> None:
        """New impairments from the next datagram on (packets in flight keep their fate)."""
        new_down, new_up = down or impairment, up or impairment
        for link in self.links:
            if new_down is not None:
                link.down.impairment = new_down
            if new_up is not None:
                link.up.impairment = new_up

    def close(self) -> None:
        for link in self.links:
            link.close()

    async def __aenter__(self) -> Self:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        self.close()
