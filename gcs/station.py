"""The asyncio ground station: links in, the sequence on a drift-free schedule, logs out.

This is the only module of the flight path with a clock and sockets. Per control tick it runs
:class:`gcs.sequence.Sequence` (which polls the vehicles due, gcs.fleet.Fleet.poll), and sends
what the vehicles queued. The schedule uses absolute deadlines (tick k at t0 + k / rate), so
delays never accumulate; a late tick is recorded as jitter, a tick later than a whole period is
skipped.

On connection each vehicle is asked (by :class:`gcs.vehicle.Vehicle`) for LOCAL_POSITION_NED and
ATTITUDE at ``px4.CONTROL_STREAM_RATES_HZ`` with SET_MESSAGE_INTERVAL, for HOME_POSITION and
GPS_GLOBAL_ORIGIN, and for MPC_THR_HOVER. The GCS sends its own HEARTBEAT at 1 Hz, as QGC and
MAVSDK do.

``time_scale`` runs the GCS clock faster than the wall clock, for an emulator running at
``--speed`` F; ``vehicle_clock`` follows the emulator's own clock instead (:mod:`gcs.clock`).
Every rate, timeout and the formation clock are then in the emulator's time.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import signal
import time
from collections import Counter
from dataclasses import dataclass, field
from itertools import compress, repeat
from pathlib import Path
from typing import IO, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from rich.console import Console
from rich.live import Live

from gcs import budget, inputs
from gcs import fleet as fleet_module
from gcs.clock import VehicleClock, WallClock
from gcs.core.mission import Mission
from gcs.digest import Digest, Line
from gcs.fleet import Fleet
from gcs.mavlink import px4
from gcs.mavlink.codec import Addr, Message, Tlog
from gcs.mavlink.fastcodec import HEARTBEAT, HotStates, is_state
from gcs.mavlink.link import Link
from gcs.mavlink.packer import Batch
from gcs.mavlink.urls import parse_url
from gcs.report import Recorder, status_table
from gcs.sequence import CONNECT_STEP_TIMEOUT_S, IDLE_RATE_HZ, Config, Sequence
from gcs.setpoints import CommandKind
from gcs.vehicle import HANDLED_IDS, ORIGIN_FALLBACK_IDS, CommandBudget, Streams, Vehicle

HEARTBEAT_PERIOD_S = 1.0
QUIETEN_PERIOD_S = 1.0
MAX_QUIETENED_PEERS = 64
# COMMAND_LONGs the whole fleet sends per tick (gcs.vehicle.CommandBudget): a connection is 27
# per vehicle, each about 65 us of pymavlink (encoding it, decoding and taking its ACK), so 50
# are about 3 ms of a 20 ms period; 254 vehicles are connected in 2.5 s, armed in 6 ticks.
FLEET_COMMANDS_PER_TICK = 50
SLOW_LINK_COMMAND_WINDOW = 2  # commands awaiting an ACK at once per vehicle on a slow link
STATUS_PERIOD_S = 0.25  # wall seconds between live-status refreshes
EVENTS_LOG = "events.log"
STYLES = {"detail": "dim", "info": "", "warning": "yellow", "error": "bold red"}


@dataclass
class _Pacing:
    """A link that can be read once a tick (Link.pace) and whether it is; the wall time and
    the link's datagram count at its last read, which give its traffic a period."""

    link: Link
    paced: bool
    t: float
    total: int


# A link, the rows of a batch it sends (None: all) and their addresses (Station._send_batch).
_SendTo = tuple[Link, list[int] | None, list[Addr]]


def default_urls(n: int) -> list[str]:
    """PX4 SITL's multi-instance layout: listen on 14540 + i for instance i (capped at 14549)."""
    ports = dict.fromkeys(px4.api_remote_port(i) for i in range(n))
    return [f"udpin://127.0.0.1:{port}" for port in ports]


@dataclass
class Options:
    """Everything ``python -m gcs fly`` decides."""

    urls: list[str] = field(default_factory=list)
    command: CommandKind = "acceleration"
    rate_hz: float = 50.0
    log_dir: Path | None = None
    arm: bool = True
    signing_key: bytes | None = None
    time_scale: float = 1.0
    vehicle_clock: bool = False
    live: bool = True
    link_bps: float | None = None  # capacity of a slow link (gcs.budget); serial: its baud
    streams: Streams | None = None  # None: "minimal" on a slow link, else "px4"
    # LOCAL_POSITION_NED and ATTITUDE asked of each vehicle, Hz (None: px4.CONTROL_STREAM_RATES_HZ;
    # a slow link's are planned, gcs.budget). Above the control rate a state waits less for
    # its tick: lower latency for more traffic.
    state_rate_hz: float | None = None
    second_paths: list[Addr] = field(default_factory=list)  # gcs.fleet: declared second paths
    connect_timeout_s: float = CONNECT_STEP_TIMEOUT_S  # all connected by then, or the flight fails


def link_capacity(options: Options) -> float | None:
    """The capacity to plan with: ``--link-bps``, else the slowest serial URL's baud rate."""
    if options.link_bps is not None:
        return options.link_bps
    bauds = [e.port for e in map(parse_url, options.urls) if e.scheme == "serial"]
    return float(min(bauds)) if bauds else None


class Station:
    """One flight of one mission."""

    def __init__(self, mission: Mission, options: Options, console: Console | None = None):
        self.mission = mission
        self.options = options
        self.console = console or Console(stderr=True)
        self.clock: WallClock | VehicleClock = (
            VehicleClock(options.time_scale)
            if options.vehicle_clock
            else WallClock(options.time_scale)
        )
        n = mission.n
        assign = mission.gcs.assign
        capacity = link_capacity(options)
        self.plan = (
            None
            if capacity is None
            else budget.plan(
                n, capacity, options.rate_hz, options.command, options.signing_key is not None
            )
        )
        self.rate_hz = options.rate_hz if self.plan is None else self.plan.rate_hz
        streams = options.streams or ("px4" if self.plan is None else "minimal")
        state_rate = options.state_rate_hz or px4.CONTROL_STREAM_RATES_HZ["LOCAL_POSITION_NED"]
        self.fleet = Fleet(
            n,
            None if assign == "discovery" else mission.sysids(),
            mission.initial_positions,
            stale_after_s=0.5,
            max_position_m=inputs.position_bound(
                mission.limits.geofence_min_m, mission.limits.geofence_max_m
            ),
            state_rate_hz=state_rate if self.plan is None else self.rate_hz,
            streams=streams,
            command_window=None if self.plan is None else SLOW_LINK_COMMAND_WINDOW,
            command_budget=CommandBudget(FLEET_COMMANDS_PER_TICK),
        )
        self.fleet.second_paths = set(options.second_paths)
        self.sequence = Sequence.for_mission(
            mission,
            self.fleet,
            Config(
                command=options.command,
                arm=options.arm,
                idle_rate_hz=min(IDLE_RATE_HZ, self.rate_hz),
                connect_timeout_s=options.connect_timeout_s,
            ),
        )
        self.recorder = Recorder(
            options.log_dir, mission.name, options.command, self.rate_hz, self.fleet
        )
        self.links: list[Link] = []
        self._pacing: list[_Pacing] = []  # the links that can be read once a tick
        self.routes: dict[int, tuple[Link, Addr]] = {}
        # Per link, (system id, address) -> slot of a vehicle pinned there (_admit_state).
        self._pinned: dict[Link, dict[tuple[int, Addr], int]] = {}
        # _pinned's slots by system id for one (link, address): a burst from one peer.
        self._pinned_tables: dict[tuple[Link, Addr], np.ndarray] = {}
        self._route_changes = 0  # how often a vehicle's route changed: _send_batch's plan key
        self._send_plan: tuple[tuple[bytes, int], list[_SendTo]] | None = None
        self.tlog: Tlog | None = None
        self.events: IO[str] | None = None  # every notice and step, as it came
        self.digest = Digest(mission.n)
        self.unknown_messages = 0
        self.wanted = HANDLED_IDS  # what the links hand on (_want_origin_fallback)
        self._quietened: dict[Addr, float] = {}
        self._interrupts = 0
        # Set as run() leaves: a SIGINT read in its last loop turn may still call _interrupt
        # (asyncio queued it) after the logs it writes to are closed.
        self._leaving = False
        self._stop = asyncio.Event()

    # ------------------------------------------------------------------ I/O edges
    def _on_message(self, link: Link, msg: Message, addr: Addr) -> None:
        if isinstance(msg, mavlink.MAVLink_unknown):
            # Parsed and CRC-checked only as far as pymavlink could: no definition, no use.
            self.unknown_messages += 1
            return
        vehicle = self._admit(link, msg.get_srcSystem(), px4.is_autopilot_heartbeat(msg), addr)
        if vehicle is not None:
            self.clock.observe(msg)
            source = vehicle.origin_source
            vehicle.handle(msg, self.clock.now())
            if vehicle.origin_source != source:
                self._want_origin_fallback()
            self._flush_vehicle(vehicle)  # answers (requests on connect) go out at once

    def _want_origin_fallback(self) -> None:
        """Every link reads GLOBAL_POSITION_INT while a vehicle may still take its origin from
        it, and counts it unread once none may (gcs.vehicle.ORIGIN_FALLBACK_IDS)."""
        if any(v.reads_origin_fallback for v in self.fleet.vehicles):
            self.wanted = HANDLED_IDS
        else:
            self.wanted = HANDLED_IDS - ORIGIN_FALLBACK_IDS
        for link in self.links:
            if link.wanted != self.wanted:
                link.want(self.wanted)

    def _on_states(self, link: Link, hot: HotStates, addrs: list[Addr]) -> None:
        """A burst's hot messages, decoded compiled: each vehicle admitted once for its path
        (every dropped row counted, as one by one), the status messages (HEARTBEAT and 5 Hz
        health, :meth:`_on_status`) taken one by one, then the states: the vehicle clock fed
        every sample and the states taken by the fleet at once (gcs.fleet.Fleet.take_states).
        A (system id, address) whose vehicle is pinned there is looked up in ``_pinned``: one
        C-level map over the burst, or one table lookup for a burst from one address
        (:meth:`_pinned_slots`), where admission was a Python call per vehicle."""
        slots = self._pinned_slots(link, hot, addrs)
        if (slots < 0).any():
            beats = hot.kind == HEARTBEAT
            if beats.any():  # they may pin, move or find a vehicle: first, one by one
                beat = beats.tolist()
                self._on_heartbeats(link, hot.select(beats), list(compress(addrs, beat)))
                addrs = list(compress(addrs, (~beats).tolist()))
                hot = hot.select(~beats)
                slots = self._pinned_slots(link, hot, addrs)
            keys = list(zip(hot.sysid.tolist(), addrs, strict=True))
            slots = self._admit_states(link, keys, slots)
            rows = np.flatnonzero(slots >= 0)
            if not rows.size:
                return
            hot, slots = hot.select(rows), slots[rows]
        state = is_state(hot.kind)
        if not state.all():
            self._on_status(hot.select(~state), slots[~state])
            if not state.any():
                return
            hot, slots = hot.select(state), slots[state]
        self.clock.observe_many(hot.values[:, 0])
        now = self.clock.now()
        heard = np.flatnonzero(np.bincount(slots, minlength=self.fleet.n))  # np.unique: 8x as long
        news = self.fleet.heard(heard, now)
        news += self.fleet.take_states(slots, hot.kind, hot.compid, hot.values, now)
        for slot in sorted(set(news)):  # rarely any (a state refused, fresh again, link back)
            vehicle = self.fleet.vehicle(slot)
            if vehicle.has_news():
                self._flush_vehicle(vehicle)

    def _pinned_slots(self, link: Link, hot: HotStates, addrs: list[Addr]) -> np.ndarray:
        """The slot of each row's vehicle if it is pinned to the row's path, else -1. A burst
        from one address (a MAVLink router, the emulator's shared port) is one lookup in a
        table by system id, kept until ``_pinned`` changes for an address some vehicle is
        pinned at (a stranger's or a spoofer's address is kept nothing for)."""
        if addrs and addrs.count(addrs[0]) == len(addrs):
            table = self._pinned_tables.get((link, addrs[0]))
            if table is None:
                table = np.full(256, -1, dtype=np.int64)
                for (sysid, addr), slot in self._pinned.get(link, {}).items():
                    if addr == addrs[0]:
                        table[sysid] = slot
                if (table >= 0).any():
                    self._pinned_tables[(link, addrs[0])] = table
            return table[hot.sysid]
        keys = zip(hot.sysid.tolist(), addrs, strict=True)
        pinned = self._pinned.setdefault(link, {})
        return np.fromiter(map(pinned.get, keys, repeat(-1)), dtype=np.int64, count=len(addrs))

    def _on_heartbeats(self, link: Link, hot: HotStates, addrs: list[Addr]) -> None:
        """A burst's HEARTBEATs (decoded compiled) when some row is not pinned: each admitted
        and taken before the next, as :meth:`_on_message` takes one (a heartbeat pins a vehicle,
        or follows a lost one to a new path, and its vehicle is heard, no longer lost, before
        the next is admitted); then the burst's other rows are admitted, as they were behind
        heartbeats that came through pymavlink."""
        rows = zip(hot.sysid.tolist(), hot.compid.tolist(), hot.values.tolist(), addrs, strict=True)
        for sysid, compid, fields, addr in rows:
            vehicle = self._admit(link, sysid, px4.is_autopilot(compid, int(fields[3])), addr)
            if vehicle is not None:
                vehicle.take(HEARTBEAT, compid, fields, self.clock.now())
                self._flush_vehicle(vehicle)

    def _on_status(self, hot: HotStates, slots: np.ndarray) -> None:
        """A burst's HEARTBEATs, SYS_STATUS and EXTENDED_SYS_STATE (admitted, decoded compiled):
        a few a tick, each to its vehicle's handler in order (gcs.vehicle.Vehicle.take)."""
        now = self.clock.now()
        rows = zip(
            slots.tolist(), hot.kind.tolist(), hot.compid.tolist(), hot.values.tolist(), strict=True
        )
        for slot, kind, compid, fields in rows:
            self.fleet.vehicle(slot).take(kind, compid, fields, now)
        for slot in dict.fromkeys(slots.tolist()):
            vehicle = self.fleet.vehicle(slot)
            if vehicle.has_news():  # connected (its requests), a mode change, a pre-arm check
                self._flush_vehicle(vehicle)

    def _admit_states(
        self, link: Link, keys: list[tuple[int, Addr]], slots: np.ndarray
    ) -> np.ndarray:
        """``slots`` with the rows not in ``_pinned`` (-1) admitted: each key once, every
        dropped row counted (a spoofer, a vehicle before its heartbeat); -1 stays dropped."""
        admitted = {
            key: self._admit_state(link, *key)
            for key, slot in zip(keys, slots.tolist(), strict=True)
            if slot < 0
        }
        dropped = Counter(key for key in keys if key in admitted and admitted[key] is None)
        for key, count in dropped.items():
            for _ in range(count - 1):
                self._admit(link, key[0], False, key[1])
        out = slots.copy()
        for j, key in enumerate(keys):
            vehicle = admitted.get(key)
            if vehicle is not None:
                out[j] = vehicle.slot
        return out

    def _admit_state(self, link: Link, sysid: int, addr: Addr) -> Vehicle | None:
        """:meth:`_admit` of a hot row not a heartbeat's: at once for a vehicle on the path it is
        pinned to (every state of a healthy flight; its route is already that path), which
        ``_pinned`` then keeps until a route changes."""
        if self.plan is None:
            path = (link, None if link.carrier.stream else addr)
            if self.fleet.paths.get(sysid) == path and self.routes.get(sysid) == (link, addr):
                vehicle = self.fleet.by_sysid[sysid]
                self._pinned.setdefault(link, {})[(sysid, addr)] = vehicle.slot
                self._pinned_tables.clear()
                return vehicle
        return self._admit(link, sysid, False, addr)

    def _admit(self, link: Link, sysid: int, is_autopilot: bool, addr: Addr) -> Vehicle | None:
        """The vehicle a message from ``sysid`` at ``addr`` is for, or None (dropped, counted:
        gcs.fleet pins each vehicle to the path of its first heartbeat)."""
        if (
            self.plan is not None
            and sysid in self.fleet.by_sysid
            and len(self.fleet.paths) < len(self.fleet.by_sysid)
        ):
            self._quieten(link, addr)
        path = (link, None if link.carrier.stream else addr)
        vehicle = self.fleet.admit(sysid, is_autopilot, path)
        if isinstance(vehicle, str):
            if vehicle == fleet_module.SPOOFED and self.fleet.dropped[(addr, vehicle)] == 1:
                pinned = self.routes[sysid][1]
                self.console.print(
                    f"[yellow]vehicle {sysid}: packets from {addr[0]}:{addr[1]} claim its "
                    f"system id; it is pinned to {pinned[0]}:{pinned[1]} (ignored, counted)[/]"
                )
            return None
        if self.routes.get(sysid) != (link, addr):
            self._pinned.clear()  # a vehicle moved: its states are admitted afresh
            self._pinned_tables.clear()
            self._route_changes += 1
        self.routes[sysid] = (link, addr)
        for text in self.fleet.repinned:
            self.console.print(f"[yellow]{text}[/]")
        self.fleet.repinned.clear()
        return vehicle

    def _quieten(self, link: Link, addr: Addr) -> None:
        """On a slow link, every vehicle whose heartbeat has not been heard yet is sent the
        minimal stream set wherever anything is heard from (once a period per address): PX4's
        default streams fill the link, and a heartbeat that arrives behind the rest of a burst
        is dropped every time, so on a radio shared by the fleet it would never be heard."""
        now = self.clock.now()
        if now - self._quietened.get(addr, -math.inf) < QUIETEN_PERIOD_S:
            return
        if len(self._quietened) >= MAX_QUIETENED_PEERS and addr not in self._quietened:
            return
        self._quietened[addr] = now
        for sysid, vehicle in self.fleet.by_sysid.items():
            if sysid not in self.fleet.paths:
                for msg in vehicle.stream_requests():
                    link.send(msg, addr)

    def _flush_vehicle(self, vehicle: Vehicle) -> None:
        """Send what one vehicle queued and print its notices."""
        out, notices = vehicle.drain()
        route = self.routes.get(vehicle.sysid)
        if route is not None:
            link, addr = route
            for msg in out:
                link.send(msg, addr)
        if not notices:
            return  # the common case, on every message received: no clock read
        now = self.clock.now()
        for notice in notices:
            self._log_event(now, notice.level, str(notice))
            self.digest.add(notice, now)

    def _send_batch(self, batch: Batch) -> None:
        """One tick's setpoints, each to its vehicle's route: one packing per link. Which rows
        go where is worked out again only when the rows' vehicles or a route changed since the
        last batch: in a steady flight the same every tick (a loop over 254 rows, 0.1 ms),
        worked out for each of a tick's two batches while some vehicle's setpoint is refused."""
        targets = batch.rows["target_system"]
        key = (targets.tobytes(), self._route_changes)
        if self._send_plan is None or self._send_plan[0] != key:
            rows: dict[Link, tuple[list[int], list[Addr]]] = {}
            routes = self.routes
            for k, sysid in enumerate(targets.tolist()):
                route = routes.get(sysid)
                if route is not None:
                    chosen, addrs = rows.setdefault(route[0], ([], []))
                    chosen.append(k)
                    addrs.append(route[1])
            plan = [
                (link, None if len(chosen) == len(batch) else chosen, addrs)
                for link, (chosen, addrs) in rows.items()
            ]
            self._send_plan = (key, plan)
        for link, some, to in self._send_plan[1]:
            link.send_batch(batch if some is None else batch.take(some), to)

    def _flush(self) -> None:
        """Send every queued message; log every notice, print the digest's lines."""
        for batch in self.sequence.drain():
            self._send_batch(batch)
        for slot in np.flatnonzero(self.fleet.states.news).tolist():
            self._flush_vehicle(self.fleet.vehicle(slot))
        now = self.clock.now()
        self._show(self.digest.due(now))
        if self.sequence.messages:
            self._show(self.digest.flush())  # what the vehicles said before the step
        for text in self.sequence.messages:
            self._log_event(now, "info", text)
            self.console.print(f"[bold]{text}[/]")
        self.sequence.messages.clear()

    def _show(self, lines: list[Line]) -> None:
        for line in lines:
            style = STYLES[line.level]
            self.console.print(f"[{style}]{line.text}[/]" if style else line.text)

    def _log_event(self, now: float, level: str, text: str) -> None:
        if self.events is not None:
            self.events.write(f"{now:10.3f} {level:7} {text}\n")

    def _restore_streams(self) -> None:
        """PX4's default stream rates back on every vehicle the GCS set streams on (connected,
        or asked on a slow link before its heartbeat), once, without waiting for the ACKs: the
        GCS is leaving and the rates are a courtesy to the next client, never a safety matter."""
        for vehicle in self.fleet.vehicles:
            for msg in vehicle.stream_restores():
                vehicle.send(msg)
            self._flush_vehicle(vehicle)

    def _pace(self, links: list[Link], now: float) -> None:
        """Read ``links`` once a tick where they can be (gcs.mavlink.datagrams: one wake-up a
        tick, where every burst cost one); ``now``: wall seconds (time.monotonic())."""
        self._pacing = [
            _Pacing(link, True, now, link.read_now()[0]) for link in links if link.pace(True)
        ]

    def _read_paced(self, now: float) -> None:
        """Take what the paced links hold, at wall time ``now``. A link whose traffic a period
        fills half of what its kernel buffer holds goes back to reading on arrival: the buffer
        would drop datagrams before the next tick. It is read once a tick again when its
        traffic falls under a quarter (PX4's default streams at connection, then the few the
        station asks for). The traffic is a rate over the time since the last read, so a
        backlog (what queued while the station started or a tick was held up) is not taken for
        one period's."""
        period = 1.0 / (self.rate_hz * self.clock.scale)
        for pacing in self._pacing:
            total, capacity = pacing.link.read_now()
            per_period = (total - pacing.total) * period / max(now - pacing.t, period)
            pacing.t, pacing.total = now, total
            url = pacing.link.endpoint.url
            if pacing.paced and per_period > capacity // 2:
                self.console.print(
                    f"[yellow]{url}: {per_period:.0f} datagrams a period, more than half of what "
                    f"its receive buffer holds (~{capacity}); reading them on arrival (a larger "
                    "net.core.rmem_max lets the GCS read once a tick)[/]"
                )
            elif not pacing.paced and per_period < capacity // 4:
                self.console.print(
                    f"[dim]{url}: {per_period:.0f} datagrams a period, under a quarter of its "
                    "receive buffer; reading them once a tick again[/]"
                )
            else:
                continue
            pacing.paced = not pacing.paced
            pacing.link.pace(pacing.paced)

    def _heartbeat(self) -> None:
        msg = mavlink.MAVLink_heartbeat_message(
            px4.MAV_TYPE_GCS, px4.MAV_AUTOPILOT_INVALID, 0, 0, px4.SystemStatus.ACTIVE, 3
        )
        # Once to every address a vehicle spoke from, and once to every link with one fixed peer
        # (udpout, TCP, serial), heard from or not: PX4 learns where we are from our heartbeat.
        targets = {(lk, None if lk.point_to_point else a) for lk, a in self.routes.values()}
        targets |= {(lk, None) for lk in self.links if lk.point_to_point}
        for link, addr in targets:
            link.send(msg, addr)

    def _interrupt(self) -> None:
        if self._leaving:
            return
        self._interrupts += 1
        if self._interrupts == 1:
            self.sequence.abort(self.clock.now(), "Ctrl-C")
            self._flush()  # the NAV_LANDs now, not at the next tick
        else:
            self.console.print("[bold red]second Ctrl-C: leaving without waiting for landing[/]")
            self._stop.set()

    # ------------------------------------------------------------------ the flight
    async def run(self, report_path: Path | None = None) -> dict[str, Any]:
        """Fly the mission; returns the report (also written to ``report_path``)."""
        loop = asyncio.get_running_loop()
        log_dir = self.options.log_dir
        if log_dir is not None:
            self.tlog = Tlog(log_dir / "flight.tlog")
            self.events = (log_dir / EVENTS_LOG).open("w", buffering=1)
        error: str | None = None
        try:
            self.sequence.warm_up()
            for url in self.options.urls or default_urls(self.mission.n):
                link = Link(
                    parse_url(url),
                    self._on_message,
                    signing_key=self.options.signing_key,
                    tlog=self.tlog,
                    wanted=self.wanted,
                    on_states=self._on_states,
                )
                self.links.append(await link.open())
            if not self.options.vehicle_clock:  # a vehicle clock only moves as states come in
                self._pace(self.links, time.monotonic())
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(signal.SIGINT, self._interrupt)
            # What exists now lives the whole flight (the mission, the fleet, numba's and
            # pymavlink's objects): frozen out of the collector's sight, a full collection scans
            # only what the flight makes, instead of stalling a tick at 254 vehicles (41 ms).
            gc.freeze()
            await self._schedule()
        except BaseException as exc:
            error = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            self._leaving = True
            gc.unfreeze()  # a station run in a longer process (the tests) leaves it as it was
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.remove_signal_handler(signal.SIGINT)
            self._restore_streams()
            for link in self.links:
                link.close()
            self.recorder.close()
            self._show(self.digest.flush())
            if self.tlog is not None:
                self.tlog.close()
            if self.events is not None:
                self.events.close()
            # Written even when the flight ends in an exception or a cancellation: what was
            # measured so far is never lost.
            extra = self._outcome(error)
            report = self.recorder.summary() | extra
            if report_path is not None:
                self.recorder.write(report_path, extra)
        return report

    def _outcome(self, error: str | None = None) -> dict[str, Any]:
        seq = self.sequence
        outcome, reasons = seq.verdict()
        return {
            "outcome": "error" if error else outcome,
            "failure": error or seq.failure,
            "reasons": {str(sysid): why for sysid, why in reasons.items()},
            "phase": seq.phase.value,
            "placement": self.fleet.placement,
            "released": [v.sysid for v in self.fleet.vehicles if v.released],
            "landed_disarmed": all(not v.armed for v in self.fleet.vehicles),
            "malformed_datagrams": sum(link.malformed for link in self.links),
            "messages_received": sum(link.received for link in self.links),
            "messages_ignored": sum(link.ignored for link in self.links),  # valid, never read
            "messages_sent": sum(link.sent for link in self.links),
            "messages_dropped": sum(link.dropped for link in self.links),
            "foreign_messages": self.fleet.dropped_by_kind(fleet_module.UNKNOWN_SYSID),
            "spoofed_messages": self.fleet.dropped_by_kind(fleet_module.SPOOFED),
            "unknown_messages": self.unknown_messages,
            "dropped_by_peer": _by_peer(self.fleet.dropped),
            "rejected_values": {
                str(v.sysid): dict(v.rejected) for v in self.fleet.vehicles if v.rejected
            },
            "overruns": self.recorder.skipped_ticks,
            "clock_samples_rejected": self.clock.rejected,
        }

    async def _schedule(self) -> None:
        period = 1.0 / self.rate_hz
        next_heartbeat = 0.0
        live = Live(console=self.console, auto_refresh=False, transient=False)
        show = self.options.live and self.console.is_terminal
        last_status = -1.0
        # The first deadline is now: the warm-up and the links' opening are not late ticks.
        k = math.ceil(self.clock.now() / period)
        with live if show else contextlib.nullcontext():
            while not self._stop.is_set() and not self.sequence.finished:
                jitter_ms = await self.clock.wait_until(k * period)
                self._read_paced(time.monotonic())
                now = self.clock.now()
                if now >= next_heartbeat:
                    next_heartbeat = now + HEARTBEAT_PERIOD_S
                    self._heartbeat()
                tick = self.sequence.tick(now)
                self._flush()
                self.recorder.record(tick, jitter_ms, self.clock.vehicle_s)
                if show and time.monotonic() - last_status >= STATUS_PERIOD_S:
                    last_status = time.monotonic()
                    live.update(
                        status_table(self.fleet, self.recorder, self.sequence.phase.value, now),
                        refresh=True,
                    )
                # Absolute deadlines: the next tick is the next one not already in the past.
                k += 1
                late = int((self.clock.now() - k * period) // period)
                if late > 0:
                    self.recorder.skipped(late)
                    k += late


def _by_peer(dropped: Counter[tuple[Addr, str]]) -> dict[str, dict[str, int]]:
    """The fleet's drop counters as {"host:port": {kind: count}} for the report."""
    out: dict[str, dict[str, int]] = {}
    for (addr, kind), count in sorted(dropped.items()):
        out.setdefault(f"{addr[0]}:{addr[1]}", {})[kind] = count
    return out
