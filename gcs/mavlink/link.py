"""One connection URL as the station sees it: a :class:`Link` opens, sends a message to a peer,
hands every decoded message to a callback, counts what it dropped and closes, whatever carries
the bytes (:mod:`gcs.mavlink.carriers`: UDP, TCP, serial; URLs in :mod:`gcs.mavlink.urls`).

Datagram links keep one :class:`gcs.mavlink.codec.PeerCodec` per remote address (PX4 SITL sends one
MAVLink 2 packet per datagram, FACTS.md), so every peer's parse state, sequence number and
signing state stay apart. A stream (TCP connection, serial port) is one peer with one codec whose
parse buffer carries a packet split across reads over to the next read. Bytes that do not parse
are counted and dropped with a warning naming the peer (the first of each kind, then a summary
every few seconds); they are never fatal. Every packet that parsed, both directions, goes to the
optional tlog tap.

Memory per peer is bounded: a datagram link keeps the codecs of at most :data:`MAX_PEERS`
remote addresses, the least recently heard forgotten first (a flood from thousands of source
ports costs nothing lasting; a vehicle heard 50 times a second is never the oldest).
"""

from __future__ import annotations

import itertools
import logging
from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from gcs.mavlink import fastcodec, packer
from gcs.mavlink.burst import Burst
from gcs.mavlink.carriers import CARRIERS
from gcs.mavlink.codec import (
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    Addr,
    Message,
    PeerCodec,
    RejectionLog,
    Tlog,
    carries_signature,
    rejection_kind,
    signing_rejection,
)
from gcs.mavlink.urls import Endpoint

log = logging.getLogger(__name__)

OnMessage = Callable[["Link", Message, Addr], None]
# (link, states, addrs) of a burst's hot states (gcs.mavlink.fastcodec.HotStates: ids (k, 4) frame,
# message id, sysid, compid; values (k, 8) time_boot_ms then the message's fields), in arrival
# order, and the address each came from.
OnStates = Callable[["Link", fastcodec.HotStates, list[Addr]], None]

MAX_PEERS = 256


def _lookup_table(wanted: frozenset[int]) -> np.ndarray:
    """Wanted or not, by message id (np.isin took 46 us a burst, a lookup 4); the last entry
    stands for every id above the highest wanted."""
    table = np.zeros(max(wanted or (0,)) + 2, dtype=np.bool_)
    table[list(wanted)] = True
    return table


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
        wanted: frozenset[int] | None = None,
        on_states: OnStates | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.on_message = on_message
        self.signing_key = signing_key
        self.tlog = tlog
        self.system_id = system_id
        self.component_id = component_id
        self.carrier = CARRIERS[endpoint.scheme](self)
        self.peers: OrderedDict[Addr, PeerCodec] = OrderedDict()
        # A stream has one peer whatever address it comes from (each tcpin connection has a new
        # one): one codec keeps sequence numbers and signing replay state across reconnections.
        self._stream_codec = self._new_codec() if self.carrier.stream else None
        self.malformed = 0  # rejected chunks: garbage runs, bad CRCs or signatures, truncations
        self.rejections = RejectionLog()  # which signing rejections get a log line
        self._signing_hinted: set[Addr] = set()  # peers told they sign while we have no key
        # Message ids handed on (None: all); with ``on_states`` the hot ones go there, decoded
        # compiled, and clean datagrams skip pymavlink for all else (:meth:`received_datagrams`).
        self.wanted = wanted
        self._wanted_table = _lookup_table(wanted or frozenset())
        self.on_states = on_states
        self._fast = (
            wanted is not None
            and on_states is not None
            and signing_key is None
            and not self.carrier.stream
        )
        self.received = 0
        self.ignored = 0  # received, valid, not wanted
        self.sent = 0
        self.dropped = 0  # outgoing packets a stream could not take (see TCP_QUEUE_BYTES)

    async def open(self) -> Link:
        """Bind, connect or open the carrier; :class:`LinkError` if what the URL names cannot be
        used (busy port, unknown host, missing device). A TCP client that is refused keeps
        trying in the background."""
        if self._fast:  # the decoder and the tlog's copy of a burst's frames
            fastcodec.warm_up()
            Burst.warm_up()
        packer.warm_up()
        await self.carrier.open()
        return self

    def want(self, wanted: frozenset[int]) -> None:
        """The wanted set from now on, of a link opened with one (:meth:`received_datagrams`)."""
        if self.wanted is None:
            raise ValueError(f"{self.endpoint.url}: opened without a wanted set, it takes all")
        self.wanted, self._wanted_table = wanted, _lookup_table(wanted)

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
            if len(self.peers) > MAX_PEERS:
                forgotten, _ = self.peers.popitem(last=False)
                self.rejections.forget(forgotten)
                self._signing_hinted.discard(forgotten)
        else:
            self.peers.move_to_end(addr)
        return codec

    def received_bytes(self, data: bytes, addr: Addr) -> None:
        """What the carrier read from ``addr``: decode, count, hand every message on."""
        if self._fast:
            self.received_datagrams(Burst.of([(data, addr)]))
        else:
            self._hand_on(*self._codec(addr).decode(data), addr, len(data))

    def received_datagrams(self, burst: Burst) -> None:
        """A burst of datagrams the carrier read, in order, as :meth:`received_bytes` takes each.

        On a fast link (a wanted set and ``on_states``, no key, datagrams) the burst is split and
        checked in one compiled call (:func:`gcs.mavlink.fastcodec.decode_datagrams`), where the
        socket put it. In a clean datagram (every frame valid and unsigned: every datagram of a
        healthy link) the wanted hot messages are collected for one ``on_states`` call, without
        a message object, made first; then the other wanted messages go through pymavlink in
        arrival order; the rest nowhere: counted and kept in the tlog. Any other datagram is
        left to pymavlink whole, in arrival order with those, so that anything odd is decoded,
        counted and logged exactly as on a link without this path. So within one burst a
        vehicle's hot messages are taken before its other messages: a HEARTBEAT, which pins its
        vehicle to its path or follows a lost one to a new path, before the messages behind it
        that this admits. A burst in which an odd datagram holds a heartbeat hands every
        heartbeat on in arrival order with the pymavlink frames, and its other hot rows after
        them. (The tlog has the clean datagrams' frames before the odd datagrams'. A burst is
        one wake-up's or one paced read's worth: at most a control period, or a backlog.) Per
        frame, Python runs only for the wanted messages that are not hot and for odd
        datagrams."""
        if not self._fast:
            for data, addr in burst:
                self.received_bytes(data, addr)
            return
        assert self.wanted is not None and self.on_states is not None
        found = fastcodec.decode_datagrams(burst.data, burst.ends)
        frames, hot, clean = found.frames, found.hot, found.clean
        ok = clean[found.datagram]  # the frames of clean datagrams
        table = self._wanted_table
        listed = table[np.minimum(frames.msgid, len(table) - 1)]
        state = np.zeros(len(ok), dtype=np.bool_)
        state[hot.frame] = True
        slow = ok & listed & ~state  # wanted, not a hot state: pymavlink, frame by frame
        self.received += int(np.count_nonzero(ok & ~slow))
        self.ignored += int(np.count_nonzero(ok & ~listed))
        if self.tlog is not None and ok.any():
            self.tlog.write_spans(burst.data, frames.offset[ok], frames.length[ok])
        addrs = burst.addrs
        # Each peer looked up (and kept heard) once a burst.
        peers = dict.fromkeys(itertools.compress(addrs, clean.tolist()))
        codecs = {addr: self._codec(addr) for addr in peers}
        taken = ok[hot.frame] & listed[hot.frame]
        # In arrival order: a datagram with anything odd in it whole, the slow frames one by one.
        odd = [(d, -1) for d in np.flatnonzero(~clean).tolist()]
        slow_frames = np.flatnonzero(slow)
        odd += zip(found.datagram[slow_frames].tolist(), slow_frames.tolist(), strict=True)
        beats: dict[int, int] = {}  # frame -> hot row, of heartbeats handed on in that order
        beat = frames.msgid == fastcodec.HEARTBEAT
        # An odd datagram that holds a heartbeat (rare: PX4 sends a message a datagram) may pin
        # its vehicle for the clean rows behind it: then every heartbeat goes in arrival order,
        # and the burst's other hot rows after them all.
        late = bool(odd) and bool((beat & ~ok & (frames.status == fastcodec.OK)).any())
        if late:
            rows = np.flatnonzero(taken & beat[hot.frame])
            taken[rows] = False
            beats = dict(zip(hot.frame[rows].tolist(), rows.tolist(), strict=True))
            odd += zip(found.datagram[hot.frame[rows]].tolist(), beats, strict=True)
        if not late and taken.any():  # first: a heartbeat pins its vehicle for what follows
            self._hand_on_hot(hot.select(taken), found.datagram, addrs)
        for d, c in sorted(odd):
            addr = addrs[d]
            if c < 0:
                data = burst[d][0]
                self._hand_on(*self._codec(addr).decode(data), addr, len(data))
            elif c in beats:
                self.on_states(self, hot.select(np.array([beats[c]])), [addr])
            else:
                start, length = int(frames.offset[c]), int(frames.length[c])
                packet = burst.span(start, start + length)
                self._hand_on(*codecs[addr].decode(packet), addr, length, logged=True)
        if late and taken.any():
            self._hand_on_hot(hot.select(taken), found.datagram, addrs)

    def _hand_on_hot(
        self, hot: fastcodec.HotStates, datagram: np.ndarray, addrs: list[Addr]
    ) -> None:
        """``on_states`` of hot rows, each with the address of its datagram."""
        assert self.on_states is not None
        sources = datagram[hot.frame].tolist()
        self.on_states(self, hot, [addrs[d] for d in sources])

    def _hand_on(
        self,
        messages: list[Message],
        errors: list[str],
        addr: Addr,
        size: int,
        logged: bool = False,
    ) -> None:
        """Count and hand on a decoded datagram or frame (``logged``: already in the tlog)."""
        if errors:
            self.malformed += len(errors)
            self._log_errors(errors, addr, size)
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
            if self.tlog is not None and not logged:
                self.tlog.write(bytes(msg.get_msgbuf()))
            self.received += 1
            self.on_message(self, msg, addr)

    def _log_errors(self, errors: list[str], addr: Addr, size: int) -> None:
        """Every rejected chunk is counted; the log gets the first of each kind from each peer at
        once and the rest as one summary per peer every period, through :attr:`rejections`
        (a wrong key, or a serial port at the wrong baud rate, rejects everything)."""
        kinds = [rejection_kind(e) for e in errors]
        new, summary = self.rejections.note(addr, kinds)
        url, period = self.endpoint.url, self.rejections.period_s
        for kind in new:
            full = next(e for e, k in zip(errors, kinds, strict=True) if k == kind)
            if signing_rejection(full) is not None:
                what, rest = "rejected by signing", "further rejections from it are"
            else:
                what, rest = "dropped malformed data", "more of the same from it are"
            log.warning(
                "%s: %s from %s:%d (%d bytes read): %s; %s summarised every %g s",
                url,
                what,
                *addr,
                size,
                full,
                rest,
                period,
            )
        if summary is not None:
            log.warning("%s: %s:%d: %s", url, *addr, summary)

    def new_connection(self, peer: Addr) -> None:
        """A stream's carrier (re)connected to ``peer``: a packet cut by the last connection is
        gone; :attr:`peers` names the one peer there is now."""
        if self._stream_codec is not None:
            self._stream_codec.reset()
            self.peers = OrderedDict({peer: self._stream_codec})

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

    def send_batch(self, batch: packer.Batch, addrs: list[Addr]) -> int:
        """Send row k of ``batch`` to ``addrs[k]`` as :meth:`send` would send it as a message;
        returns how many went. Unsigned datagrams are framed in one compiled call
        (:func:`gcs.mavlink.packer.frames`); a key or a stream packs each through pymavlink."""
        if self.signing_key is not None or self.carrier.stream:
            return sum(self.send(m, a) for m, a in zip(packer.messages(batch), addrs, strict=True))
        where = {addr: self.carrier.target(addr) for addr in dict.fromkeys(addrs)}
        if len(where) == 1:  # every row to one place (a router, a shared port): no loop
            only = next(iter(where.values()))
            parts = [] if only is None else [(only, batch)]
        else:
            rows: dict[Addr, list[int]] = {}  # by target, each in batch order
            for k, addr in enumerate(addrs):
                if (target := where[addr]) is not None:
                    rows.setdefault(target, []).append(k)
            parts = [(t, batch if len(c) == len(batch) else batch.take(c)) for t, c in rows.items()]
        sent = 0
        for target, part in parts:
            seqs = self._codec(target).take_seqs(len(part))
            data, ends = packer.frames(part, seqs, self.system_id, self.component_id)
            went = self.carrier.send_frames(data, ends, target)
            if self.tlog is not None and went:
                bounds = np.array([0, *ends[:went]])
                self.tlog.write_spans(np.frombuffer(data, np.uint8), bounds[:-1], np.diff(bounds))
            sent += went
        self.sent += sent
        return sent

    def pace(self, paced: bool) -> bool:
        """Read only at :meth:`read_now` (``paced``), or as datagrams come; False if the carrier
        cannot be paced (TCP, serial, a proactor loop)."""
        return self.carrier.pace(paced)

    def read_now(self) -> tuple[int, int]:
        """Take everything waiting now (a paced link): (datagrams read since it opened, now or
        on arrival; about how many the kernel's buffer holds)."""
        return self.carrier.read_now()

    def close(self) -> None:
        self.carrier.close()
        for addr, summary in self.rejections.flush():
            log.warning("%s: %s:%d: %s", self.endpoint.url, *addr, summary)
