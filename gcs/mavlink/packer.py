"""Many messages of one type as MAVLink 2 frames in one compiled call: pure, sans-I/O.

The station sends one setpoint per vehicle per tick, 12,700 a second at 254 vehicles; pymavlink
builds a message object, packs it with ``struct`` and runs its X.25 checksum in Python for each
(about 10 us). Here the fleet's setpoints are one numpy structured array, :class:`Batch`, whose
dtype is the message's payload as it goes on the wire (fields in MAVLink's size order,
little-endian, packed), so that filling it is a few column assignments and packing it is
:func:`frames`: every row trimmed, framed and checksummed by one compiled loop.

Standards: MAVLink 2 serialization (mavlink.io/en/guide/serialization.html), as pymavlink 2.4.50's
``MAVLink_message._pack`` implements it: header ``0xFD len incompat compat seq sysid compid
msgid[3]``, the payload with its trailing zero bytes trimmed (at least one byte kept), then the
X.25 CRC-16 of everything after the magic byte followed by the message's ``crc_extra``
(:func:`gcs.mavlink.fastcodec._x25`, the one checksum of the project). Unsigned only: a signed
link packs each row through pymavlink (:func:`messages`), which signs.

API::

    batch = Batch(msgid, rows(msgid, n))   # zeroed rows; fill columns by field name
    data, ends = frames(batch, seqs, sysid, compid)   # frame k is data[ends[k-1]:ends[k]]
    packets(batch, seqs, sysid, compid)     # the same, one bytes object per frame
    messages(batch)                         # the same rows as pymavlink message objects
    batch_of(msg)                           # one pymavlink message as a one-row Batch
"""

from __future__ import annotations

from functools import cache
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core.jit import jit
from gcs.mavlink.burst import split
from gcs.mavlink.fastcodec import _x25

# MAVLink field types as numpy's little-endian, unaligned scalars.
_TYPES = {
    "float": "<f4",
    "double": "<f8",
    "int8_t": "i1",
    "uint8_t": "u1",
    "uint8_t_mavlink_version": "u1",
    "int16_t": "<i2",
    "uint16_t": "<u2",
    "int32_t": "<i4",
    "uint32_t": "<u4",
    "int64_t": "<i8",
    "uint64_t": "<u8",
}
_HEADER_LEN = 10
_MAGIC_V2 = 0xFD


class Batch(NamedTuple):
    """Messages of id ``msgid``, one per row of ``rows`` (a structured array of
    :func:`payload_dtype`), each to be sent to the vehicle its ``target_system`` names."""

    msgid: int
    rows: np.ndarray

    def __len__(self) -> int:
        return len(self.rows)

    def take(self, which: np.ndarray | list[int]) -> Batch:
        """The rows ``which`` (a mask or indices), as a batch of their own."""
        return Batch(self.msgid, self.rows[which])


@cache
def payload_dtype(msgid: int) -> np.dtype:
    """The payload of message ``msgid`` as numpy lays it out: pymavlink's wire order
    (``ordered_fieldnames``), each field its MAVLink type, arrays as sub-arrays, no padding."""
    cls = mavlink.mavlink_map[msgid]
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    for name, length in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        kind = cls.fieldtypes[cls.fieldnames.index(name)]
        if kind == "char":
            fields.append((name, f"S{length or 1}"))
        elif length:
            fields.append((name, _TYPES[kind], (length,)))
        else:
            fields.append((name, _TYPES[kind]))
    dtype = np.dtype(fields)
    assert dtype.itemsize == cls.unpacker.size, f"{cls.msgname}: payload layout"
    return dtype


def rows(msgid: int, n: int) -> np.ndarray:
    """``n`` zeroed payloads of message ``msgid``."""
    return np.zeros(n, dtype=payload_dtype(msgid))


def frames(
    batch: Batch, seqs: list[int], sysid: int | list[int], compid: int
) -> tuple[bytes, list[int]]:
    """(the frames end to end, where each ends): row k framed as MAVLink 2 from ``sysid`` (or
    ``sysid[k]``: many senders, as an emulator of many vehicles), ``compid`` with sequence
    number ``seqs[k]``, byte for byte what pymavlink packs."""
    crc_extra = mavlink.mavlink_map[batch.msgid].crc_extra
    n = len(batch.rows)
    if not n:
        return b"", []
    payloads = np.ascontiguousarray(batch.rows).view(np.uint8).reshape(n, -1)
    senders = np.broadcast_to(np.asarray(sysid, dtype=np.int64), (n,))
    out, ends = _frames(
        payloads,
        np.asarray(seqs, dtype=np.int64),
        np.ascontiguousarray(senders),
        compid,
        batch.msgid,
        crc_extra,
    )
    return out.tobytes(), ends.tolist()


def packets(batch: Batch, seqs: list[int], sysid: int | list[int], compid: int) -> list[bytes]:
    """:func:`frames`, one bytes object per row (one datagram each)."""
    return split(*frames(batch, seqs, sysid, compid))


@jit
def _frames(
    payloads: np.ndarray,
    seqs: np.ndarray,
    sysids: np.ndarray,
    compid: int,
    msgid: int,
    crc_extra: int,
) -> tuple[np.ndarray, np.ndarray]:
    n, width = payloads.shape
    out = np.empty(n * (_HEADER_LEN + width + 2), dtype=np.uint8)
    ends = np.empty(n, dtype=np.int64)
    at = 0
    for k in range(n):
        plen = width
        while plen > 1 and payloads[k, plen - 1] == 0:
            plen -= 1
        out[at] = _MAGIC_V2
        out[at + 1] = plen
        out[at + 2] = 0  # incompat flags: unsigned
        out[at + 3] = 0
        out[at + 4] = seqs[k] & 0xFF
        out[at + 5] = sysids[k]
        out[at + 6] = compid
        out[at + 7] = msgid & 0xFF
        out[at + 8] = (msgid >> 8) & 0xFF
        out[at + 9] = (msgid >> 16) & 0xFF
        for c in range(plen):
            out[at + _HEADER_LEN + c] = payloads[k, c]
        end = at + _HEADER_LEN + plen
        crc = _x25(out, at + 1, end, crc_extra)
        out[end] = crc & 0xFF
        out[end + 1] = crc >> 8
        at = end + 2
        ends[k] = at
    return out[:at], ends


def warm_up() -> None:
    """Compile :func:`_frames` (seconds on a cold cache) before a vehicle depends on it."""
    frames(Batch(0, rows(0, 1)), [0], 0, 0)


def messages(batch: Batch) -> list[mavlink.MAVLink_message]:
    """The rows as pymavlink messages (for a signed or stream link, and for tests): every value
    the float32 or integer the row holds."""
    cls = mavlink.mavlink_map[batch.msgid]
    ordered = list(cls.ordered_fieldnames)
    where = [ordered.index(name) for name in cls.fieldnames]
    out = []
    for row in batch.rows.tolist():
        values = [row[i] for i in where]
        out.append(cls(*[v.tolist() if isinstance(v, np.ndarray) else v for v in values]))
    return out


def batch_of(msg: mavlink.MAVLink_message) -> Batch:
    """One pymavlink message as a one-row batch (its values as the wire would carry them)."""
    msgid = msg.get_msgId()
    out = rows(msgid, 1)
    with np.errstate(over="ignore", invalid="ignore"):  # out of float32's range: inf, as sent
        for name in out.dtype.names or ():
            out[name] = getattr(msg, name)
    return Batch(msgid, out)
