"""The fleet's setpoints framed in one compiled call (gcs.mavlink.packer): byte for byte what
pymavlink packs, for the setpoint messages and for messages with arrays, text and extensions;
and a batch sent over real UDP on 127.0.0.1 reaching pymavlink, and the tlog, as messages."""

from __future__ import annotations

import asyncio
import math
import socket
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink
from test_gcs_link import KEY, tlog_messages
from udp_ports import free_udp_ports

from gcs import setpoints
from gcs.mavlink import packer, sendmmsg
from gcs.mavlink.codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, PeerCodec, Tlog
from gcs.mavlink.link import Link
from gcs.mavlink.urls import parse_url

# The setpoints the station sends, and messages that exercise the layout: arrays
# (ATTITUDE_TARGET's q, BATTERY_STATUS's voltages), text (PARAM_SET), an extension field
# (BATTERY_STATUS's), 64-bit and signed fields (SYSTEM_TIME, GLOBAL_POSITION_INT).
MESSAGES = [
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    mavlink.MAVLINK_MSG_ID_PARAM_SET,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
]


def random_rows(msgid: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` payloads of random bytes, with runs of zeros at the end (MAVLink 2 trims them) and
    floats kept finite (pymavlink's struct packs a NaN with other bits)."""
    out = packer.rows(msgid, n)
    raw = out.view(np.uint8).reshape(n, -1)
    raw[:] = rng.integers(0, 256, raw.shape, dtype=np.uint8)
    for name in out.dtype.names or ():
        kind = out.dtype[name].base.kind
        if kind == "f":
            out[name] = rng.uniform(-1e3, 1e3, out[name].shape)
        elif kind == "S":
            out[name] = [b"MPC_THR_HOVER"[: rng.integers(0, 14)] for _ in range(n)]
    for k in range(n):
        zeros = int(rng.integers(0, raw.shape[1] + 1))
        raw[k, raw.shape[1] - zeros :] = 0
    return out


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    msgid=st.sampled_from(MESSAGES),
    n=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    first_seq=st.integers(0, 255),
)
def test_frames_are_what_pymavlink_packs(msgid: int, n: int, seed: int, first_seq: int) -> None:
    batch = packer.Batch(msgid, random_rows(msgid, n, np.random.default_rng(seed)))
    seqs = [(first_seq + k) % 256 for k in range(n)]
    data, ends = packer.frames(batch, seqs, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    mav = mavlink.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    expected = []
    for msg, seq in zip(packer.messages(batch), seqs, strict=True):
        mav.seq = seq
        expected.append(bytes(msg.pack(mav)))
    assert packer.packets(batch, seqs, GCS_SYSTEM_ID, GCS_COMPONENT_ID) == expected
    assert data == b"".join(expected) and ends == list(np.cumsum([len(e) for e in expected]))
    # And back: pymavlink decodes every frame to the row it came from.
    for packet, row in zip(expected, batch.rows, strict=True):
        decoded = mavlink.MAVLink(None).decode(bytearray(packet))
        assert packer.batch_of(decoded).rows.tobytes() == row.tobytes()


def test_a_refused_value_is_judged_as_float32_carries_it() -> None:
    """A double beyond float32's range is what the wire would carry: infinite, refused."""
    msg = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 1e39)
    assert setpoints.refusal(msg) == "non-finite attitude setpoint"
    assert math.isinf(packer.batch_of(msg).rows["thrust"][0])


@pytest.mark.asyncio
@pytest.mark.timeout(30)
@pytest.mark.parametrize("signed", [False, True])
async def test_a_batch_over_udp_arrives_as_messages_in_order(tmp_path: Path, signed: bool) -> None:
    """Link.send_batch: one datagram per row to its address, sequence numbers per peer going
    on from the link's other packets, every packet in the tlog; a signing link signs each."""
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx_a,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx_b,
    ):
        for rx in (rx_a, rx_b):
            rx.bind(("127.0.0.1", 0))
            rx.setblocking(False)
        a, b = rx_a.getsockname(), rx_b.getsockname()
        tlog = Tlog(tmp_path / "out.tlog")
        link = await Link(
            parse_url(f"udpin://127.0.0.1:{free_udp_ports(1)}"),
            lambda *_: None,
            tlog=tlog,
            signing_key=KEY if signed else None,
        ).open()
        try:
            link.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), a)  # seq 0 to a
            batch = setpoints.hold("acceleration", [1, 2, 3], 1234, 0.5)
            assert link.send_batch(batch, [a, b, a]) == 3
            loop = asyncio.get_running_loop()
            async with asyncio.timeout(5):
                got = {
                    a: [await loop.sock_recv(rx_a, 512) for _ in range(3)],
                    b: [await loop.sock_recv(rx_b, 512)],
                }
        finally:
            link.close()
            tlog.close()
    assert link.sent == 4
    decoded = {}
    for addr, packets in got.items():  # each peer checks its own stream of signatures
        peer = PeerCodec(1, 1, KEY if signed else None)
        decoded[addr] = [peer.decode(d)[0][0] for d in packets]
    assert [m.get_seq() for m in decoded[a]] == [0, 1, 2]  # the heartbeat's, then the batch's
    assert [m.get_seq() for m in decoded[b]] == [0]
    assert [m.target_system for m in decoded[a][1:]] == [1, 3]
    assert all(m.type_mask == 2111 and m.time_boot_ms == 1234 for m in decoded[a][1:])
    assert (decoded[a][1].get_signed() if signed else False) == signed
    logged = tlog_messages(tmp_path / "out.tlog")
    assert [m.get_type() for m in logged].count("SET_POSITION_TARGET_LOCAL_NED") == 3


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_a_large_batch_to_one_address_arrives_whole_and_is_logged(tmp_path: Path) -> None:
    """A tick's setpoints for a fleet behind one address (a router, a shared port): one
    datagram a row in order, sequence numbers going on, each in the tlog (gcs.mavlink.sendmmsg
    sends them as segments, or by sendmmsg, where it can)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.setblocking(False)
        tlog = Tlog(tmp_path / "out.tlog")
        link = await Link(
            parse_url(f"udpin://127.0.0.1:{free_udp_ports(1)}"), lambda *_: None, tlog=tlog
        ).open()
        n = 3 * sendmmsg.SEND_BURST
        try:
            batch = setpoints.hold("acceleration", list(range(1, n + 1)), 77, 0.5)
            assert link.send_batch(batch, [rx.getsockname()] * n) == n
            loop = asyncio.get_running_loop()
            async with asyncio.timeout(5):
                got = [await loop.sock_recv(rx, 512) for _ in range(n)]
            by_writer = link.carrier.socket.writer is not None  # type: ignore[attr-defined]
            assert by_writer == sendmmsg.available(rx)
        finally:
            link.close()
            tlog.close()
    peer = PeerCodec(1, 1, None)
    decoded = [peer.decode(d)[0][0] for d in got]
    assert [m.get_seq() for m in decoded] == list(range(n))
    assert [m.target_system for m in decoded] == list(range(1, n + 1))
    logged = tlog_messages(tmp_path / "out.tlog")
    assert [m.target_system for m in logged] == list(range(1, n + 1))
