"""The asyncio MAVLink edge: bytes <-> pymavlink MAVLink 2 ``common`` messages, over UDP, TCP or a
serial port.

A :class:`Link` is what the station sees of one connection URL (MAVSDK's spellings): it opens,
sends a message to a peer, hands every decoded message to a callback, counts what it dropped and
closes, whatever carries the bytes. The carrier behind it is one of

* ``udpin://HOST:PORT`` listens; replies go to whichever address a system last spoke from (what
  PX4's API link expects: it sends from 14580+i to the GCS on 14540+i).
* ``udpout://HOST:PORT`` sends to a fixed remote and accepts its replies.
* ``tcpout://HOST:PORT`` (also MAVSDK's legacy ``tcp://HOST:PORT``) connects as a TCP client and
  reconnects with a back-off whenever the connection is refused or lost.
* ``tcpin://HOST:PORT`` listens for one TCP peer at a time (a radio bridge, mavlink-router).
* ``serial:///dev/DEVICE[:BAUD]`` (``serial_flowcontrol://`` for RTS/CTS) opens a serial port
  in raw mode with the standard library (``os`` + ``termios``), reopened after an unplug.

Datagram links keep one :class:`PeerCodec` per remote address (PX4 SITL sends one MAVLink 2 packet
per datagram, FACTS.md), so every peer's parse state, sequence number and signing state stay
apart. A stream (TCP connection, serial port) is one peer with one codec whose parse buffer
carries a packet split across reads over to the next read.

With a signing key every outgoing packet is signed, its timestamp never behind the wall clock, and
incoming packets that are unsigned, badly signed, replayed or of a message id pymavlink cannot
check are dropped (pymavlink's MAVLink 2 signing, with the signature compared before the
timestamp as PX4's MAVLink C library does: see :class:`PeerCodec`). The emulator decodes with the
same codec and PX4's short list of messages taken unsigned. Bytes that do not parse are counted
and dropped with a warning naming the peer; they are never fatal. Signing rejections are counted
the same way but logged as the first of each reason per peer, then a summary every
:data:`REJECTION_SUMMARY_S` (a wrong key rejects every packet). Every packet
that parsed, both directions, goes to an optional tlog tap in pymavlink's format (8-byte
big-endian microseconds since the epoch, then the raw packet), which ``mavlogdump.py`` and
QGroundControl read.
"""

from __future__ import annotations

import asyncio
import errno
import hashlib
import hmac
import logging
import os
import socket
import struct
import termios
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, ClassVar, cast

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger(__name__)

Addr = tuple[str, int]
Message = mavlink.MAVLink_message

# MAVLink system/component id of this ground station: 255 / MAV_COMP_ID_MISSIONPLANNER, what
# QGroundControl uses and what the shared PX4 captures' GCS used.
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190

# MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00 UTC.
_SIGNING_EPOCH_S = 1420070400

HOST_SCHEMES = ("udpin", "udpout", "tcpin", "tcpout")
SERIAL_SCHEMES = ("serial", "serial_flowcontrol")
SCHEMES = (*HOST_SCHEMES, *SERIAL_SCHEMES)
LEGACY_SCHEMES = {"tcp": "tcpout"}  # MAVSDK's deprecated tcp:// is its TCP client
DEFAULT_BAUD = 57600  # SiK telemetry radios and PX4's TELEM ports out of the box
EXPECTED_URLS = (
    "udpin://HOST:PORT, udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT "
    "or serial:///dev/DEVICE[:BAUD]"
)

# Stream links: back-off between reconnection attempts (doubling), and how long one TCP connect
# may take before it counts as failed (an unreachable host would otherwise hang for minutes).
RECONNECT_FIRST_S = 0.25
RECONNECT_MAX_S = 2.0
CONNECT_TIMEOUT_S = 5.0
# A tcpin peer silent this long may be replaced by a new connection: after a radio drop the old
# connection often stays half-open (it looks alive to us) while the bridge has already redialled.
# 3 s is also when the station gives a silent vehicle up ("link lost").
SILENT_PEER_S = 3.0
# Bytes a stream may hold unsent before new packets are dropped: a setpoint queued behind a slow
# radio is worse than none (PX4 keeps the last one for COM_OF_LOSS_T). A serial port holds a
# quarter second at its baud rate (10 bits a byte), TCP a few dozen packets beyond the kernel's
# own socket buffer.
SERIAL_QUEUE_S = 0.25
TCP_QUEUE_BYTES = 16384
MIN_QUEUE_BYTES = 512  # at least one whole packet (280 bytes at most)
DROP_WARNING_PERIOD_S = 5.0
# Signing rejections from one peer: the first of each reason is logged at once, the rest as one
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


class LinkError(ValueError):
    """A connection URL or key file the user got wrong (one clear line, no traceback)."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL: ``scheme://host:port``; for a serial port ``host`` is the
    device's path and ``port`` its baud rate (MAVSDK's ``serial://PATH:BAUD``)."""

    scheme: str
    host: str
    port: int

    @property
    def url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"


def _baud_constant(baud: int) -> int | None:
    """termios' speed constant for ``baud`` (``termios.B57600``), None if it has none."""
    return cast(int | None, getattr(termios, f"B{baud}", None))


def parse_url(url: str) -> Endpoint:
    """A connection URL in MAVSDK's spelling -> :class:`Endpoint` (see the module docstring)."""
    scheme, sep, rest = url.partition("://")
    scheme = LEGACY_SCHEMES.get(scheme, scheme)
    if not sep or scheme not in SCHEMES:
        raise LinkError(f"connection {url!r}: expected {EXPECTED_URLS}")
    if scheme in SERIAL_SCHEMES:
        return _parse_serial(url, scheme, rest)
    host, colon, port_text = rest.rpartition(":")
    if not colon or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise LinkError(f"connection {url!r}: expected HOST:PORT with a port in 1..65535")
    if scheme.endswith("out") and host == "0.0.0.0":
        # As MAVSDK says: one can listen on every interface, not send to all of them.
        listen = scheme.replace("out", "in")
        raise LinkError(
            f"connection {url!r}: 0.0.0.0 is for listening ({listen}://0.0.0.0:{port_text}); "
            "give the peer's address"
        )
    return Endpoint(scheme, host, int(port_text))


def _parse_serial(url: str, scheme: str, rest: str) -> Endpoint:
    # The baud is the last ":DIGITS", so device names with colons of their own
    # (/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0) keep them.
    path, colon, baud_text = rest.rpartition(":")
    if not colon or not baud_text.isdigit():
        path, baud_text = rest, str(DEFAULT_BAUD)
    if not path.startswith("/") or path == "/":
        raise LinkError(f"connection {url!r}: expected {scheme}:///dev/DEVICE[:BAUD] (a path)")
    baud = int(baud_text)
    if _baud_constant(baud) is None:
        raise LinkError(
            f"connection {url!r}: baud {baud} is not a standard rate "
            "(e.g. 57600, 115200, 460800, 921600)"
        )
    return Endpoint(scheme, path, baud)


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

    def close(self) -> None:
        self._file.close()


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

        mav.check_signature = signature_first  # type: ignore[method-assign]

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
        self.mav.seq = (self.mav.seq + 1) % 256
        return packet

    def decode(self, data: bytes) -> tuple[list[Message], list[str]]:
        """(messages, reasons for every rejected chunk) of one datagram or one read; a signing
        rejection's reason is one :func:`signing_rejection` names."""
        messages: list[Message] = []
        errors: list[str] = []
        for msg in self.mav.parse_buffer(data) or []:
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
    """Which signing rejections a link logs (sans-I/O): the first of each reason from each peer
    at once, every further one folded into at most one summary per peer each ``period_s``, due
    at the first rejection that arrives after the period (there is no timer); :meth:`flush`
    hands over what is still held. ``clock`` is monotonic seconds (injected by tests)."""

    def __init__(
        self, period_s: float = REJECTION_SUMMARY_S, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.period_s = period_s
        self.clock = clock
        self._peers: dict[Addr, _PeerRejections] = {}

    def note(self, peer: Addr, reasons: list[str]) -> tuple[list[str], RejectionSummary | None]:
        """Count the rejections of one datagram or read from ``peer`` (reasons as
        :func:`signing_rejection` names them): (the reasons to log in full now, first from this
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


OnMessage = Callable[["Link", Message, Addr], None]


class Link:
    """One connection URL as the station sees it: its :class:`Endpoint`, the carrier moving the
    bytes (UDP socket, TCP connection or server, serial port), the peers' codecs, the callback
    that receives every decoded message, and the counters the report shows."""

    def __init__(
        self,
        endpoint: Endpoint,
        on_message: OnMessage,
        *,
        signing_key: bytes | None = None,
        tlog: Tlog | None = None,
        system_id: int = GCS_SYSTEM_ID,
        component_id: int = GCS_COMPONENT_ID,
    ) -> None:
        self.endpoint = endpoint
        self.on_message = on_message
        self.signing_key = signing_key
        self.tlog = tlog
        self.system_id = system_id
        self.component_id = component_id
        self.carrier = _CARRIERS[endpoint.scheme](self)
        self.peers: dict[Addr, PeerCodec] = {}
        # A stream has one peer whatever address it comes from (each tcpin connection has a new
        # one): one codec keeps sequence numbers and signing replay state across reconnections.
        self._stream_codec = self._new_codec() if self.carrier.stream else None
        self.malformed = 0  # rejected chunks: garbage runs, bad CRCs or signatures, truncations
        self.rejections = RejectionLog()  # which signing rejections get a log line
        self._signing_hinted: set[Addr] = set()  # peers told they sign while we have no key
        self.received = 0
        self.sent = 0
        self.dropped = 0  # outgoing packets a stream could not take (see TCP_QUEUE_BYTES)

    async def open(self) -> Link:
        """Bind, connect or open the carrier; :class:`LinkError` if what the URL names cannot be
        used (busy port, unknown host, missing device). A TCP client that is refused keeps
        trying in the background."""
        await self.carrier.open()
        return self

    @property
    def point_to_point(self) -> bool:
        """One fixed peer (udpout, TCP, serial): the GCS heartbeat goes there unasked."""
        return self.carrier.point_to_point

    @property
    def default_peer(self) -> Addr | None:
        """The fixed remote of a udpout link, a stream's current peer; else the only peer heard
        so far, if just one."""
        return self.carrier.target(None)

    def _new_codec(self) -> PeerCodec:
        return PeerCodec(
            self.system_id, self.component_id, self.signing_key, stream=self.carrier.stream
        )

    def _codec(self, addr: Addr) -> PeerCodec:
        if self._stream_codec is not None:
            return self._stream_codec
        codec = self.peers.get(addr)
        if codec is None:
            codec = self.peers[addr] = self._new_codec()
        return codec

    def received_bytes(self, data: bytes, addr: Addr) -> None:
        """What the carrier read from ``addr``: decode, count, hand every message on."""
        messages, errors = self._codec(addr).decode(data)
        if errors:
            self.malformed += len(errors)
            self._log_errors(errors, addr, len(data))
        if (
            self.signing_key is None
            and addr not in self._signing_hinted
            and any(carries_signature(m) for m in messages)
        ):
            self._signing_hinted.add(addr)
            log.warning(
                "%s: %s:%d signs its packets (MAVLink 2 signing); if commands go unanswered, "
                "pass --signing-key",
                self.endpoint.url,
                *addr,
            )
        for msg in messages:
            if self.tlog is not None:
                self.tlog.write(bytes(msg.get_msgbuf()))
            self.received += 1
            self.on_message(self, msg, addr)

    def _log_errors(self, errors: list[str], addr: Addr, size: int) -> None:
        """Malformed data: one warning per datagram or read (rare, and each one tells something).
        Signing rejections: through :attr:`rejections`, since a wrong key rejects every packet."""
        url = self.endpoint.url
        malformed = [e for e in errors if signing_rejection(e) is None]
        if malformed:
            log.warning(
                "%s: dropped malformed data from %s:%d (%d bytes read): %s",
                url,
                *addr,
                size,
                "; ".join(malformed),
            )
        rejected = [kind for e in errors if (kind := signing_rejection(e)) is not None]
        if not rejected:
            return
        new, summary = self.rejections.note(addr, rejected)
        if new:
            full = [next(e for e in errors if signing_rejection(e) == kind) for kind in new]
            log.warning(
                "%s: rejected by signing from %s:%d (%d bytes read): %s; further rejections "
                "from it are summarised every %g s",
                url,
                *addr,
                size,
                "; ".join(full),
                self.rejections.period_s,
            )
        if summary is not None:
            log.warning("%s: %s:%d: %s", url, *addr, summary)

    def new_connection(self, peer: Addr) -> None:
        """A stream's carrier (re)connected to ``peer``: a packet cut by the last connection is
        gone; :attr:`peers` names the one peer there is now."""
        if self._stream_codec is not None:
            self._stream_codec.reset()
            self.peers = {peer: self._stream_codec}

    def send(self, msg: Message, addr: Addr | None = None) -> bool:
        """Encode and send ``msg`` to ``addr`` (default :attr:`default_peer`; a stream has one
        peer and ignores it); False if there is nowhere to send or the stream is full."""
        target = self.carrier.target(addr)
        if target is None:
            return False
        packet = self._codec(target).encode(msg)
        if not self.carrier.send(packet, target):
            return False
        if self.tlog is not None:
            self.tlog.write(packet)
        self.sent += 1
        return True

    def close(self) -> None:
        self.carrier.close()
        for addr, summary in self.rejections.flush():
            log.warning("%s: %s:%d: %s", self.endpoint.url, *addr, summary)


def _describe(exc: BaseException) -> str:
    """An OS error as a user reads it ("Connection refused"), without errno noise."""
    if isinstance(exc, TimeoutError):
        return f"no answer within {CONNECT_TIMEOUT_S:g} s"
    if isinstance(exc, socket.gaierror):
        return f"cannot resolve the host ({exc.strerror})"
    if isinstance(exc, ConnectionError) and exc.errno is not None:
        return os.strerror(exc.errno)  # asyncio's own text repeats the address we print anyway
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc) or type(exc).__name__


class _Carrier:
    """What a :class:`Link` needs of its transport (the link's codecs and counters stay there)."""

    stream: ClassVar[bool]
    point_to_point: bool

    def __init__(self, link: Link) -> None:
        self.link = link
        self.endpoint = link.endpoint

    async def open(self) -> None:
        raise NotImplementedError

    def target(self, addr: Addr | None) -> Addr | None:
        """Where a packet for ``addr`` (None: the default peer) goes; None if nowhere."""
        raise NotImplementedError

    def send(self, packet: bytes, target: Addr) -> bool:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def _error(self, exc: BaseException) -> LinkError:
        return LinkError(f"connection {self.endpoint.url}: {_describe(exc)}")


class _Datagrams(_Carrier, asyncio.DatagramProtocol):
    """One UDP socket carrying any number of vehicles, told apart by their system id."""

    stream = False

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.outbound = self.endpoint.scheme == "udpout"
        self.point_to_point = self.outbound
        self.transport: asyncio.DatagramTransport | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        where = (self.endpoint.host, self.endpoint.port)
        try:
            if self.outbound:
                await loop.create_datagram_endpoint(lambda: self, remote_addr=where)
            else:
                await loop.create_datagram_endpoint(lambda: self, local_addr=where)
        except OSError as exc:
            raise self._error(exc) from None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: Addr) -> None:
        self.link.received_bytes(data, (addr[0], addr[1]))

    def target(self, addr: Addr | None) -> Addr | None:
        if addr is not None:
            return addr
        if self.outbound:
            return (self.endpoint.host, self.endpoint.port)
        peers = self.link.peers
        return next(iter(peers)) if len(peers) == 1 else None

    def send(self, packet: bytes, target: Addr) -> bool:
        if self.transport is None:
            return False
        if self.outbound:
            self.transport.sendto(packet)
        else:
            self.transport.sendto(packet, target)
        return True

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while a vehicle restarts: not fatal, the vehicle will reappear.
        log.debug("%s: %s", self.endpoint.url, exc)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None


class _Stream(_Carrier):
    """One byte stream to one peer at a time: who it is, when it last spoke, outages, and the
    bound on what may wait unsent. Subclasses move the bytes."""

    stream = True
    point_to_point = True
    queue_limit = TCP_QUEUE_BYTES

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.peer: Addr | None = None
        self.last_heard = 0.0
        self.connections = 0
        self.closed = False
        self._down_since: float | None = None
        self._drop_warned = -DROP_WARNING_PERIOD_S

    def target(self, addr: Addr | None) -> Addr | None:
        return self.peer

    def send(self, packet: bytes, target: Addr) -> bool:
        if self._queued() + len(packet) > max(self.queue_limit, MIN_QUEUE_BYTES):
            self.link.dropped += 1
            now = time.monotonic()
            if now - self._drop_warned >= DROP_WARNING_PERIOD_S:
                self._drop_warned = now
                log.warning(
                    "connection %s: the link carries less than the GCS sends; "
                    "%d packets dropped so far (lower --rate or raise the baud rate)",
                    self.endpoint.url,
                    self.link.dropped,
                )
            return False
        return self._write(packet)

    def _attached(self, peer: Addr) -> None:
        """A connection to ``peer`` is up."""
        self.peer = peer
        self.last_heard = time.monotonic()
        self.link.new_connection(peer)
        if self._down_since is not None:
            log.warning(
                "connection %s: connected to %s:%d%s after %.1f s",
                self.endpoint.url,
                peer[0],
                peer[1],
                " again" if self.connections else "",
                time.monotonic() - self._down_since,
            )
            self._down_since = None
        else:
            log.info("connection %s: connected to %s:%d", self.endpoint.url, peer[0], peer[1])
        self.connections += 1

    def _data(self, data: bytes) -> None:
        assert self.peer is not None
        self.last_heard = time.monotonic()
        self.link.received_bytes(data, self.peer)

    def _lost(self, reason: str) -> None:
        """The connection failed or ended (or never came up): report once per outage."""
        self._hang_up()
        self.peer = None
        if self.closed:
            return
        if self._down_since is None:
            self._down_since = time.monotonic()
            log.warning("connection %s: %s; %s", self.endpoint.url, reason, self._next_step)
        self._on_lost()

    _next_step = "reconnecting"

    def _on_lost(self) -> None:
        """What follows a loss (a client redials; a server waits for the next peer)."""

    def _queued(self) -> int:
        raise NotImplementedError

    def _write(self, packet: bytes) -> bool:
        raise NotImplementedError

    def _hang_up(self) -> None:
        """Release the current connection's resources (nothing to report)."""
        raise NotImplementedError

    def close(self) -> None:
        self.closed = True
        self._hang_up()
        self.peer = None


class _Redial(_Stream):
    """A stream this GCS opens itself (TCP client, serial port): reopened with a doubling
    back-off after every loss, as long as the link is not closed."""

    # Errors of the first attempt that are the user's to fix (then open() fails at once);
    # anything else is retried in the background.
    fatal_at_open: ClassVar[tuple[type[OSError], ...]] = (OSError,)

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self._redial_task: asyncio.Task[None] | None = None

    async def _dial(self) -> None:
        """One attempt to connect; OSError if it failed."""
        raise NotImplementedError

    async def open(self) -> None:
        try:
            await self._dial()
        except self.fatal_at_open as exc:
            raise self._error(exc) from None
        except OSError as exc:
            self._lost(_describe(exc))

    def _on_lost(self) -> None:
        if self._redial_task is None or self._redial_task.done():
            self._redial_task = asyncio.get_running_loop().create_task(self._redial())

    async def _redial(self) -> None:
        delay = RECONNECT_FIRST_S
        while not self.closed and self.peer is None:
            await asyncio.sleep(delay)  # back-off, not synchronisation
            if self.closed:
                return
            try:
                await self._dial()
            except OSError as exc:
                log.debug("connection %s: %s", self.endpoint.url, _describe(exc))
                delay = min(2 * delay, RECONNECT_MAX_S)

    def close(self) -> None:
        super().close()
        if self._redial_task is not None:
            self._redial_task.cancel()


class _TcpConnection(asyncio.Protocol):
    """One TCP connection; it speaks for its carrier only while it is the carrier's current one
    (a refused or replaced connection still closes on its own)."""

    def __init__(self, carrier: _Tcp) -> None:
        self.carrier = carrier
        self.transport: asyncio.Transport | None = None
        self.peer: Addr = ("?", 0)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)
        name = transport.get_extra_info("peername")
        if name:
            self.peer = (str(name[0]), int(name[1]))
        self.carrier._incoming(self)

    def data_received(self, data: bytes) -> None:
        if self.carrier.connection is self:
            self.carrier._data(data)

    def connection_lost(self, exc: Exception | None) -> None:
        if self.carrier.connection is self:
            self.carrier.connection = None
            self.carrier._lost(_describe(exc) if exc else "closed by the peer")


class _Tcp(_Stream):
    """The TCP side shared by client and server: the current connection and its buffer.
    (asyncio sets TCP_NODELAY on its sockets, so Nagle never holds a setpoint back.)"""

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.connection: _TcpConnection | None = None

    def _incoming(self, connection: _TcpConnection) -> None:
        self.connection = connection
        self._attached(connection.peer)

    def _queued(self) -> int:
        transport = self.connection.transport if self.connection else None
        return transport.get_write_buffer_size() if transport else 0

    def _write(self, packet: bytes) -> bool:
        if self.connection is None or self.connection.transport is None:
            return False
        self.connection.transport.write(packet)
        return True

    def _hang_up(self) -> None:
        connection, self.connection = self.connection, None
        if connection is not None and connection.transport is not None:
            connection.transport.abort()


class _TcpClient(_Redial, _Tcp):
    """``tcpout://``: connects to the peer, reconnects after a refusal or a loss."""

    # A host name that does not resolve is a typo; a refusal may be a bridge still starting.
    fatal_at_open = (socket.gaierror,)

    async def _dial(self) -> None:
        loop = asyncio.get_running_loop()
        async with asyncio.timeout(CONNECT_TIMEOUT_S):
            await loop.create_connection(
                lambda: _TcpConnection(self), self.endpoint.host, self.endpoint.port
            )


class _TcpServer(_Tcp):
    """``tcpin://``: listens and keeps one peer at a time. A new connection is refused while
    the current peer is talking and replaces it once it has been silent :data:`SILENT_PEER_S`
    (or has gone)."""

    _next_step = "waiting for a new connection"

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.server: asyncio.Server | None = None
        self.silent_after_s = SILENT_PEER_S

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self.server = await loop.create_server(
                lambda: _TcpConnection(self), self.endpoint.host, self.endpoint.port
            )
        except OSError as exc:
            raise self._error(exc) from None

    def _incoming(self, connection: _TcpConnection) -> None:
        url, new = self.endpoint.url, connection.peer
        if self.connection is not None and self.peer is not None:
            silent = time.monotonic() - self.last_heard
            if silent < self.silent_after_s:
                log.warning(
                    "connection %s: refused %s:%d, %s:%d is connected", url, *new, *self.peer
                )
                assert connection.transport is not None
                connection.transport.close()
                return
            log.warning(
                "connection %s: %s:%d replaces %s:%d, silent for %.1f s",
                url,
                *new,
                *self.peer,
                silent,
            )
            self._hang_up()
        super()._incoming(connection)

    def close(self) -> None:
        super().close()
        if self.server is not None:
            self.server.close()
            self.server = None


def _raw_serial_attributes(attrs: list[Any], speed: int, rtscts: bool) -> None:
    """Raw 8N1 at ``speed`` in ``termios.tcgetattr``'s list, in place: no echo, no line editing,
    no CR/LF translation, no XON/XOFF (MAVLink is binary), ``CLOCAL`` (no modem lines)."""
    iflag, oflag, cflag, lflag = attrs[:4]
    iflag &= ~(
        termios.IGNBRK
        | termios.BRKINT
        | termios.PARMRK
        | termios.ISTRIP
        | termios.INLCR
        | termios.IGNCR
        | termios.ICRNL
        | termios.IXON
        | termios.IXOFF
        | termios.IXANY
    )
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
    cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL | (termios.CRTSCTS if rtscts else 0)
    attrs[0:6] = [iflag, oflag, cflag, lflag, speed, speed]
    attrs[6][termios.VMIN] = 0
    attrs[6][termios.VTIME] = 0


class _Serial(_Redial):
    """``serial:///dev/DEVICE:BAUD``: a non-blocking file descriptor in raw mode, read through
    the event loop's reader; writes that the port cannot take at once wait in a buffer flushed
    by the event loop's writer. The device is reopened after it disappears (a USB radio
    re-plugged)."""

    _next_step = "reopening"

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._unsent = bytearray()
        self.queue_limit = int(self.endpoint.port / 10 * SERIAL_QUEUE_S)

    async def _dial(self) -> None:
        path, baud = self.endpoint.host, self.endpoint.port
        try:
            fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except PermissionError as exc:
            hint = "the user needs the serial devices' group: dialout on Debian and Ubuntu"
            raise PermissionError(exc.errno, f"{exc.strerror} ({hint})") from None
        try:
            attrs = termios.tcgetattr(fd)
            speed = _baud_constant(baud)
            assert speed is not None  # parse_url checked it
            _raw_serial_attributes(attrs, speed, self.endpoint.scheme == "serial_flowcontrol")
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            code = exc.args[0] if exc.args else errno.ENOTTY
            raise OSError(code, f"not a serial port ({os.strerror(code)})") from None
        except BaseException:
            os.close(fd)
            raise
        self.fd, self._loop = fd, asyncio.get_running_loop()
        self._loop.add_reader(fd, self._readable)
        self._attached((path, baud))

    def _readable(self) -> None:
        assert self.fd is not None
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:  # EIO: unplugged, or the pty's other side closed
            self._lost(_describe(exc))
            return
        if not data:
            self._lost("the device hung up")
            return
        self._data(data)

    def _queued(self) -> int:
        return len(self._unsent)

    def _write(self, packet: bytes) -> bool:
        if self.fd is None:
            return False
        if self._unsent:
            self._unsent += packet  # behind what is already waiting, in order
            return True
        try:
            written = os.write(self.fd, packet)
        except BlockingIOError:
            written = 0
        except OSError as exc:
            self._lost(_describe(exc))
            return False
        if written < len(packet):
            self._unsent += packet[written:]
            assert self._loop is not None
            self._loop.add_writer(self.fd, self._writable)
        return True

    def _writable(self) -> None:
        assert self.fd is not None
        try:
            written = os.write(self.fd, self._unsent)
        except BlockingIOError:
            return
        except OSError as exc:
            self._lost(_describe(exc))
            return
        del self._unsent[:written]
        if not self._unsent and self._loop is not None:
            self._loop.remove_writer(self.fd)

    def _hang_up(self) -> None:
        fd, self.fd = self.fd, None
        self._unsent.clear()
        if fd is not None:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(fd)
                self._loop.remove_writer(fd)
            os.close(fd)


_CARRIERS: dict[str, Callable[[Link], _Carrier]] = {
    "udpin": _Datagrams,
    "udpout": _Datagrams,
    "tcpin": _TcpServer,
    "tcpout": _TcpClient,
    "serial": _Serial,
    "serial_flowcontrol": _Serial,
}
