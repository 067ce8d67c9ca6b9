"""The UDP edge over real sockets on 127.0.0.1: batched reads, ICMP errors, closing, reading
once a tick (paced) and the station's way back from it."""

from __future__ import annotations

import asyncio
import errno
import io
import itertools
import os
import random
import socket
from pathlib import Path

import pytest
from rich.console import Console
from udp_ports import free_udp_ports
from waiting import until

from gcs.core.mission import load_mission
from gcs.mavlink import carriers, datagrams, recvmmsg, sendmmsg
from gcs.mavlink.burst import Burst, split
from gcs.mavlink.datagrams import BURST, DatagramSocket
from gcs.mavlink.link import Link
from gcs.mavlink.urls import parse_url
from gcs.station import Options, Station

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_burst_is_read_in_few_wakeups_in_order_from_each_sender() -> None:
    got: list[tuple[bytes, tuple[str, int]]] = []
    rx = await DatagramSocket.open(lambda d, a: got.append((d, a)), local=("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.bind(("127.0.0.1", 0))
        count = 200  # what a default-sized kernel buffer holds of them (about 256)
        for k in range(count):  # all queued in the kernel before the loop runs the reader
            tx.sendto(k.to_bytes(4, "little"), ("127.0.0.1", rx.port))
        await until(lambda: len(got) == count)
        assert [int.from_bytes(d, "little") for d, _ in got] == list(range(count))
        assert {a for _, a in got} == {tx.getsockname()}
        # One wake-up for a burst; one per datagram was asyncio's transport.
        assert rx.wakeups <= count // 8, rx.wakeups
    finally:
        tx.close()
        rx.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_sends_to_a_closed_port_are_counted_not_fatal() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        dead = probe.getsockname()  # closed again: nobody listens there
    got: list[bytes] = []
    out = await DatagramSocket.open(lambda d, a: got.append(d), remote=dead)
    rx = await DatagramSocket.open(lambda d, a: got.append(d), local=("127.0.0.1", 0))
    try:
        for _ in range(5):
            assert out.send(b"x")
        await until(lambda: out.errors >= 1)
        assert rx.send(b"to the other", ("127.0.0.1", rx.port))
        await until(lambda: got == [b"to the other"])
    finally:
        out.close()
        rx.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_handler_that_closes_its_socket_gets_nothing_more() -> None:
    got: list[bytes] = []

    def first_only(data: bytes, addr: tuple[str, int]) -> None:
        got.append(data)
        rx.close()

    rx = await DatagramSocket.open(first_only, local=("127.0.0.1", 0))
    sock = rx.sock
    assert sock is not None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for k in range(20):  # all in the kernel before the reader wakes: one batch
            tx.sendto(bytes([k]), ("127.0.0.1", rx.port))
        await until(lambda: sock.fileno() == -1)  # closed once the reader let go
    assert got == [b"\x00"]


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_bug_in_a_handler_is_reported_and_reading_goes_on() -> None:
    got: list[bytes] = []
    reported: list[BaseException] = []
    loop = asyncio.get_running_loop()
    loop.set_exception_handler(lambda _loop, ctx: reported.append(ctx["exception"]))

    def handler(data: bytes, addr: tuple[str, int]) -> None:
        if data == b"bug":
            raise KeyError("ours")
        got.append(data)

    rx = await DatagramSocket.open(handler, local=("127.0.0.1", 0))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for data in (b"a", b"bug", b"b"):
                tx.sendto(data, ("127.0.0.1", rx.port))
            await until(lambda: got == [b"a", b"b"])
        assert len(reported) == 1 and isinstance(reported[0], KeyError)
    finally:
        rx.close()
        loop.set_exception_handler(None)


async def barrier(tx: socket.socket) -> None:
    """Returns once a datagram sent now from ``tx`` was read by the loop: every datagram ``tx``
    sent before it to another socket of this host has been queued there by then."""
    seen = asyncio.Event()
    probe = await DatagramSocket.open(lambda d, a: seen.set(), local=("127.0.0.1", 0))
    try:
        tx.sendto(b"barrier", ("127.0.0.1", probe.port))
        async with asyncio.timeout(5):
            await seen.wait()
    finally:
        probe.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_paced_socket_is_read_only_when_told_then_on_arrival_again() -> None:
    got: list[bytes] = []
    rx = await DatagramSocket.open(lambda d, a: got.append(d), local=("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.bind(("127.0.0.1", 0))
        assert rx.can_pace and rx.buffer_datagrams > 100
        rx.pace(True)
        for k in range(50):
            tx.sendto(k.to_bytes(4, "little"), ("127.0.0.1", rx.port))
        await barrier(tx)
        assert got == []  # queued in the kernel, not read on arrival
        assert rx.read_now() == 50
        assert [int.from_bytes(d, "little") for d in got] == list(range(50))
        assert rx.read_now() == 0
        rx.pace(False)
        tx.sendto(b"again", ("127.0.0.1", rx.port))
        await until(lambda: got[-1] == b"again")
    finally:
        tx.close()
        rx.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_paced_read_takes_more_than_a_batch_in_batches(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A paced read of more than BATCH datagrams (a period's 1,880 at 254 vehicles with PX4's
    streams, against 512) takes them all, a full batch after another, then the short rest."""
    monkeypatch.setattr(datagrams, "BATCH", 16)
    monkeypatch.setattr(recvmmsg, "PER_CALL", 4)  # several recvmmsg calls to a batch, too
    sizes: list[int] = []
    rx = await DatagramSocket.open(local=("127.0.0.1", 0), on_batch=lambda b: sizes.append(len(b)))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.bind(("127.0.0.1", 0))
        rx.pace(True)
        for burst in (40, 32):  # the first 16 by recvfrom, the rest by recvmmsg
            sizes.clear()
            for k in range(burst):
                tx.sendto(k.to_bytes(4, "little"), ("127.0.0.1", rx.port))
            await barrier(tx)
            assert rx.read_now() == burst
            assert sizes == [16] * (burst // 16) + ([burst % 16] if burst % 16 else [])
        assert rx.bursts is not None
    finally:
        tx.close()
        rx.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_after_a_burst_a_socket_reads_the_same_datagrams_many_per_system_call() -> None:
    """gcs.mavlink.recvmmsg: a socket that had a burst reads with recvmmsg from then on, and
    gets what recvfrom would have, datagram for datagram: every size from empty to the largest
    UDP datagram, each with its sender's address, in order, and an ICMP error counted on the
    way, handed on as bursts whose one array holds those datagrams end to end, in as few
    system calls as that takes; a socket that gets one datagram at a time keeps recvfrom."""
    got: list[tuple[bytes, tuple[str, int]]] = []

    def take(burst: Burst) -> None:
        pairs = list(burst)
        assert burst.data.tobytes() == b"".join(d for d, _ in pairs)
        assert burst.ends.tolist() == list(itertools.accumulate(len(d) for d, _ in pairs))
        assert [burst[d] for d in range(len(burst))] == pairs
        got.extend(pairs)

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        peer = probe.getsockname()  # free again: nobody listens there yet
    rx = await DatagramSocket.open(remote=peer, on_batch=take)
    single = await DatagramSocket.open(lambda d, a: got.append((d, a)), local=("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.pace(True)
        tx.bind(peer)  # a connected socket hears its remote only
        rng = random.Random(7)
        sent: list[bytes] = []

        def burst(sizes: list[int]) -> None:
            for size in sizes:
                sent.append(rng.randbytes(size))
                tx.sendto(sent[-1], ("127.0.0.1", rx.port))

        burst([4] * BURST)  # by recvfrom, the last read so
        await barrier(tx)
        assert rx.bursts is None and rx.read_now() == BURST
        assert rx.bursts is not None
        calls, read = 0, rx.bursts.read

        def counted(limit: int) -> Burst | None:
            nonlocal calls
            calls += 1
            return read(limit)

        rx.bursts.read = counted  # type: ignore[method-assign]
        burst([rng.randrange(0, 1500) for _ in range(100)] + [0, 1, 280])
        await barrier(tx)
        assert rx.read_now() == 103
        assert calls == 2  # 64 + 39: none more to find the socket empty (a short read says so)
        burst([65507])  # the largest UDP datagram over IPv4: nothing is cut
        await barrier(tx)
        assert rx.read_now() == 1
        tx.close()
        assert rx.send(b"x")  # to nobody now: an ICMP error waits on rx
        await until(lambda: rx.read_now() == 0 and rx.errors == 1)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.bind(peer)
        burst([8] * 20)
        await barrier(tx)
        assert rx.read_now() == 20
        assert [d for d, _ in got] == sent and {a for _, a in got} == {peer}
        for k in range(2 * BURST):  # one at a time: each read on its own wake-up
            tx.sendto(b"one", ("127.0.0.1", single.port))
            await until(lambda k=k: len(got) == len(sent) + k + 1)
        assert single.bursts is None
    finally:
        tx.close()
        rx.close()
        single.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_the_station_reads_on_arrival_when_a_period_fills_half_its_buffer() -> None:
    """A paced link whose traffic a period fills half of what its kernel buffer holds (a small
    SO_RCVBUF here, Linux's default rmem_max in the field) would lose datagrams before the next
    tick: the station goes back to reading on arrival, and says so; under a quarter, it reads
    once a tick again. A backlog (what queued while the station started, or while a tick was
    held up) is a rate over the time it took to queue, not one period's traffic."""
    port = free_udp_ports(1)
    console = Console(file=io.StringIO(), width=200)
    mission = load_mission(MISSIONS / "tetrahedron.toml")
    station = Station(mission, Options(urls=[f"udpin://127.0.0.1:{port}"], live=False), console)
    link = await Link(parse_url(f"udpin://127.0.0.1:{port}"), station._on_message).open()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    period = 1.0 / station.rate_hz
    try:
        t = 100.0
        station._pace([link], t)
        carrier = link.carrier
        assert isinstance(carrier, carriers._Datagrams) and carrier.socket is not None
        sock = carrier.socket.sock
        assert sock is not None
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8192)  # Linux doubles it: 16 KiB
        capacity = carrier.socket.buffer_datagrams
        tx.bind(("127.0.0.1", 0))
        sent = 0
        for count, elapsed, paced in [
            (capacity // 4, period, True),  # a quarter a period: paced it stays
            (capacity // 2 + 1, 10 * period, True),  # over half, queued over ten periods
            (capacity // 2 + 1, period, False),  # over half in one period
            (capacity // 3, period, False),  # on arrival it stays above a quarter
            (capacity // 8, period, True),  # under a quarter: once a tick again
        ]:
            for _ in range(count):
                tx.sendto(b"\x00", ("127.0.0.1", port))
            sent += count
            await barrier(tx)
            if not carrier.socket.paced:  # read on arrival: wait until every one is in
                await until(lambda: carrier.socket.datagrams == sent)  # noqa: B023
            t += elapsed
            station._read_paced(t)
            assert station._pacing[0].paced is paced and carrier.socket.paced is paced
        text = console.file.getvalue()  # type: ignore[attr-defined]
        assert "reading them on arrival" in text and "reading them once a tick again" in text
        assert link.malformed == carrier.socket.datagrams == sent  # every one read and counted
    finally:
        tx.close()
        link.close()


def _frames(sizes: list[int], rng: random.Random) -> tuple[bytes, list[int]]:
    """Random datagrams of ``sizes`` end to end, and where each ends."""
    parts = [rng.randbytes(size) for size in sizes]
    return b"".join(parts), list(itertools.accumulate(len(p) for p in parts))


with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as _probe:
    SENDMMSG = sendmmsg.available(_probe)


def _runs(rng: random.Random) -> list[int]:
    """Datagram sizes as a tick's setpoints come (runs of one size), with runs longer than a
    send's segments, runs of one, and datagrams too large to be segments."""
    sizes = [65] * (sendmmsg.MAX_SEGMENTS + 36) + [52] * 3 + [rng.randrange(1, 300)]
    sizes += [65] * 70 + [rng.randrange(1, 300) for _ in range(20)]
    return sizes + [sendmmsg.MAX_SEGMENT_SIZE + 1] * 2 + [1500]


def _sendmsg_calls(sizes: list[int]) -> int:
    """How many sendmsg calls segments take for ``sizes``: one per run of one size, up to
    MAX_SEGMENTS a call; a datagram alone in its run, or too large, one of its own."""
    calls = 0
    for size, run in itertools.groupby(sizes):
        count = len(list(run))
        if count == 1 or size > sendmmsg.MAX_SEGMENT_SIZE:
            calls += count
        else:
            calls += -(-count // sendmmsg.MAX_SEGMENTS)
    return calls


class _Socket:
    """A real socket whose sendmsg calls are counted, and the ``fail_at``-th raises ``error``
    (what a kernel may answer: the writer's handling of it, on real datagrams)."""

    def __init__(self, sock: socket.socket, fail_at: int = 0, error: int = 0) -> None:
        self.sock, self.calls, self.fail_at, self.error = sock, 0, fail_at, error

    def sendmsg(self, *args: object) -> int:
        self.calls += 1
        if self.calls == self.fail_at:
            raise OSError(self.error, os.strerror(self.error))
        return self.sock.sendmsg(*args)  # type: ignore[arg-type]

    def fileno(self) -> int:
        return self.sock.fileno()


@pytest.mark.asyncio
@pytest.mark.timeout(30)
@pytest.mark.skipif(not SENDMMSG, reason="sendmmsg: Linux, IPv4")
@pytest.mark.parametrize("segmenting", [True, False], ids=["segments", "sendmmsg"])
async def test_a_batch_goes_in_few_calls_the_same_datagrams_in_order(
    monkeypatch: pytest.MonkeyPatch, segmenting: bool
) -> None:
    """gcs.mavlink.sendmmsg: from the writer's burst on, segments (UDP GSO: a sendmsg per run
    of one size, MAX_SEGMENTS a call; a datagram alone or too large by one of its own) or
    sendmmsg (PER_CALL a call) send what the sendto loop sends, to an address and on a
    connected socket; a batch under the burst and a host name go by the loop; a list of
    datagrams (send_all, the emulator's) goes as a batch. The receiver reads every datagram as
    its own."""
    monkeypatch.setattr(sendmmsg, "PER_CALL", 32)
    rng = random.Random(4)
    got: list[bytes] = []
    calls: list[int] = []
    send = sendmmsg.BurstWriter.send

    def counted(writer: sendmmsg.BurstWriter, data: bytes, ends: list[int]) -> tuple[int, int]:
        calls.append(len(ends))
        return send(writer, data, ends)

    monkeypatch.setattr(sendmmsg.BurstWriter, "send", counted)
    rx = await DatagramSocket.open(lambda d, a: got.append(d), local=("127.0.0.1", 0))
    tx = await DatagramSocket.open(None, local=("127.0.0.1", 0))
    out = await DatagramSocket.open(None, remote=("127.0.0.1", rx.port))
    spies = {}
    for sock in (tx, out):
        assert sock.sock is not None
        sock.writer = sendmmsg.BurstWriter(sock.sock)
        assert sock.writer.segmenting  # this kernel has UDP_SEGMENT
        sock.writer.segmenting = segmenting
        spies[sock] = _Socket(sock.sock)
        sock.writer.sock = spies[sock]  # type: ignore[assignment]
    burst = sendmmsg.SEGMENT_BURST if segmenting else sendmmsg.SEND_BURST
    to = ("127.0.0.1", rx.port)
    try:
        sent: list[bytes] = []
        for sock, addr, sizes, by_writer, as_list in (
            (tx, to, _runs(rng), True, False),
            (out, None, [1, *_runs(rng)], True, False),
            (tx, to, [rng.randrange(1, 300) for _ in range(100)], True, False),
            (tx, to, _runs(rng), True, True),
            (tx, to, [9] * 5, segmenting, False),  # under sendmmsg's burst, over segments'
            (tx, to, [9] * (burst - 1), False, False),
            (tx, to, [9] * (burst - 1), False, True),
            (tx, ("localhost", rx.port), [7] * 40, False, False),  # a name: sendto resolves it
        ):
            data, ends = _frames(sizes, rng)
            calls.clear()
            before = spies[sock].calls
            if as_list:
                assert sock.send_all(split(data, ends), addr) == len(ends)
            else:
                assert sock.send_frames(data, ends, addr) == len(ends)
            assert calls == ([len(ends)] if by_writer else [])
            made = spies[sock].calls - before
            assert made == (_sendmsg_calls(sizes) if by_writer and segmenting else 0), sizes
            sent += split(data, ends)
            total = len(sent)
            await until(lambda total=total: len(got) == total)
        assert got == sent
    finally:
        for sock in (rx, tx, out):
            sock.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
@pytest.mark.skipif(not SENDMMSG, reason="sendmmsg: Linux, IPv4")
async def test_a_kernel_without_segments_is_never_asked_for_them(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A kernel that has no UDP_SEGMENT option (before 4.18: it would ignore the control
    message and send a run as one datagram) is found out by asking the socket for the option
    (here one no kernel has): the writer sends by sendmmsg from the start."""
    monkeypatch.setattr(sendmmsg, "UDP_SEGMENT", 0x7FFF)
    got: list[bytes] = []
    rx = await DatagramSocket.open(lambda d, a: got.append(d), local=("127.0.0.1", 0))
    tx = await DatagramSocket.open(None, local=("127.0.0.1", 0))
    try:
        assert tx.sock is not None
        tx.writer = sendmmsg.BurstWriter(tx.sock)
        assert not tx.writer.segmenting and tx.writer.burst == sendmmsg.SEND_BURST  # before any
        data, ends = _frames(_runs(random.Random(2)), random.Random(3))
        assert tx.send_frames(data, ends, ("127.0.0.1", rx.port)) == len(ends)
        await until(lambda: len(got) == len(ends))
        assert got == split(data, ends)
    finally:
        rx.close()
        tx.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
@pytest.mark.skipif(not SENDMMSG, reason="sendmmsg: Linux, IPv4")
@pytest.mark.parametrize(
    ("error", "refused"), [(errno.EIO, True), (errno.EINVAL, True), (errno.EPERM, False)]
)
async def test_a_refusal_mid_batch_goes_on_by_sendmmsg_from_the_next_datagram(
    error: int, refused: bool
) -> None:
    """The third send of segments answered EIO or EINVAL (a device that cannot checksum them):
    segments go off for good, and sendmmsg sends the rest from the first datagram not sent,
    none twice, in order. Any other error (EPERM: a firewall) is counted against that run and
    segments stay on."""
    got: list[bytes] = []
    rx = await DatagramSocket.open(lambda d, a: got.append(d), local=("127.0.0.1", 0))
    tx = await DatagramSocket.open(None, local=("127.0.0.1", 0))
    assert tx.sock is not None
    tx.writer = sendmmsg.BurstWriter(tx.sock)
    tx.writer.sock = _Socket(tx.sock, fail_at=3, error=error)  # type: ignore[assignment]
    try:
        sizes = [65] * 150 + [40] * 10
        data, ends = _frames(sizes, random.Random(5))
        lost = [] if refused else split(data, ends)[128:150]  # the third call's run
        assert tx.send_frames(data, ends, ("127.0.0.1", rx.port)) == len(ends)
        assert tx.writer.segmenting == (not refused)
        assert tx.errors == (0 if refused else 1)
        expected = [d for d in split(data, ends) if d not in lost]
        await until(lambda: len(got) == len(expected))
        assert got == expected
    finally:
        rx.close()
        tx.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
@pytest.mark.skipif(not SENDMMSG, reason="sendmmsg: Linux, IPv4")
@pytest.mark.parametrize("segmenting", [True, False], ids=["segments", "sendmmsg"])
async def test_a_batch_to_a_closed_port_is_counted_not_fatal(segmenting: bool) -> None:
    """An ICMP error told on a send of segments or a sendmmsg is counted and the batch still
    goes (nobody listens: every datagram is counted as sent, as the sendto loop counts them);
    it is no refusal: segments stay on."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        dead = probe.getsockname()
    out = await DatagramSocket.open(None, remote=dead)
    out.pace(True)  # no reader: only a send can tell the error
    assert out.sock is not None
    out.writer = sendmmsg.BurstWriter(out.sock)
    out.writer.segmenting = segmenting
    try:
        data, ends = _frames([20] * 40, random.Random(1))
        assert out.send_frames(data, ends) == 40  # the first: ICMP comes back
        await until(lambda: out.send_frames(data, ends) == 40 and out.errors >= 1)
        assert out.writer.segmenting == segmenting
    finally:
        out.close()
