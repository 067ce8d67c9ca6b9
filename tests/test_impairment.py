"""The impairment proxy (tests/impairment.py) on real UDP sockets on 127.0.0.1.

Two plain asyncio datagram endpoints stand in for the emulator (sends from a port of its own to
the proxy's listen port) and the station (bound on the forward port; answers each datagram to
where it came from, as ``udpin`` does). Each datagram carries its stream, sequence number and the
loop time it was sent at, so the far end measures loss, delay, order and rate by itself. Sources
are paced (at most one datagram per loop iteration, so nothing piles up in a kernel buffer); every
wait is a condition with a timeout.
"""

from __future__ import annotations

import asyncio
import statistics
import struct
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass

import pytest
from impairment import Impairment, ImpairmentProxy, port_pairs
from udp_ports import free_udp_ports
from waiting import until

HOST = "127.0.0.1"
HEADER = struct.Struct("!IId")  # stream, sequence number, loop time sent
Address = tuple[str, int]


def packet(seq: int, size: int = 64, stream: int = 0) -> bytes:
    head = HEADER.pack(stream, seq, asyncio.get_running_loop().time())
    return head + bytes(max(size - len(head), 0))


def parse(data: bytes) -> tuple[int, int, float]:
    return HEADER.unpack_from(data)


class End(asyncio.DatagramProtocol):
    """A test end: records (arrival time, datagram, source); ``echo`` sends each datagram back
    to its source."""

    def __init__(self, echo: bool = False) -> None:
        self.echo = echo
        self.got: list[tuple[float, bytes, Address]] = []
        self.transport: asyncio.DatagramTransport | None = None
        self._waiters: list[tuple[int, asyncio.Future[None]]] = []

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.got.append((asyncio.get_running_loop().time(), data, addr))
        if self.echo and self.transport is not None:
            self.transport.sendto(data, addr)
        for n, fut in self._waiters:
            if len(self.got) >= n and not fut.done():
                fut.set_result(None)

    async def until(self, n: int, timeout: float = 10.0) -> None:
        """Until ``n`` datagrams have arrived (AssertionError after ``timeout`` s)."""
        if len(self.got) >= n:
            return
        fut = asyncio.get_running_loop().create_future()
        self._waiters.append((n, fut))
        try:
            await asyncio.wait_for(fut, timeout)
        except TimeoutError:
            raise AssertionError(f"{len(self.got)} of {n} datagrams after {timeout} s") from None

    @property
    def seqs(self) -> list[int]:
        return [parse(d)[1] for _, d, _ in self.got]

    def latencies(self) -> list[float]:
        return [t - parse(d)[2] for t, d, _ in self.got]

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


async def open_end(port: int = 0, echo: bool = False) -> End:
    _, end = await asyncio.get_running_loop().create_datagram_endpoint(
        lambda: End(echo), local_addr=(HOST, port)
    )
    return end


def late(seqs: list[int]) -> int:
    """Datagrams that arrived after one sent later."""
    top, count = -1, 0
    for s in seqs:
        if s < top:
            count += 1
        top = max(top, s)
    return count


@dataclass
class Rig:
    proxy: ImpairmentProxy
    vehicles: list[End]  # the emulator side
    stations: list[End]  # the station side (echoing)
    listen: int

    async def flood(
        self, count: int, pps: float, size: int = 64, pair: int = 0, stream: int = 0
    ) -> None:
        """``count`` datagrams from vehicle ``pair`` to its listen port at ``pps``."""
        loop = asyncio.get_running_loop()
        transport = self.vehicles[pair].transport
        assert transport is not None
        t0 = loop.time()
        for k in range(count):
            await asyncio.sleep(max(t0 + k / pps - loop.time(), 0.0))  # pacing, at least a yield
            transport.sendto(packet(k, size, stream), (HOST, self.listen + pair))


@asynccontextmanager
async def rig(
    impairment: Impairment | None = None,
    *,
    up: Impairment | None = None,
    down: Impairment | None = None,
    seed: int = 1,
    n: int = 1,
    echo: bool = True,
) -> AsyncIterator[Rig]:
    station = free_udp_ports(n)
    stations = [await open_end(station + i, echo=echo) for i in range(n)]
    vehicles = [await open_end() for _ in range(n)]
    listen = free_udp_ports(n)
    proxy = ImpairmentProxy(port_pairs(listen, station, n), impairment, up=up, down=down, seed=seed)
    try:
        async with proxy:
            yield Rig(proxy, vehicles, stations, listen)
    finally:
        for end in stations + vehicles:
            end.close()


def test_impairment_validates_and_radio_preset() -> None:
    with pytest.raises(ValueError):
        Impairment(loss=1.5)
    with pytest.raises(ValueError):
        Impairment(delay=-0.1)
    radio = Impairment.radio(57600)
    assert (radio.rate, radio.burst, radio.queue) == (5760.0, 280, 1440)
    assert Impairment.radio(57600, loss=0.05).loss == 0.05


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_clean_link_forwards_everything_in_order_both_ways() -> None:
    n, size = 1000, 100
    async with rig() as r:
        await r.flood(n, pps=4000, size=size)
        await r.stations[0].until(n)
        await r.vehicles[0].until(n)
        link = r.proxy.links[0]
        assert r.stations[0].seqs == list(range(n))
        assert r.vehicles[0].seqs == list(range(n))
        assert {a for _, _, a in r.stations[0].got} == {(HOST, link.station_port)}
        assert {a for _, _, a in r.vehicles[0].got} == {(HOST, r.listen)}
        for stats in (r.proxy.down, r.proxy.up):
            assert (stats.received, stats.forwarded, stats.bytes) == (n, n, n * size)
            assert stats.lost == stats.duplicated == stats.reordered == stats.overflow == 0
        rtt = sorted(r.vehicles[0].latencies())
        print(f"clean round trip: p50 {rtt[n // 2] * 1e3:.2f} ms, p99 {rtt[-n // 100] * 1e3:.2f}")


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_replies_go_back_to_each_pairs_sender() -> None:
    async with rig(n=3) as r:
        # A reply before the emulator spoke has nowhere to go: counted, not sent anywhere.
        station0 = r.stations[0].transport
        assert station0 is not None
        station0.sendto(packet(999, stream=9), (HOST, r.proxy.links[0].station_port))
        await asyncio.gather(*(r.flood(50, pps=1000, pair=i, stream=i) for i in range(3)))
        for i in range(3):
            await r.stations[i].until(50)
            await r.vehicles[i].until(50)
            link = r.proxy.links[i]
            assert {parse(d)[0] for _, d, _ in r.stations[i].got} == {i}
            assert {a for _, _, a in r.stations[i].got} == {(HOST, link.station_port)}
            assert {parse(d)[0] for _, d, _ in r.vehicles[i].got} == {i}
            assert {a for _, _, a in r.vehicles[i].got} == {(HOST, r.listen + i)}
            assert link.vehicle == r.vehicles[i].transport.get_extra_info("sockname")  # type: ignore[union-attr]
        assert r.proxy.up.unroutable == 1 and r.proxy.up.forwarded == 150


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_set_changes_the_link_mid_run() -> None:
    async with rig() as r:
        await r.flood(100, pps=2000)
        await r.vehicles[0].until(100)
        r.proxy.set(down=Impairment(loss=1.0))
        await r.flood(100, pps=2000)
        await until(lambda: r.proxy.down.received == 200, what="200 datagrams at the proxy")
        assert len(r.stations[0].got) == 100 and r.proxy.down.lost == 100


async def lossy_run(seed: int, n: int = 2000) -> tuple[list[int], list[int], int, int]:
    """Down loss 0.1, up loss 0.3: (seqs at the station, at the vehicle, lost down, lost up)."""
    async with rig(down=Impairment(loss=0.1), up=Impairment(loss=0.3), seed=seed) as r:
        await r.flood(n, pps=5000)
        await until(lambda: r.proxy.down.received == n, what="all datagrams at the proxy")
        await r.stations[0].until(n - r.proxy.down.lost)
        await until(lambda: r.proxy.up.received == len(r.stations[0].got), what="all echoes")
        await r.vehicles[0].until(r.proxy.up.forwarded)
        return r.stations[0].seqs, r.vehicles[0].seqs, r.proxy.down.lost, r.proxy.up.lost


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_loss_matches_the_setting_each_way_and_is_reproducible() -> None:
    n = 2000
    at_station, at_vehicle, lost_down, lost_up = await lossy_run(seed=1, n=n)
    down = 1 - len(at_station) / n
    up = 1 - len(at_vehicle) / len(at_station)
    print(f"loss measured: down {down:.4f} (set 0.1), up {up:.4f} (set 0.3)")
    assert lost_down == n - len(at_station) and lost_up == len(at_station) - len(at_vehicle)
    assert abs(down - 0.1) < 0.025 and abs(up - 0.3) < 0.035
    assert at_station == sorted(at_station)
    again = await lossy_run(seed=1, n=n)
    assert (again[0], again[1]) == (at_station, at_vehicle)  # same seed, same fate
    other = await lossy_run(seed=2, n=n)
    assert other[0] != at_station


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_fixed_delay_keeps_order() -> None:
    n, delay = 300, 0.04
    async with rig(down=Impairment(delay=delay), echo=False) as r:
        await r.flood(n, pps=1000)
        await r.stations[0].until(n)
        lat = sorted(r.stations[0].latencies())
        print(
            f"delay {delay * 1e3:.0f} ms: measured min {lat[0] * 1e3:.2f}, "
            f"p50 {lat[n // 2] * 1e3:.2f}, max {lat[-1] * 1e3:.2f} ms"
        )
        assert lat[0] >= delay - 1e-3 and statistics.median(lat) < delay + 0.005
        assert lat[-1] < delay + 0.03
        assert r.stations[0].seqs == list(range(n)) and r.proxy.down.reordered == 0


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_jitter_delays_within_bounds_and_reorders() -> None:
    n, delay, jitter = 500, 0.01, 0.03
    async with rig(down=Impairment(delay=delay, jitter=jitter), echo=False) as r:
        await r.flood(n, pps=1000)
        await r.stations[0].until(n)
        lat = r.stations[0].latencies()
        seqs = r.stations[0].seqs
        print(
            f"delay 10 + jitter 30 ms: measured {min(lat) * 1e3:.2f}..{max(lat) * 1e3:.2f} ms, "
            f"{late(seqs)} of {n} late"
        )
        assert min(lat) >= delay - 1e-3 and max(lat) < delay + jitter + 0.03
        assert max(lat) - min(lat) > 0.6 * jitter
        assert sorted(seqs) == list(range(n))
        assert late(seqs) > n // 10 and late(seqs) == r.proxy.down.reordered


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_reorder_swaps_a_packet_with_the_next() -> None:
    n = 1000
    async with rig(down=Impairment(reorder=0.1), echo=False) as r:
        await r.flood(n, pps=2000)
        await r.stations[0].until(n)
        seqs = r.stations[0].seqs
        print(f"reorder 0.1: {r.proxy.down.reordered} of {n} held back")
        assert sorted(seqs) == list(range(n))
        assert 60 < r.proxy.down.reordered < 140 and late(seqs) == r.proxy.down.reordered
        for j in range(1, n):
            if seqs[j] < seqs[j - 1]:
                assert seqs[j - 1] == seqs[j] + 1  # right behind its successor


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_duplication_count() -> None:
    n = 1000
    async with rig(down=Impairment(duplicate=0.1), echo=False) as r:
        await r.flood(n, pps=2000)
        await until(lambda: r.proxy.down.received == n, what="all datagrams at the proxy")
        dup = r.proxy.down.duplicated
        await r.stations[0].until(n + dup)
        seqs = r.stations[0].seqs
        print(f"duplicate 0.1: {dup} of {n} duplicated")
        assert 60 < dup < 140 and len(seqs) == n + dup
        assert sorted(set(seqs)) == list(range(n))
        assert sum(seqs[j] == seqs[j - 1] for j in range(1, len(seqs))) == dup


async def rate_run(imp: Impairment, size: int, seconds: float) -> tuple[float, int, int, float]:
    """A flood at twice ``imp.rate``: (bytes/s at the station after the first 0.5 s,
    forwarded, overflow drops, max queueing delay)."""
    assert imp.rate is not None
    pps = 2 * imp.rate / size
    n = int(pps * seconds)
    async with rig(down=imp, echo=False) as r:
        await r.flood(n, pps=pps, size=size)
        down = r.proxy.links[0].down.stats
        await until(lambda: down.forwarded + down.overflow == n, what="the queue drained")
        stats = r.proxy.down
        await r.stations[0].until(stats.forwarded)
        assert stats.received == n and stats.bytes == stats.forwarded * size
        times = [t for t, _, _ in r.stations[0].got]
        window = [t for t in times if t >= times[0] + 0.5]
        rate = (len(window) - 1) * size / (window[-1] - window[0])
        return rate, stats.forwarded, stats.overflow, stats.max_queue_delay


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_rate_limit_holds_throughput_and_counts_overflow() -> None:
    imp = Impairment(rate=40_000, burst=400, queue=8000)
    rate, forwarded, overflow, queued = await rate_run(imp, size=200, seconds=3.0)
    print(
        f"rate 40000 B/s: measured {rate:.0f} B/s, {forwarded} forwarded, {overflow} "
        f"overflowed, max queueing {queued * 1e3:.0f} ms (queue 8000 B = 200 ms)"
    )
    assert abs(rate - 40_000) < 4_000
    assert overflow > forwarded * 0.7
    assert 0.15 < queued < 0.2 + 0.03


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_radio_preset_rate() -> None:
    imp = Impairment.radio(57600)
    rate, forwarded, overflow, queued = await rate_run(imp, size=100, seconds=2.5)
    print(
        f"radio(57600) = 5760 B/s: measured {rate:.0f} B/s, {forwarded} forwarded, "
        f"{overflow} overflowed, max queueing {queued * 1e3:.0f} ms"
    )
    assert abs(rate - 5760) < 576
    assert overflow > 0 and queued < 0.25 + 0.03


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_four_vehicles_at_300_per_second_all_forwarded() -> None:
    n, pairs = 300, 4
    loop = asyncio.get_running_loop()
    async with rig(n=pairs) as r:
        wall, cpu = loop.time(), time.process_time()
        await asyncio.gather(*(r.flood(n, pps=300, size=120, pair=i) for i in range(pairs)))
        for v in r.vehicles:
            await v.until(n)
        wall, cpu = loop.time() - wall, time.process_time() - cpu
        rtt = sorted(x for v in r.vehicles for x in v.latencies())
        print(
            f"4 x 300 datagrams/s both ways: {cpu / wall:.0%} of a core for proxy and ends, "
            f"round trip p50 {rtt[len(rtt) // 2] * 1e3:.2f} ms, p99 "
            f"{rtt[-len(rtt) // 100] * 1e3:.2f} ms"
        )
        # CPU and round trip are the host's figures, printed, not bars (57 ms at p99 seen on a
        # noisy VM whose median was 0.6 ms).
        assert r.proxy.down.forwarded == r.proxy.up.forwarded == n * pairs
