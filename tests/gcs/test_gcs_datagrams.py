"""The UDP edge over real sockets on 127.0.0.1: batched reads, ICMP errors, closing."""

from __future__ import annotations

import asyncio
import socket

import pytest

from gcs.mavlink.datagrams import DatagramSocket


async def until(condition: object, seconds: float = 5.0) -> None:
    async with asyncio.timeout(seconds):
        while not condition():  # type: ignore[operator]
            await asyncio.sleep(0.001)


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
