"""gcs.mavlink.fastcodec against pymavlink: the same chunks (frames, malformed runs, truncated
tails) and the same hot-message values, on the shared PX4 captures, on random packets and on
corrupted data."""

from __future__ import annotations

import lzma
import math
import random
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import fastcodec
from gcs.mavlink.codec import PeerCodec, carries_signature

SHARED = Path("/work/shared/px4")
FIXTURE = (
    Path(__file__).resolve().parents[1]
    / "fixtures/px4/flights/logs/line-improved-accel/flight.tlog.xz"
)
HOT_FIELDS = {
    fastcodec.LOCAL_POSITION_NED: ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"),
    fastcodec.ATTITUDE: (
        "time_boot_ms",
        *("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    ),
    fastcodec.ATTITUDE_QUATERNION: (
        "time_boot_ms",
        *("q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed"),
    ),
    # The status messages have no time: column 0 is NaN (None here).
    fastcodec.HEARTBEAT: (
        None,
        *("custom_mode", "type", "autopilot", "base_mode", "system_status", "mavlink_version"),
    ),
    fastcodec.SYS_STATUS: (
        None,
        *("onboard_control_sensors_present", "onboard_control_sensors_enabled"),
        "onboard_control_sensors_health",
    ),
    fastcodec.EXTENDED_SYS_STATE: (None, "vtol_state", "landed_state"),
}

# pymavlink's MAVLink_bad_data reasons, by the status split gives the chunk.
REASONS = {
    "Bad prefix": fastcodec.BAD_PREFIX,
    "invalid MAVLink CRC": fastcodec.BAD_CRC,
    "invalid incompat_flags": fastcodec.BAD_FLAGS,
}


def _tlog_packets(data: bytes) -> bytes:
    """The packets of a tlog, timestamps removed, back to back (read_tlog's record walk)."""
    packets = []
    i = 0
    while i + 8 + 8 <= len(data):
        start = data[i + 8]
        if start == mavlink.PROTOCOL_MARKER_V2:
            signed = data[i + 10] & mavlink.MAVLINK_IFLAG_SIGNED
            size = 12 + data[i + 9] + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
        else:
            assert start == mavlink.PROTOCOL_MARKER_V1, f"no packet at byte {i + 8}"
            size = 8 + data[i + 9]
        packets.append(data[i + 8 : i + 8 + size])
        i += 8 + size
    return b"".join(packets)


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def assert_agrees(data: bytes, peer_codec: bool = True) -> fastcodec.Frames:
    """split and hot_states give, chunk by chunk, what pymavlink's robust parser gives, and (with
    ``peer_codec``: a second parse) the error count is PeerCodec.decode's."""
    frames = fastcodec.split(data)
    hot = fastcodec.hot_states(data, frames)
    fused_frames, fused = fastcodec.decode(data)
    assert np.array_equal(frames.rows, fused_frames.rows)
    assert np.array_equal(hot.ids, fused.ids)
    assert np.array_equal(hot.values, fused.values, equal_nan=True)
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    chunks = mav.parse_buffer(data) or []
    pending = mav.buf_len()
    assert len(frames.status) == len(chunks) + (1 if pending else 0)
    assert frames.pending == pending
    if pending:
        assert frames.offset[-1] + frames.length[-1] == len(data)
    position = 0
    hot_rows = {int(row): k for k, row in enumerate(hot.frame)}
    for row, chunk in enumerate(chunks):
        status = int(frames.status[row])
        assert frames.offset[row] == position
        assert frames.length[row] == len(chunk.get_msgbuf())
        position += int(frames.length[row])
        if isinstance(chunk, mavlink.MAVLink_bad_data):
            reason = str(chunk.reason)
            assert status == next(s for text, s in REASONS.items() if reason.startswith(text))
            continue
        if isinstance(chunk, mavlink.MAVLink_unknown):
            assert status == fastcodec.UNKNOWN_ID
            continue
        assert status == fastcodec.OK
        header = chunk.get_header()
        assert (frames.msgid[row], frames.sysid[row], frames.compid[row], frames.seq[row]) == (
            header.msgId,
            header.srcSystem,
            header.srcComponent,
            header.seq,
        )
        assert bool(frames.signed[row]) == carries_signature(chunk)
        if header.msgId in HOT_FIELDS:
            k = hot_rows.pop(row)
            assert hot.kind[k] == header.msgId
            assert (hot.sysid[k], hot.compid[k]) == (header.srcSystem, header.srcComponent)
            names = HOT_FIELDS[header.msgId]
            values = hot.values[k]
            for column, name in enumerate(names):
                expected = math.nan if name is None else getattr(chunk, name)
                assert _same(values[column], expected), (name, chunk)
            assert np.isnan(values[len(names) :]).all()
    assert not hot_rows  # no hot row without its pymavlink message
    if peer_codec:
        _, errors = PeerCodec(255, 190).decode(data)
        assert frames.datagram_errors() == len(errors), errors
    return frames


def _captures() -> list[Path]:
    paths = sorted(SHARED.glob("*.tlog")) + sorted(SHARED.glob("flights/**/*.tlog*"))
    return paths


@pytest.mark.parametrize(
    "path", _captures() or [SHARED / "absent.tlog"], ids=lambda p: f"{p.parent.name}/{p.name}"
)
def test_shared_px4_captures(path: Path) -> None:
    if not path.exists():
        pytest.skip(f"{path} absent")
    raw = path.read_bytes()
    data = _tlog_packets(lzma.decompress(raw) if path.suffix == ".xz" else raw)
    frames = assert_agrees(data, peer_codec=False)  # a whole capture is not one datagram
    assert frames.malformed == 0 and frames.pending == 0
    assert len(frames.status) > 1000
    assert np.isin(frames.msgid, fastcodec.HOT_IDS).sum() > 100


def test_repo_fixture_capture() -> None:
    if not FIXTURE.exists():
        pytest.skip(f"{FIXTURE} absent")
    data = _tlog_packets(lzma.decompress(FIXTURE.read_bytes()))
    frames = assert_agrees(data, peer_codec=False)
    hot = fastcodec.hot_states(data, frames)
    assert set(hot.kind.tolist()) == set(fastcodec.HOT_IDS)


def _random_message(rng: random.Random) -> mavlink.MAVLink_message:
    def f() -> float:
        # Zeros now and then, so MAVLink 2 trims the payload's trailing bytes.
        return (
            0.0
            if rng.random() < 0.3
            else struct.unpack("<f", struct.pack("<f", rng.uniform(-1e3, 1e3)))[0]
        )

    t = rng.choice([0, rng.randrange(2**32)])
    choice = rng.randrange(7)
    if choice == 0:
        return mavlink.MAVLink_local_position_ned_message(t, *(f() for _ in range(6)))
    if choice == 1:
        return mavlink.MAVLink_attitude_message(t, *(f() for _ in range(6)))
    if choice == 2:
        offset = [f() for _ in range(4)] if rng.random() < 0.5 else [0.0] * 4
        return mavlink.MAVLink_attitude_quaternion_message(t, *(f() for _ in range(7)), offset)
    if choice == 3:
        mode = rng.choice([0, 2**32 - 1, rng.randrange(2**32)])
        small = [rng.choice([0, 255, rng.randrange(256)]) for _ in range(5)]  # 0s: trimmed
        return mavlink.MAVLink_heartbeat_message(*small[:3], mode, *small[3:])
    if choice == 4:  # words high and low (0 and 2**32 - 1: float64 holds them exactly)
        words = [rng.choice([0, 2**32 - 1, rng.randrange(2**32)]) for _ in range(3)]
        rest = [rng.randrange(2**16) for _ in range(2)] + [rng.randrange(-(2**15), 2**15)]
        return mavlink.MAVLink_sys_status_message(*words, *rest, -1, *[0] * 5, 0, 0, 0)
    if choice == 5:
        return mavlink.MAVLink_extended_sys_state_message(rng.randrange(5), rng.randrange(5))
    return mavlink.MAVLink_statustext_message(6, b"fastcodec %d" % rng.randrange(1000))


def _random_buffer(rng: random.Random, count: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=rng.randrange(1, 255), srcComponent=1)
    packets = []
    for _ in range(count):
        mav.srcSystem = rng.randrange(1, 255)
        packets.append(bytes(_random_message(rng).pack(mav, force_mavlink1=rng.random() < 0.3)))
        mav.seq = (mav.seq + 1) % 256
    return b"".join(packets)


def test_random_valid_packets() -> None:
    rng = random.Random(12)
    trimmed: Counter[int] = Counter()
    for _ in range(200):
        data = _random_buffer(rng, rng.randrange(1, 12))
        frames = assert_agrees(data)
        assert (frames.status == fastcodec.OK).all()
        full = {30: 28, 31: 48, 32: 28, 0: 9, 1: 43, 245: 2}
        for row in np.flatnonzero(np.isin(frames.msgid, fastcodec.HOT_IDS)):
            payload = frames.length[row] - (12 if data[frames.offset[row]] == 0xFD else 8)
            trimmed[int(frames.msgid[row])] += payload < full[int(frames.msgid[row])]
    # MAVLink 2's trimmed payloads were exercised, for every hot message
    assert all(trimmed[msgid] >= 5 for msgid in fastcodec.HOT_IDS), trimmed


def test_signed_frames_reported_signed() -> None:
    codec = PeerCodec(7, 1, signing_key=bytes(range(32)))
    msg = mavlink.MAVLink_local_position_ned_message(10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    data = codec.encode(msg) + PeerCodec(7, 1).encode(msg)
    frames = assert_agrees(data)
    assert frames.signed.tolist() == [1, 0]
    assert (frames.status == fastcodec.OK).all()
    hot = fastcodec.hot_states(data, frames)
    assert hot.values[:, :4].tolist() == [[10.0, 1.0, 2.0, 3.0]] * 2


def test_corrupted_frames() -> None:
    rng = random.Random(7)
    counts = {"crc": 0, "cut": 0, "length": 0, "garbage": 0, "flags": 0}
    for _ in range(300):
        good = [
            bytes(_random_message(rng).pack(mavlink.MAVLink(None, 1, 1)))
            for _ in range(rng.randrange(2, 6))
        ]
        packets = list(good)
        k = rng.randrange(len(packets))
        frame = bytearray(packets[k])
        kind = rng.choice(sorted(counts))
        if kind == "crc":
            bit = rng.randrange(8 * (len(frame) - 1)) + 8  # anything after the magic byte
            frame[bit // 8] ^= 1 << (bit % 8)
        elif kind == "cut":
            frame = frame[: rng.randrange(1, len(frame))]
        elif kind == "length":
            frame[1] = (frame[1] + rng.randrange(1, 255)) % 256
        elif kind == "flags":
            frame[2] |= 0x02
        else:
            frame = bytearray(rng.randbytes(rng.randrange(1, 20))) + frame
        packets[k] = bytes(frame)
        data = b"".join(packets)
        frames = assert_agrees(data)
        # Rejected, or (a corrupted message id) a message pymavlink does not know either.
        assert frames.datagram_errors() >= 1 or (frames.status == fastcodec.UNKNOWN_ID).any()
        counts[kind] += 1
        if kind == "garbage" and not any(b in (0xFD, 0xFE) for b in data[: -len(good[k])]):
            # Garbage without a magic byte is one malformed run; every frame is still found.
            assert frames.malformed == 1
            assert (frames.status == fastcodec.OK).sum() == len(good)
        if kind == "crc" and frame[1] == good[k][1] and frame[2] == good[k][2]:
            # Same length and flags: the corrupted frame is one bad chunk, the others intact.
            assert (frames.status == fastcodec.OK).sum() == len(good) - 1
    assert min(counts.values()) > 20


def test_garbage_between_frames_counted() -> None:
    mav = mavlink.MAVLink(None, 1, 1)
    a = bytes(mavlink.MAVLink_attitude_message(1, 0.5, 0, 0, 0, 0, 0).pack(mav))
    b = bytes(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav))
    data = b"\x00\x01" + a + b"junk" + b + b"\x02" + a + a[:5]
    frames = assert_agrees(data)
    ok, bad, cut = fastcodec.OK, fastcodec.BAD_PREFIX, fastcodec.TRUNCATED
    assert frames.status.tolist() == [bad, ok, bad, ok, bad, ok, cut]
    assert frames.malformed == 3 and frames.pending == 5
    assert frames.datagram_errors() == 3
    assert fastcodec.split(a + a[:5]).datagram_errors() == 1  # PeerCodec: truncated packet


def test_unknown_message_id() -> None:
    frame = bytearray(
        mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mavlink.MAVLink(None))
    )
    frame[7:10] = (60000).to_bytes(3, "little")  # no such message in common
    frames = assert_agrees(bytes(frame))
    assert frames.status.tolist() == [fastcodec.UNKNOWN_ID]
    assert frames.msgid.tolist() == [60000]


def test_empty_and_tiny() -> None:
    for data in (b"", b"\xfd", b"\xfe\x09", b"\x00"):
        assert_agrees(data)
    assert len(fastcodec.split(b"").status) == 0
    assert fastcodec.hot_states(b"", fastcodec.split(b"")).values.shape == (0, 8)


def test_crc_table() -> None:
    assert fastcodec.CRC_EXTRA[0] == mavlink.MAVLink_heartbeat_message.crc_extra
    assert fastcodec.CRC_EXTRA[32] == 185
    assert (fastcodec.CRC_EXTRA >= 0).sum() == len(mavlink.mavlink_map)


def test_payloads_agree_with_pymavlink_field_by_field() -> None:
    """payloads() reads any message as pymavlink does: every field of random
    SET_POSITION_TARGET_LOCAL_NED, SET_ATTITUDE_TARGET (an array field) and STATUSTEXT (a
    string), MAVLink 1 and 2 (trimmed trailing zeros), signed frames included; message() of a
    row is pymavlink's message again."""
    rng = random.Random(5)
    parser = mavlink.MAVLink(None)
    signer = PeerCodec(9, 1, signing_key=bytes(range(32)))
    trimmed = 0

    def f() -> float:
        return (
            0.0
            if rng.random() < 0.4
            else struct.unpack("<f", struct.pack("<f", rng.uniform(-1e3, 1e3)))[0]
        )

    for _ in range(300):
        kind = rng.randrange(3)
        if kind == 0:
            mask, frame = rng.randrange(2**16), rng.choice([1, 8, 7])
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                rng.randrange(2**32), rng.randrange(256), 1, frame, mask, *(f() for _ in range(11))
            )
        elif kind == 1:
            msg = mavlink.MAVLink_set_attitude_target_message(
                rng.randrange(2**32),
                3,
                1,
                rng.randrange(256),
                [f() for _ in range(4)],
                f(),
                f(),
                f(),
                f(),
            )
        else:
            msg = mavlink.MAVLink_statustext_message(6, b"payload %d" % rng.randrange(1000))
        signed = rng.random() < 0.2
        if signed:
            data = signer.encode(msg)
        else:
            mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            data = bytes(msg.pack(mav, force_mavlink1=rng.random() < 0.3))
        frames = fastcodec.split(data)
        assert frames.status.tolist() == [fastcodec.OK] and frames.signed.tolist() == [signed]
        msgid = msg.get_msgId()
        rows = fastcodec.payloads(data, frames, np.array([0]), msgid)
        want = parser.decode(bytearray(data)) if not signed else msg
        for name in msg.get_fieldnames():
            got = rows[0][name]
            expected = getattr(want, name)
            if isinstance(expected, list):
                assert [float(x) for x in got] == [float(x) for x in expected], name
            elif isinstance(expected, (bytes, str)):
                text = expected.encode() if isinstance(expected, str) else expected
                assert bytes(got).rstrip(b"\0") == text.rstrip(b"\0"), name
            else:
                assert float(got) == float(expected), name
        again = fastcodec.message(msgid, rows[0])
        assert again.get_type() == msg.get_type()
        if kind == 0:  # numbers only: the same message, field for field
            assert again.to_dict() == want.to_dict()
        full = rows.dtype.itemsize
        trimmed += int(frames.length[0]) - (12 if data[0] == 0xFD else 8) - 13 * signed < full
    assert trimmed > 50  # MAVLink 2's trimmed payloads were exercised


def test_payload_dtype_is_every_message_s_wire_layout() -> None:
    for msgid, cls in mavlink.mavlink_map.items():
        dtype = fastcodec.payload_dtype(msgid)
        assert dtype.itemsize == cls.unpacker.size
        assert dtype.names == tuple(cls.ordered_fieldnames)
