"""The asyncio datagram edge: bytes <-> pymavlink MAVLink 2 ``common`` messages.

One :class:`PeerCodec` per remote address keeps pymavlink's parse buffer, sequence number and
signing state apart for every peer (PX4 SITL sends one MAVLink 2 packet per datagram, FACTS.md).
A :class:`Link` owns one UDP socket:

* ``udpin://HOST:PORT`` listens; replies go to whichever address a system last spoke from (what
  PX4's API link expects: it sends from 14580+i to the GCS on 14540+i).
* ``udpout://HOST:PORT`` sends to a fixed remote and accepts its replies.

With a signing key every outgoing packet is signed and unsigned or badly signed incoming packets
are dropped (pymavlink's MAVLink 2 signing, no ``allow_unsigned_callback``). Datagrams that do not
parse are counted and dropped with a message naming the peer; they are never fatal. Every packet,
both directions, goes to an optional tlog tap in pymavlink's format (8-byte big-endian
microseconds since the epoch, then the raw packet), which ``mavlogdump.py`` and QGroundControl read.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, cast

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
SCHEMES = ("udpin", "udpout")


def signing_timestamp() -> int:
    """Now as a MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((time.time() - _SIGNING_EPOCH_S) * 100_000)


class LinkError(ValueError):
    """A connection URL or key file the user got wrong (one clear line, no traceback)."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL."""

    scheme: str
    host: str
    port: int

    @property
    def url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """``udpin://HOST:PORT`` or ``udpout://HOST:PORT`` (MAVSDK's spelling) -> :class:`Endpoint`."""
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in SCHEMES:
        raise LinkError(f"connection {url!r}: expected udpin://HOST:PORT or udpout://HOST:PORT")
    host, colon, port_text = rest.rpartition(":")
    if not colon or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise LinkError(f"connection {url!r}: expected HOST:PORT with a port in 1..65535")
    return Endpoint(scheme, host, int(port_text))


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
    """pymavlink's codec for one peer: parse state, outgoing sequence and signing (sans-I/O)."""

    def __init__(self, system_id: int, component_id: int, signing_key: bytes | None = None) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp()

    def encode(self, msg: Message) -> bytes:
        """Pack ``msg`` as MAVLink 2 from this GCS, signed if a key is set."""
        packet = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return packet

    def decode(self, data: bytes) -> tuple[list[Message], list[str]]:
        """(messages, reasons for every rejected chunk) of one datagram."""
        messages: list[Message] = []
        errors: list[str] = []
        for msg in self.mav.parse_buffer(data) or []:
            if isinstance(msg, mavlink.MAVLink_bad_data):
                errors.append(str(msg.reason))
            else:
                messages.append(msg)
        if self.mav.buf_len() and not errors:
            # One packet per datagram: bytes left over are a truncated packet; drop them so the
            # next datagram starts clean.
            errors.append(f"truncated packet ({self.mav.buf_len()} bytes left over)")
        if self.mav.buf_len():
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        return messages, errors


OnMessage = Callable[["Link", Message, Addr], None]


class Link(asyncio.DatagramProtocol):
    """One UDP socket carrying any number of vehicles, told apart by their system id."""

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
        self.peers: dict[Addr, PeerCodec] = {}
        self.transport: asyncio.DatagramTransport | None = None
        self.malformed = 0
        self.received = 0
        self.sent = 0

    async def open(self) -> Link:
        """Bind (udpin) or connect (udpout) the socket."""
        loop = asyncio.get_running_loop()
        target = (self.endpoint.host, self.endpoint.port)
        try:
            if self.endpoint.scheme == "udpin":
                await loop.create_datagram_endpoint(lambda: self, local_addr=target)
            else:
                await loop.create_datagram_endpoint(lambda: self, remote_addr=target)
        except OSError as exc:
            raise LinkError(f"connection {self.endpoint.url}: {exc.strerror or exc}") from None
        return self

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def _codec(self, addr: Addr) -> PeerCodec:
        codec = self.peers.get(addr)
        if codec is None:
            codec = PeerCodec(self.system_id, self.component_id, self.signing_key)
            self.peers[addr] = codec
        return codec

    @property
    def default_peer(self) -> Addr | None:
        """The fixed remote of a udpout link; else the only peer heard so far, if just one."""
        if self.endpoint.scheme == "udpout":
            return (self.endpoint.host, self.endpoint.port)
        return next(iter(self.peers)) if len(self.peers) == 1 else None

    def datagram_received(self, data: bytes, addr: Addr) -> None:
        addr = (addr[0], addr[1])
        if self.tlog is not None:
            self.tlog.write(data)
        messages, errors = self._codec(addr).decode(data)
        if errors:
            self.malformed += 1
            log.warning(
                "%s: dropped malformed datagram from %s:%d (%d bytes): %s",
                self.endpoint.url,
                addr[0],
                addr[1],
                len(data),
                "; ".join(errors),
            )
        for msg in messages:
            self.received += 1
            self.on_message(self, msg, addr)

    def send(self, msg: Message, addr: Addr | None = None) -> bool:
        """Encode and send ``msg`` to ``addr`` (default :attr:`default_peer`); False if nowhere."""
        target = addr or self.default_peer
        if self.transport is None or target is None:
            return False
        packet = self._codec(target).encode(msg)
        if self.endpoint.scheme == "udpout":
            self.transport.sendto(packet)
        else:
            self.transport.sendto(packet, target)
        if self.tlog is not None:
            self.tlog.write(packet)
        self.sent += 1
        return True

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while a vehicle restarts: not fatal, the vehicle will reappear.
        log.debug("%s: %s", self.endpoint.url, exc)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None
