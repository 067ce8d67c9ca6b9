"""A compiled MAVLink frame splitter and hot-message decoder: pure, sans-I/O, numpy in and out.

:func:`split` cuts one datagram (or one stream read) into the chunks pymavlink's robust parser
(:class:`gcs.mavlink.codec.PeerCodec`) would return, in the same order and with the same
boundaries, without building a message object per packet; :func:`hot_states` then reads the few
messages the station uses at rate straight into one float array. Everything else (commands,
parameters, status text) still goes through pymavlink.

Standards and equations:

* MAVLink 1 and 2 serialization (mavlink.io/en/guide/serialization.html). A MAVLink 2 frame is
  ``0xFD len incompat compat seq sysid compid msgid[3, little-endian] payload[len] crc[2]``, plus
  a 13-byte signature when ``incompat & 0x01`` (MAVLINK_IFLAG_SIGNED); a MAVLink 1 frame is
  ``0xFE len seq sysid compid msgid payload[len] crc[2]``. Any other incompat flag makes the frame
  invalid. Fields are little-endian, ordered by type size; MAVLink 2 trims a payload's trailing
  zero bytes, so a payload is zero-padded to its full length before it is read.
* The checksum is X.25 CRC-16 (CRC-16/MCRF4XX: polynomial 0x1021 reflected, initial 0xFFFF, no
  final XOR) over the frame after its magic byte up to the checksum, then the message's
  ``crc_extra`` byte (a hash of its definition): from pymavlink's dialect
  ``pymavlink.dialects.v20.common`` (``mavlink_map[msgid].crc_extra``), tabled once at import.

Scanning follows pymavlink 2.4.50's robust parsing exactly, so the counts agree with
:meth:`PeerCodec.decode`: a run of bytes that do not start a frame is one :data:`BAD_PREFIX`
chunk; a magic byte starts a candidate whose length is read from its header and which is consumed
whole whether or not it checks out (:data:`BAD_CRC`, :data:`BAD_FLAGS`), so a corrupted length
byte desynchronises the scan just as it does pymavlink's; a message id the dialect does not define
is :data:`UNKNOWN_ID` (its checksum cannot be checked, pymavlink returns it as MAVLink_unknown, not
as an error); a candidate running past the end of the data is :data:`TRUNCATED` (the last chunk).
Over a datagram, :meth:`PeerCodec.decode` counts as errors the BAD_* chunks, plus one truncated
packet when there are no other errors and a TRUNCATED chunk ends the data; over a stream the
caller keeps the TRUNCATED chunk's bytes and puts them in front of the next read. (pymavlink
can still refuse an OK frame of a message with text or enum fields when it builds the message
object; the hot messages hold numbers only.)

API::

    frames = split(data)            # Frames: rows (8, chunks) int64, one column per chunk
    hot = hot_states(data, frames)  # HotStates: ids (k, 4) int64, values (k, 8) float64
    frames, hot = decode(data)      # both in one compiled call (the cheapest per datagram)
    found = decode_datagrams(data, ends)  # a burst of datagrams end to end, in one call
    rows = payloads(data, frames, chunks, msgid)  # any message's fields, one row per frame

:func:`payloads` reads the frames of one message straight into a numpy structured array laid
out as the wire payload (pymavlink's struct format, little-endian, packed), for a receiver that
takes a message at rate (the emulator's setpoints) without a message object per frame.

``HotStates.values[:, 0]`` is time_boot_ms; columns 1-7 are, per ``kind`` (the message id):
LOCAL_POSITION_NED (32) x, y, z, vx, vy, vz, NaN; ATTITUDE (30) roll, pitch, yaw, rollspeed,
pitchspeed, yawspeed, NaN; ATTITUDE_QUATERNION (31) q1, q2, q3, q4, rollspeed, pitchspeed,
yawspeed (its extension repr_offset_q is not read). Values are the float32 fields as float64,
bit for bit what pymavlink gives.

The status messages are hot too, the ones a vehicle's handler takes one by one
(:data:`STATUS_IDS`): PX4 streams its two health messages at 5 Hz and its HEARTBEAT at 1 Hz,
and through pymavlink 254 vehicles' health alone took 1.4 ms of every tick. They have no
time_boot_ms: NaN in column 0 and in the columns not named. HEARTBEAT (0) ``values[:, 1:7]``
custom_mode, type, autopilot, base_mode, system_status, mavlink_version; SYS_STATUS (1)
``values[:, 1:4]`` onboard_control_sensors_present, _enabled, _health; EXTENDED_SYS_STATE (245)
``values[:, 1:3]`` vtol_state, landed_state. Integer fields are exact in float64.

Nothing here checks signatures. A signed frame is reported as signed (``Frames.signed``) and its
values must not be used before the frame has passed pymavlink's signing check
(:class:`gcs.mavlink.codec.PeerCodec` with the key); without a key the station takes signed frames
unchecked, as pymavlink does.
"""

from __future__ import annotations

import functools
import re
import sys
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core.jit import jit
from gcs.mavlink.burst import readonly

# Chunk status (Frames.status); the malformed ones (pymavlink's MAVLink_bad_data) are the last.
OK = 0  # a frame of a known message whose checksum is right
UNKNOWN_ID = 1  # a frame of a message id the dialect does not define (pymavlink: MAVLink_unknown)
TRUNCATED = 2  # the end of the data: a frame begun but not complete (pymavlink: pending bytes)
BAD_CRC = 3  # a frame of a known message whose checksum is wrong (pymavlink: bad data)
BAD_PREFIX = 4  # a run of bytes that do not start a frame (pymavlink: bad data "Bad prefix")
BAD_FLAGS = 5  # a MAVLink 2 frame with an incompat flag other than signed (pymavlink: bad data)

# The statuses pymavlink reports as MAVLink_bad_data (PeerCodec.decode's errors).
MALFORMED = (BAD_CRC, BAD_PREFIX, BAD_FLAGS)

LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # 32
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE  # 30
ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION  # 31
STATE_IDS = (LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION)
assert sorted(STATE_IDS) == list(range(ATTITUDE, LOCAL_POSITION_NED + 1))  # see _is_hot
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT  # 0
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS  # 1
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE  # 245
# The hot messages a vehicle's handler takes one by one (a few a tick), not the state table.
STATUS_IDS = (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE)
HOT_IDS = STATE_IDS + STATUS_IDS

_MAGIC_V1 = 0xFE
_MAGIC_V2 = 0xFD
_SIGNATURE_LEN = 13
# Bytes of payload read per hot message: time_boot_ms (uint32) then seven float32 fields.
_HOT_WIDTH = 32


def _crc_extra_table() -> np.ndarray:
    """crc_extra by message id for every message of the dialect; -1 for ids it does not define."""
    table = np.full(max(mavlink.mavlink_map) + 1, -1, dtype=np.int64)
    for msgid, cls in mavlink.mavlink_map.items():
        table[msgid] = cls.crc_extra
    return table


CRC_EXTRA = _crc_extra_table()
CRC_EXTRA.setflags(write=False)

# The hot decoder reads little-endian fields through native-order views.
assert sys.byteorder == "little", "gcs.mavlink.fastcodec needs a little-endian host"


class Frames(NamedTuple):
    """The chunks of one datagram or read, in order: ``rows`` is (8, chunks) int64, one column
    per chunk, its rows named by the properties below (views, no copy).

    ``offset``/``length`` locate a chunk in the data; msgid, sysid, compid and seq come from the
    header of a frame (-1 for :data:`BAD_PREFIX` and for :data:`TRUNCATED` chunks shorter than
    their header); ``signed`` is the MAVLink 2 signed flag, 0 or 1 (unchecked); ``status`` is one
    of :data:`OK`, :data:`UNKNOWN_ID`, :data:`TRUNCATED`, :data:`BAD_CRC`, :data:`BAD_PREFIX`,
    :data:`BAD_FLAGS`.
    """

    rows: np.ndarray

    @property
    def offset(self) -> np.ndarray:
        return self.rows[0]

    @property
    def length(self) -> np.ndarray:
        return self.rows[1]

    @property
    def msgid(self) -> np.ndarray:
        return self.rows[2]

    @property
    def sysid(self) -> np.ndarray:
        return self.rows[3]

    @property
    def compid(self) -> np.ndarray:
        return self.rows[4]

    @property
    def seq(self) -> np.ndarray:
        return self.rows[5]

    @property
    def signed(self) -> np.ndarray:
        return self.rows[6]

    @property
    def status(self) -> np.ndarray:
        return self.rows[7]

    @property
    def malformed(self) -> int:
        """How many chunks pymavlink would report as MAVLink_bad_data."""
        return int(np.count_nonzero(self.rows[7] >= BAD_CRC))

    @property
    def pending(self) -> int:
        """Bytes of a frame begun at the end of the data but not complete (0 if none)."""
        rows = self.rows
        if rows.shape[1] and rows[7, -1] == TRUNCATED:
            return int(rows[1, -1])
        return 0

    def datagram_errors(self) -> int:
        """How many errors :meth:`gcs.mavlink.codec.PeerCodec.decode` (without a key, one
        datagram) reports for this data: the malformed chunks, or one truncated packet if there
        are none and the data ends inside a frame."""
        bad = self.malformed
        return bad if bad or not self.pending else 1


class HotStates(NamedTuple):
    """The valid (:data:`OK`) hot frames of one datagram or read, in order, one row each:
    ``ids`` (k, 4) int64 and ``values`` (k, 8) float64 (laid out in the module docstring)."""

    ids: np.ndarray  # frame (column in Frames.rows), kind (message id), sysid, compid
    values: np.ndarray

    def select(self, rows: np.ndarray) -> HotStates:
        """The rows ``rows`` (a mask or indices), in order."""
        return HotStates(self.ids[rows], self.values[rows])

    @property
    def frame(self) -> np.ndarray:
        return self.ids[:, 0]

    @property
    def kind(self) -> np.ndarray:
        return self.ids[:, 1]

    @property
    def sysid(self) -> np.ndarray:
        return self.ids[:, 2]

    @property
    def compid(self) -> np.ndarray:
        return self.ids[:, 3]


@jit
def _x25(buf: np.ndarray, start: int, stop: int, extra: int) -> int:
    """X.25 CRC-16 (MCRF4XX) of buf[start:stop] then the byte ``extra``."""
    crc = 0xFFFF
    for i in range(start, stop + 1):
        b = int(buf[i]) if i < stop else extra
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@jit
def _split(buf: np.ndarray, crc_extra: np.ndarray) -> np.ndarray:
    """(8, chunks) int64: offset, length, msgid, sysid, compid, seq, signed, status per chunk."""
    n = buf.shape[0]
    # A chunk that is not the last is a frame candidate of at least 8 bytes or a prefix run of
    # at least 1, and two prefix runs are never adjacent: at most 2 chunks per 9 bytes, + 1.
    out = np.full((8, 2 * (n // 9) + 3), -1, dtype=np.int64)
    rows = 0
    i = 0
    while i < n:
        b = buf[i]
        out[0, rows] = i
        out[6, rows] = 0
        if b != _MAGIC_V1 and b != _MAGIC_V2:
            j = i + 1
            while j < n and buf[j] != _MAGIC_V1 and buf[j] != _MAGIC_V2:
                j += 1
            out[1, rows] = j - i
            out[7, rows] = BAD_PREFIX
            rows += 1
            i = j
            continue
        if n - i < 3:
            out[1, rows] = n - i
            out[7, rows] = TRUNCATED
            rows += 1
            break
        plen = int(buf[i + 1])
        flags = 0
        if b == _MAGIC_V2:
            header = 10
            flags = int(buf[i + 2])
            signed = flags & 1
            total = header + plen + 2 + (_SIGNATURE_LEN if signed else 0)
        else:
            header = 6
            signed = 0
            total = header + plen + 2
        out[6, rows] = signed
        if n - i >= header:
            if b == _MAGIC_V2:
                out[2, rows] = int(buf[i + 7]) | (int(buf[i + 8]) << 8) | (int(buf[i + 9]) << 16)
                out[5, rows] = buf[i + 4]
                out[3, rows] = buf[i + 5]
                out[4, rows] = buf[i + 6]
            else:
                out[2, rows] = buf[i + 5]
                out[5, rows] = buf[i + 2]
                out[3, rows] = buf[i + 3]
                out[4, rows] = buf[i + 4]
        if n - i < total:
            out[1, rows] = n - i
            out[7, rows] = TRUNCATED
            rows += 1
            break
        out[1, rows] = total
        if b == _MAGIC_V2 and (flags & ~1) != 0:
            status = BAD_FLAGS
        else:
            msgid = out[2, rows]
            extra = crc_extra[msgid] if msgid < crc_extra.shape[0] else -1
            if extra < 0:
                status = UNKNOWN_ID
            else:
                end = i + header + plen
                crc = int(buf[end]) | (int(buf[end + 1]) << 8)
                status = OK if _x25(buf, i + 1, end, extra) == crc else BAD_CRC
        out[7, rows] = status
        rows += 1
        i += total
    return out[:, :rows]


@jit
def _is_hot(msgid: int) -> bool:
    # 30, 31, 32: the state ids are consecutive
    return ATTITUDE <= msgid <= LOCAL_POSITION_NED or msgid in (
        HEARTBEAT,
        SYS_STATUS,
        EXTENDED_SYS_STATE,
    )


def is_state(kinds: np.ndarray) -> np.ndarray:
    """Which of a burst's hot rows (message ids ``kinds``) are states (:data:`STATE_IDS`), the
    rest status (:data:`STATUS_IDS`): two comparisons, where np.isin took 5-10 us a burst."""
    return (kinds >= ATTITUDE) & (kinds <= LOCAL_POSITION_NED)


@jit
def _hot(buf: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The OK hot frames of ``rows`` (:func:`_split`'s): (h, 4) int64 frame, msgid, sysid,
    compid; (h, 8) float64 time_boot_ms and seven float32 fields (NaN past a message's six),
    or for the status messages NaN, their integer fields, NaN (the module's text)."""
    k = rows.shape[1]
    h = 0
    for r in range(k):
        if rows[7, r] == OK and _is_hot(rows[2, r]):
            h += 1
    index = np.empty((h, 4), dtype=np.int64)
    values = np.empty((h, 8))
    scratch = np.zeros(_HOT_WIDTH, dtype=np.uint8)
    words = scratch.view(np.uint32)  # little-endian host: see the check at import
    floats = scratch.view(np.float32)
    j = 0
    for r in range(k):
        msgid = rows[2, r]
        if rows[7, r] != OK or not _is_hot(msgid):
            continue
        index[j, 0] = r
        index[j, 1] = msgid
        index[j, 2] = rows[3, r]
        index[j, 3] = rows[4, r]
        start = rows[0, r]
        first = start + (10 if buf[start] == _MAGIC_V2 else 6)
        stop = start + rows[1, r] - 2 - (_SIGNATURE_LEN if rows[6, r] else 0)
        m = min(stop - first, _HOT_WIDTH)
        for c in range(m):
            scratch[c] = buf[first + c]
        for c in range(m, _HOT_WIDTH):  # MAVLink 2 trims trailing zeros: pad them back
            scratch[c] = 0
        if msgid == HEARTBEAT:  # custom_mode (uint32), then five uint8
            values[j, :] = np.nan
            values[j, 1] = words[0]
            for c in range(5):
                values[j, 2 + c] = scratch[4 + c]
        elif msgid == SYS_STATUS:  # three uint32 words first: present, enabled, health
            values[j, :] = np.nan
            for c in range(3):
                values[j, 1 + c] = words[c]
        elif msgid == EXTENDED_SYS_STATE:  # vtol_state, landed_state (uint8)
            values[j, :] = np.nan
            values[j, 1] = scratch[0]
            values[j, 2] = scratch[1]
        else:
            values[j, 0] = words[0]
            for c in range(1, 8):
                values[j, c] = floats[c]
            if msgid != ATTITUDE_QUATERNION:
                values[j, 7] = np.nan
        j += 1
    return index, values


@jit
def _decode(buf: np.ndarray, crc_extra: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = _split(buf, crc_extra)
    index, values = _hot(buf, rows)
    return rows, index, values


@jit
def _decode_datagrams(
    buf: np.ndarray, ends: np.ndarray, crc_extra: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_decode` of each datagram ``buf[ends[d - 1]:ends[d]]`` on its own, in one call:
    (9, chunks) rows (offsets into ``buf``, row 8 the datagram), clean (D,), hot index, values."""
    count = ends.shape[0]
    out = np.full((9, 2 * (buf.shape[0] // 9) + 3 * count), -1, dtype=np.int64)  # as _split's
    clean = np.ones(count, dtype=np.bool_)
    rows = 0
    start = 0
    for d in range(count):
        stop = ends[d]
        part = _split(buf[start:stop], crc_extra)
        chunks = part.shape[1]
        clean[d] = chunks > 0
        for r in range(chunks):
            for c in range(8):
                out[c, rows + r] = part[c, r]
            out[0, rows + r] += start
            out[8, rows + r] = d
            if part[7, r] != OK or part[6, r] != 0:
                clean[d] = False
        rows += chunks
        start = stop
    found = out[:, :rows]
    index, values = _hot(buf, found)
    return found, clean, index, values


class Datagrams(NamedTuple):
    """:func:`decode_datagrams` of a burst: the chunks of every datagram, offsets into the
    datagrams joined end to end; which datagram each chunk is from; whether each datagram is
    *clean* (at least one chunk, every one an :data:`OK`, unsigned frame); the hot states."""

    frames: Frames
    datagram: np.ndarray  # (chunks,) int64
    clean: np.ndarray  # (datagrams,) bool
    hot: HotStates


def decode_datagrams(data: np.ndarray, ends: np.ndarray) -> Datagrams:
    """The :class:`Datagrams` of datagram ``d`` being ``data[ends[d - 1]:ends[d]]`` (uint8, end
    to end as a socket read them: gcs.mavlink.burst.Burst): each one split as :func:`decode`
    would split it alone (a frame never spans two), the whole burst in one compiled call;
    offsets are into ``data``."""
    rows, clean, index, values = _decode_datagrams(_as_array(data), ends, CRC_EXTRA)
    return Datagrams(Frames(rows[:8]), rows[8], clean, HotStates(index, values))


def warm_up() -> None:
    """Compile :func:`decode_datagrams` now (seconds on a cold cache), not on a vehicle's time,
    for the read-only array every :class:`gcs.mavlink.burst.Burst` holds (numba compiles once
    per type, and read-only is part of it)."""
    decode_datagrams(readonly(np.zeros(0, dtype=np.uint8)), np.zeros(1, dtype=np.int64))


_STRUCT_TO_NUMPY = {
    "B": "u1", "b": "i1", "H": "u2", "h": "i2", "I": "u4", "i": "i4",
    "Q": "u8", "q": "i8", "f": "f4", "d": "f8", "c": "S1", "s": "S",
}  # fmt: skip


@functools.cache
def payload_dtype(msgid: int) -> np.dtype:
    """The wire payload of message ``msgid`` as a packed little-endian numpy dtype: pymavlink's
    struct format, its field names (``ordered_fieldnames``), arrays as sub-arrays."""
    cls = mavlink.mavlink_map[msgid]
    codes = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<"))
    fields: list[tuple[str, str] | tuple[str, str, int]] = []
    for name, (count, code), length in zip(
        cls.ordered_fieldnames, codes, cls.array_lengths, strict=True
    ):
        if code == "s":  # char[n]: one n-byte string
            fields.append((name, f"S{count}"))
        elif length:
            fields.append((name, "<" + _STRUCT_TO_NUMPY[code], length))
        else:
            fields.append((name, "<" + _STRUCT_TO_NUMPY[code]))
    dtype = np.dtype(fields)
    assert dtype.itemsize == cls.unpacker.size, f"{cls.msgname}: numpy and struct disagree"
    return dtype


def payloads(
    data: bytes | np.ndarray, frames: Frames, chunks: np.ndarray, msgid: int
) -> np.ndarray:
    """The fields of the :data:`OK` frames ``chunks`` of ``frames`` (:func:`split` of ``data``),
    all of message ``msgid``: one row of :func:`payload_dtype` per frame, each payload
    zero-padded to its full length (MAVLink 2 trims trailing zeros), as pymavlink reads it.
    Values are the wire's, bit for bit; the caller checks what it needs (status, signing)."""
    dtype = payload_dtype(msgid)
    width = dtype.itemsize
    buf = np.concatenate([_as_array(data), np.zeros(width, dtype=np.uint8)])  # no read past it
    offset, length = frames.offset[chunks], frames.length[chunks]
    v2 = buf[offset] == _MAGIC_V2
    first = offset + np.where(v2, 10, 6)
    size = length - np.where(v2, 12, 8) - _SIGNATURE_LEN * frames.signed[chunks]
    column = np.arange(width)
    raw = np.where(column < size[:, None], buf[first[:, None] + column], 0).astype(np.uint8)
    return raw.view(dtype).ravel()


def message(msgid: int, row: np.void) -> mavlink.MAVLink_message:
    """The pymavlink message of one :func:`payloads` row (for a receiver's rare paths)."""
    values = dict(zip(row.dtype.names or (), row.tolist(), strict=True))
    cls = mavlink.mavlink_map[msgid]
    return cls(**{name: values[name] for name in cls.fieldnames})


def _as_array(data: bytes | bytearray | memoryview | np.ndarray) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data, dtype=np.uint8)
    return np.frombuffer(data, dtype=np.uint8)


def split(data: bytes | bytearray | memoryview | np.ndarray) -> Frames:
    """The chunks of one datagram or stream read, as pymavlink's robust parser cuts them."""
    return Frames(_split(_as_array(data), CRC_EXTRA))


def hot_states(data: bytes | bytearray | memoryview | np.ndarray, frames: Frames) -> HotStates:
    """The valid LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION, SYS_STATUS and
    EXTENDED_SYS_STATE frames of ``data`` (as :func:`split` gave ``frames``), decoded: see
    :class:`HotStates`."""
    return HotStates(*_hot(_as_array(data), frames.rows))


def decode(data: bytes | bytearray | memoryview | np.ndarray) -> tuple[Frames, HotStates]:
    """:func:`split` then :func:`hot_states` in one compiled call (the cheapest per datagram)."""
    rows, index, values = _decode(_as_array(data), CRC_EXTRA)
    return Frames(rows), HotStates(index, values)
