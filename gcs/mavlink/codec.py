"""pymavlink's MAVLink 2 ``common`` codec for one peer, MAVLink 2 signing and the tlog format:
sans-I/O, shared by the ground station (:mod:`gcs.mavlink.link`) and the emulator
(:mod:`sim.emulator.links`,
:mod:`sim.emulator.mavface`).

With a signing key every outgoing packet is signed, its timestamp never behind the wall clock, and
incoming packets that are unsigned, badly signed, replayed or of a message id pymavlink cannot
check are dropped (pymavlink's MAVLink 2 signing, with the signature compared before the
timestamp as PX4's MAVLink C library does: see :class:`PeerCodec`). The emulator adds PX4's short
list of messages taken unsigned. Rejections (signing, malformed data) are logged through
:class:`RejectionLog`: the
first of each kind per peer, then a summary every :data:`REJECTION_SUMMARY_S` (a wrong key
rejects every packet). :class:`Tlog` writes pymavlink's tlog format (8-byte big-endian
microseconds since the epoch, then the raw packet), which ``mavlogdump.py`` and QGroundControl
read.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import struct
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, TypeAlias

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink.burst import readonly, spans
from gcs.mavlink.urls import LinkError

Addr: TypeAlias = tuple[str, int]
Message: TypeAlias = mavlink.MAVLink_message

# MAVLink system/component id of this ground station: 255 / MAV_COMP_ID_MISSIONPLANNER, what
# QGroundControl uses and what the shared PX4 captures' GCS used.
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190

# MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00 UTC.
_SIGNING_EPOCH_S = 1420070400

# Rejections from one peer: the first of each kind is logged at once, the rest as one
# summary line per peer this often (a GCS with the wrong key would otherwise log every packet).
REJECTION_SUMMARY_S = 5.0

# pymavlink's reason (MAVError text) for a packet its signing check refused: unsigned, signed with
# another key, or a timestamp not newer than its stream's last.
BAD_SIGNATURE = "Invalid signature"
# PeerCodec's reason for a message id pymavlink has no definition for, seen while a key is set:
# pymavlink returns such packets without checking their signature.
UNKNOWN_MESSAGE = "unknown message id"


def signing_timestamp() -> int:
    """Now as a MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((time.time() - _SIGNING_EPOCH_S) * 100_000)


def signing_rejection(reason: str) -> str | None:
    """The signing rejection a :meth:`PeerCodec.decode` reason names (:data:`BAD_SIGNATURE` or
    :data:`UNKNOWN_MESSAGE`), or None if it names malformed data."""
    if reason == BAD_SIGNATURE:
        return BAD_SIGNATURE
    return UNKNOWN_MESSAGE if reason.startswith(UNKNOWN_MESSAGE) else None


def rejection_kind(reason: str) -> str:
    """What a :meth:`PeerCodec.decode` reason is an instance of, for the log: its signing
    rejection, or the reason with its numbers blanked ("invalid MAVLink CRC in msgID #")."""
    return signing_rejection(reason) or re.sub(r"0x[0-9a-fA-F]+|\d+", "#", reason)


def carries_signature(msg: Message) -> bool:
    """Whether ``msg`` arrived as a signed MAVLink 2 packet (checked or not: a codec without a key
    takes signed packets without looking at the signature)."""
    buf = msg.get_msgbuf()
    return (
        len(buf) > 2
        and buf[0] == mavlink.PROTOCOL_MARKER_V2
        and bool(buf[2] & mavlink.MAVLINK_IFLAG_SIGNED)
    )


def _message_id(packet: bytes | bytearray) -> int:
    """The message id in a MAVLink 2 (24-bit, bytes 7-9) or MAVLink 1 (byte 5) header."""
    if packet[0] == mavlink.PROTOCOL_MARKER_V2:
        return int.from_bytes(packet[7:10], "little")
    return int(packet[5])


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte MAVLink 2 secret key in ``path``.

    Accepts the raw 32 bytes, 64 hex digits, or a passphrase (hashed with SHA-256, as MAVProxy's
    ``signing setup PASSPHRASE`` and ArduPilot's key tools do).
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise LinkError(f"signing key {path}: cannot read ({exc.strerror})") from None
    if len(data) == 32:
        return data
    text = data.decode("utf-8", errors="replace").strip()
    if not text:
        raise LinkError(f"signing key {path}: file is empty")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    return key if len(key) == 32 else hashlib.sha256(text.encode()).digest()


class Tlog:
    """Tap writing every packet as pymavlink's tlog record: ``>Q`` usec timestamp + raw bytes."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = self.path.open("wb")
        self.packets = 0

    def write(self, packet: bytes) -> None:
        self._file.write(struct.pack(">Q", int(time.time() * 1e6)) + packet)
        self.packets += 1

    def write_all(self, packets: Sequence[bytes]) -> None:
        """``packets`` in order, one record each with one timestamp (a burst read or sent at
        once), in one write."""
        stamp = struct.pack(">Q", int(time.time() * 1e6))
        self._file.write(b"".join(stamp + packet for packet in packets))
        self.packets += len(packets)

    def write_spans(self, data: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> None:
        """The packets ``data[starts[k]:][:lengths[k]]`` (a burst's frames where the socket
        read them), as :meth:`write_all` writes them, gathered in one compiled copy."""
        stamp = np.frombuffer(struct.pack(">Q", int(time.time() * 1e6)), dtype=np.uint8)
        self._file.write(spans(readonly(data), starts, lengths, stamp).data)
        self.packets += len(lengths)

    def close(self) -> None:
        self._file.close()


def read_tlog(path: str | Path) -> Iterator[tuple[float, Message]]:
    """The messages of a tlog as (Unix seconds, message), in file order: :class:`Tlog`'s records
    or any other tool's (QGroundControl, MAVProxy), MAVLink 1 or 2. A record whose packet does
    not parse (cut off at the end of a file, corrupt) is skipped; a file that is not a tlog gives
    a :class:`LinkError` naming it."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise LinkError(f"{path}: cannot read ({exc.strerror})") from None
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    i = 0
    while i + 8 + 8 <= len(data):
        (stamp,) = struct.unpack_from(">Q", data, i)
        start = data[i + 8]
        if start == mavlink.PROTOCOL_MARKER_V2:
            signed = data[i + 10] & mavlink.MAVLINK_IFLAG_SIGNED
            size = 12 + data[i + 9] + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
        elif start == mavlink.PROTOCOL_MARKER_V1:
            size = 8 + data[i + 9]
        else:
            raise LinkError(f"{path}: not a tlog (no MAVLink packet at byte {i + 8})")
        for msg in parser.parse_buffer(data[i + 8 : i + 8 + size]) or []:
            if not isinstance(msg, mavlink.MAVLink_bad_data):
                yield stamp * 1e-6, msg
        i += 8 + size


class PeerCodec:
    """pymavlink's codec for one peer: parse state, outgoing sequence and signing (sans-I/O). The
    ground station and the emulator both use it, so both enforce signing the same way.

    ``stream`` keeps a packet's leading bytes for the next :meth:`decode` (TCP, serial); without
    it every call is one datagram and bytes left over are a truncated packet.

    With ``signing_key`` every packet :meth:`encode` makes is signed, and :meth:`decode` takes only
    packets signed with the key, in increasing timestamp order per (link id, system, component)
    stream, plus unsigned or wrongly signed ones whose message id is in ``accept_unsigned`` (PX4's
    allowlist, for the emulator; empty for the GCS). Without a key everything that parses is
    taken, signed or not, and ``accept_unsigned`` means nothing.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        signing_key: bytes | None = None,
        *,
        stream: bool = False,
        accept_unsigned: frozenset[int] = frozenset(),
    ) -> None:
        self.stream = stream
        self.accept_unsigned = accept_unsigned  # message ids taken unsigned while a key is set
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        if signing_key is not None:
            signing = self.mav.signing
            signing.secret_key = signing_key
            signing.sign_outgoing = True
            signing.timestamp = signing_timestamp()
            if accept_unsigned:
                signing.allow_unsigned_callback = self._accepts_unsigned
            self._check_signature_first()

    @property
    def signing(self) -> bool:
        """Whether a key is set (outgoing packets signed, incoming ones checked)."""
        return self.mav.signing.secret_key is not None

    def _accepts_unsigned(self, _mav: mavlink.MAVLink, msgid: int) -> bool:
        return msgid in self.accept_unsigned

    def _check_signature_first(self) -> None:
        """Make this codec's pymavlink object compare a packet's signature before it looks at the
        packet's timestamp (this object only: pymavlink itself is left alone).

        pymavlink 2.4.50's ``check_signature`` records a stream's timestamp before it compares the
        signature, so one forged packet under a peer's (link id, system, component) with a
        timestamp in the future would make every genuine packet after it look like a replay. The
        MAVLink C library that PX4 uses compares first; so do we, then let pymavlink do its
        timestamp bookkeeping for packets that are genuine.
        """
        mav = self.mav
        timestamp_check = mav.check_signature  # pymavlink's: replay window, then signature

        def signature_first(msgbuf: bytearray, system: int, component: int) -> bool:
            key = mav.signing.secret_key
            assert key is not None
            expected = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
            return hmac.compare_digest(expected, bytes(msgbuf[-6:])) and bool(
                timestamp_check(msgbuf, system, component)
            )

        mav.check_signature = signature_first

    def encode(self, msg: Message) -> bytes:
        """Pack ``msg`` as MAVLink 2 from this codec's ids, signed if a key is set."""
        signing = self.mav.signing
        if signing.sign_outgoing:
            # pymavlink counts one 10 us tick per packet, far slower than time passes: after an
            # hour's flight the timestamp would be most of an hour behind, and a PX4 that
            # restarted having seen later timestamps takes a "new stream" more than a minute
            # behind its own time for a replay. Never behind the wall clock, always increasing.
            signing.timestamp = max(signing.timestamp, signing_timestamp())
        packet = bytes(msg.pack(self.mav))
        self.take_seq()
        return packet

    def take_seq(self) -> int:
        """The sequence number of the next packet to this peer, counted as used."""
        return self.take_seqs(1)[0]

    def take_seqs(self, n: int) -> list[int]:
        """The sequence numbers of the next ``n`` packets to this peer, counted as used."""
        seq = int(self.mav.seq)
        self.mav.seq = (seq + n) % 256
        return [(seq + k) % 256 for k in range(n)]

    def resequence(self, msg: Message, packet: bytes) -> bytes:
        """``msg`` as :meth:`encode` would pack it, from ``packet``: the same message already
        packed, unsigned, by a codec with this one's system and component ids. Only the sequence
        number and the checksum change, which costs a fraction of packing (an emulated vehicle
        sends the same stream message on two links). Signed packets are packed anew."""
        if self.signing or packet[0] != mavlink.PROTOCOL_MARKER_V2:
            return self.encode(msg)
        frame = bytearray(packet)
        frame[4] = self.take_seq()  # MAVLink 2 header: magic, len, incompat, compat, seq, ...
        crc = mavlink.x25crc(frame[1:-2])  # the header after the magic, then the payload
        crc.accumulate(bytes([msg.crc_extra]))
        frame[-2:] = struct.pack("<H", crc.crc)
        return bytes(frame)

    def decode(self, data: bytes) -> tuple[list[Message], list[str]]:
        """(messages, reasons for every rejected chunk) of one datagram or one read; a signing
        rejection's reason is one :func:`signing_rejection` names."""
        messages: list[Message] = []
        errors: list[str] = []
        try:
            parsed = self.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises MAVError and assorted struct errors
            # Forget the half-parsed packet; the signing streams (replay protection) stay.
            self.reset()
            return [], [f"undecodable packet ({type(exc).__name__}: {exc})"]
        for msg in parsed:
            if isinstance(msg, mavlink.MAVLink_bad_data):
                errors.append(str(msg.reason))
            elif isinstance(msg, mavlink.MAVLink_unknown) and self.signing:
                # pymavlink returns ids it has no definition for before its signature check; PX4
                # takes an unknown message only signed with its key. Nothing here could use one.
                msgid = _message_id(msg.get_msgbuf())
                errors.append(f"{UNKNOWN_MESSAGE} {msgid} (its signature cannot be checked)")
            else:
                messages.append(msg)
        if not self.stream and self.pending:
            if not errors:
                # One packet per datagram: bytes left over are a truncated packet; drop them so
                # the next datagram starts clean.
                errors.append(f"truncated packet ({self.pending} bytes left over)")
            self.reset()
        return messages, errors

    @property
    def pending(self) -> int:
        """Bytes of a packet still waiting for the rest of it (a stream's split packet)."""
        return int(self.mav.buf_len())

    def reset(self) -> None:
        """Forget a half-parsed packet (a new datagram, a new connection)."""
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2


@dataclass
class RejectionSummary:
    """Rejections from one peer that were counted but not logged one by one: how many of each
    reason, over how many seconds since the peer's last line."""

    reasons: Counter[str]
    seconds: float

    @property
    def count(self) -> int:
        return sum(self.reasons.values())

    def __str__(self) -> str:
        kinds = ", ".join(f"{reason} x{n}" for reason, n in self.reasons.most_common())
        return f"{self.count} more rejected in the last {round(self.seconds, 1):g} s ({kinds})"


@dataclass
class _PeerRejections:
    """What :class:`RejectionLog` remembers of one peer."""

    last_line: float  # clock time of the peer's last first-of-a-reason line or summary
    seen: set[str] = field(default_factory=set)  # reasons already logged in full
    held: Counter[str] = field(default_factory=Counter)  # rejections since the last summary


class RejectionLog:
    """Which rejections a link logs (sans-I/O): the first of each kind (:func:`rejection_kind`)
    from each peer at once, every further one folded into at most one summary per peer each
    ``period_s``, due at the first rejection that arrives after the period (there is no timer);
    :meth:`flush` hands over what is still held. ``clock`` is monotonic seconds (injected by
    tests)."""

    def __init__(
        self, period_s: float = REJECTION_SUMMARY_S, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.period_s = period_s
        self.clock = clock
        self._peers: dict[Addr, _PeerRejections] = {}

    def note(self, peer: Addr, reasons: list[str]) -> tuple[list[str], RejectionSummary | None]:
        """Count the rejections of one datagram or read from ``peer`` (reasons as
        :func:`rejection_kind` names them): (the reasons to log in full now, first from this
        peer; the summary due now, or None)."""
        now = self.clock()
        state = self._peers.get(peer)
        if state is None:
            state = self._peers[peer] = _PeerRejections(last_line=now)
        new: list[str] = []
        for reason in reasons:
            if reason in state.seen:
                state.held[reason] += 1
            else:
                state.seen.add(reason)
                new.append(reason)
        if state.held and now - state.last_line >= self.period_s:
            summary = RejectionSummary(state.held, now - state.last_line)
            state.held, state.last_line = Counter(), now
            return new, summary
        return new, None

    def forget(self, peer: Addr) -> None:
        """Drop what is held for ``peer`` (its link forgot it: see gcs.mavlink.link.MAX_PEERS)."""
        self._peers.pop(peer, None)

    def flush(self) -> list[tuple[Addr, RejectionSummary]]:
        """Every peer's rejections not yet summarised (the link is closing), and forget them."""
        now = self.clock()
        out = [
            (peer, RejectionSummary(state.held, now - state.last_line))
            for peer, state in self._peers.items()
            if state.held
        ]
        for state in self._peers.values():
            state.held, state.last_line = Counter(), now
        return out
