"""The asyncio ground station: links in, the sequence on a drift-free schedule, logs out.

This is the only module of the flight path with a clock and sockets. Per control tick it polls
every vehicle state machine, runs :class:`gcs.sequence.Sequence`, and sends what the vehicles
queued. The schedule uses absolute deadlines (tick k at t0 + k / rate), so delays never
accumulate; a late tick is recorded as jitter, a tick later than a whole period is skipped.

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
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink
from rich.console import Console
from rich.live import Live

from gcs import px4
from gcs.clock import VehicleClock, WallClock
from gcs.codec import Addr, Message, Tlog
from gcs.fleet import Fleet
from gcs.link import Link
from gcs.mission import Mission
from gcs.report import Recorder, status_table
from gcs.sequence import Config, Sequence
from gcs.urls import parse_url
from gcs.vehicle import Vehicle

HEARTBEAT_PERIOD_S = 1.0
STATUS_PERIOD_S = 0.25  # wall seconds between live-status refreshes


def default_urls(n: int) -> list[str]:
    """PX4 SITL's multi-instance layout: listen on 14540 + i for instance i (capped at 14549)."""
    ports = dict.fromkeys(px4.api_remote_port(i) for i in range(n))
    return [f"udpin://127.0.0.1:{port}" for port in ports]


@dataclass
class Options:
    """Everything ``python -m gcs fly`` decides."""

    urls: list[str] = field(default_factory=list)
    command: str = "acceleration"
    rate_hz: float = 50.0
    log_dir: Path | None = None
    arm: bool = True
    signing_key: bytes | None = None
    time_scale: float = 1.0
    vehicle_clock: bool = False
    live: bool = True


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
        self.fleet = Fleet(
            n,
            None if assign == "discovery" else mission.sysids(),
            mission.initial_positions,
            stale_after_s=0.5,
        )
        self.sequence = Sequence.for_mission(
            mission,
            self.fleet,
            Config(command=options.command, arm=options.arm),  # type: ignore[arg-type]
        )
        self.recorder = Recorder(
            options.log_dir, mission.name, options.command, options.rate_hz, self.fleet
        )
        self.links: list[Link] = []
        self.routes: dict[int, tuple[Link, Addr]] = {}
        self.tlog: Tlog | None = None
        self.foreign = 0
        self.overruns = 0
        self._interrupts = 0
        self._stop = asyncio.Event()

    # ------------------------------------------------------------------ I/O edges
    def _on_message(self, link: Link, msg: Message, addr: Addr) -> None:
        sysid = msg.get_srcSystem()
        is_autopilot = (
            msg.get_type() == "HEARTBEAT"
            and msg.get_srcComponent() == px4.MAV_COMP_ID_AUTOPILOT1
            and msg.autopilot != px4.MAV_AUTOPILOT_INVALID
        )
        vehicle = self.fleet.vehicle_for(sysid, is_autopilot)
        if vehicle is None:
            self.foreign += 1
            return
        self.routes[sysid] = (link, addr)
        self.clock.observe(msg)
        vehicle.handle(msg, self.clock.now())
        self._flush_vehicle(vehicle)  # answers (requests on connect) go out at once

    def _flush_vehicle(self, vehicle: Vehicle) -> None:
        """Send what one vehicle queued and print its notices."""
        out, notices = vehicle.drain()
        route = self.routes.get(vehicle.sysid)
        if route is not None:
            link, addr = route
            for msg in out:
                link.send(msg, addr)
        for notice in notices:
            style = {"info": "", "warning": "yellow", "error": "bold red"}[notice.level]
            self.console.print(f"[{style}]{notice}[/]" if style else str(notice))

    def _flush(self) -> None:
        """Send every queued message and print every notice."""
        for vehicle in self.fleet.vehicles:
            self._flush_vehicle(vehicle)
        for text in self.sequence.messages:
            self.console.print(f"[bold]{text}[/]")
        self.sequence.messages.clear()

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
        self._interrupts += 1
        if self._interrupts == 1:
            self.sequence.abort(self.clock.now(), "Ctrl-C")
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
        error: str | None = None
        try:
            self.sequence.warm_up()
            for url in self.options.urls or default_urls(self.mission.n):
                link = Link(
                    parse_url(url),
                    self._on_message,
                    signing_key=self.options.signing_key,
                    tlog=self.tlog,
                )
                self.links.append(await link.open())
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(signal.SIGINT, self._interrupt)
            await self._schedule()
        except BaseException as exc:
            error = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.remove_signal_handler(signal.SIGINT)
            for link in self.links:
                link.close()
            self.recorder.close()
            if self.tlog is not None:
                self.tlog.close()
            # Written even when the flight ends in an exception or a cancellation: what was
            # measured so far is never lost.
            extra = self._outcome(error)
            report = self.recorder.summary() | extra
            if report_path is not None:
                self.recorder.write(report_path, extra)
        return report

    def _outcome(self, error: str | None = None) -> dict[str, Any]:
        seq = self.sequence
        outcome = "aborted" if seq.aborted else ("failed" if seq.failure else "ok")
        return {
            "outcome": "error" if error else outcome,
            "failure": error or seq.failure,
            "phase": seq.phase.value,
            "placement": self.fleet.placement,
            "released": [v.sysid for v in self.fleet.vehicles if v.released],
            "landed_disarmed": all(not v.armed for v in self.fleet.vehicles),
            "malformed_datagrams": sum(link.malformed for link in self.links),
            "messages_received": sum(link.received for link in self.links),
            "messages_sent": sum(link.sent for link in self.links),
            "messages_dropped": sum(link.dropped for link in self.links),
            "foreign_messages": self.foreign,
            "overruns": self.overruns,
        }

    async def _schedule(self) -> None:
        period = 1.0 / self.options.rate_hz
        next_heartbeat = 0.0
        live = Live(console=self.console, auto_refresh=False, transient=False)
        show = self.options.live and self.console.is_terminal
        last_status = -1.0
        k = 0
        with live if show else contextlib.nullcontext():
            while not self._stop.is_set() and not self.sequence.finished:
                jitter_ms = await self.clock.wait_until(k * period)
                now = self.clock.now()
                if now >= next_heartbeat:
                    next_heartbeat = now + HEARTBEAT_PERIOD_S
                    self._heartbeat()
                tick = self.sequence.tick(now)
                self._flush()
                self.recorder.record(tick, jitter_ms)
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
                    self.overruns += late
                    k += late
