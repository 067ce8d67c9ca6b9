"""``python -m sim serve``: N emulated PX4 vehicles over MAVLink/UDP (docs/emulator.md).

The one clock: emulator time advances in control ticks (10 ms) of the fleet, paced against the
event loop's monotonic clock times ``--speed`` (``max`` runs as fast as the CPU allows, yielding
to the sockets between batches). Incoming datagrams are handled on arrival, at the current
emulator time. SIGINT / SIGTERM stop it cleanly. The user's mistakes (:class:`UsageError`: the
command line, the mission, key and fault files, a port already taken) give one line and exit
code 2; anything else is a bug and shows its traceback, also when it happens in a packet
handler while serving (the emulator stops, exit code 1).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs.core.mission import Mission, MissionError, VehicleModel, load_mission
from gcs.mavlink import px4
from gcs.mavlink.codec import load_signing_key
from gcs.mavlink.datagrams import DatagramSocket
from gcs.mavlink.urls import LinkError
from sim.emulator.fleet import EmulatedFleet, FleetOptions
from sim.emulator.links import Links, TruthLink
from sim.emulator.mavface import API, GCS
from sim.model.disturbances import ErrorModel
from sim.model.dynamics import vehicle_airframe

# At most this many ticks between two looks at the sockets when behind: catching up in small
# steps keeps the emulator clock smooth for a GCS that follows time_boot_ms.
BATCH_TICKS = 2


class UsageError(Exception):
    """A mistake of the user's: one line on stderr, exit code 2 (never a traceback)."""


def _speed(text: str) -> float:
    if text == "max":
        return math.inf
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number or 'max': {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return value


def _port(text: str) -> int:
    if not text.isdigit() or not 0 <= int(text) <= 65535:
        raise argparse.ArgumentTypeError(f"not a UDP port (0-65535): {text!r}")
    return int(text)


def non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError("must be >= 0")
    return value


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``serve`` subcommand's options."""
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--mission", type=Path, metavar="FILE", help="vehicles and their positions")
    who.add_argument("--vehicles", type=int, metavar="N", help="N vehicles 5 m apart on a line")
    p.add_argument(
        "--speed",
        type=_speed,
        default=1.0,
        metavar="F",
        help="emulator seconds per wall second, or 'max' (default 1)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of noise, wind and faults")
    p.add_argument("--bind", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument(
        "--remote-host",
        default="127.0.0.1",
        help="where vehicles send until someone talks to them (default 127.0.0.1)",
    )
    p.add_argument(
        "--local-port",
        type=_port,
        default=px4.API_LOCAL_PORT_BASE,
        metavar="PORT",
        help=f"vehicle i binds PORT+i (default {px4.API_LOCAL_PORT_BASE}, PX4's)",
    )
    p.add_argument(
        "--remote-port",
        type=_port,
        default=px4.API_REMOTE_PORT_BASE,
        metavar="PORT",
        help=f"vehicle i sends to PORT+i (default {px4.API_REMOTE_PORT_BASE}, PX4's)",
    )
    p.add_argument(
        "--remote-port-max",
        type=_port,
        default=px4.API_REMOTE_PORT_MAX,
        metavar="PORT",
        help=f"cap of the remote port (default {px4.API_REMOTE_PORT_MAX} like PX4)",
    )
    p.add_argument(
        "--shared-port",
        type=_port,
        default=None,
        metavar="PORT",
        help="all vehicles on one UDP port, told apart by system id",
    )
    p.add_argument(
        "--shared-remote",
        type=_address,
        default=None,
        metavar="HOST:PORT",
        help=f"shared mode: where to send until someone talks (default remote-host:{px4.GCS_PORT})",
    )
    p.add_argument(
        "--gcs-link-port",
        type=_port,
        default=px4.GCS_PORT,
        metavar="PORT",
        help="PX4 SITL's GCS link: every vehicle also sends PX4's normal-mode streams to PORT "
        f"on --remote-host, where QGroundControl listens (default {px4.GCS_PORT})",
    )
    p.add_argument(
        "--gcs-link-local-port",
        type=_port,
        default=px4.GCS_LINK_LOCAL_PORT_BASE,
        metavar="PORT",
        help=f"vehicle i's GCS link binds PORT+i (default {px4.GCS_LINK_LOCAL_PORT_BASE}, PX4's)",
    )
    p.add_argument(
        "--gcs-link-rates",
        choices=tuple(px4.GCS_LINK_STREAM_SETS),
        default="normal",
        help="the GCS link's streams: normal (default), PX4's normal mode (GLOBAL_POSITION_INT "
        "5 Hz); sitl, PX4 SITL's seven 50 Hz raises on top (smoother tracks, 7x the traffic)",
    )
    p.add_argument(
        "--no-gcs-link",
        action="store_true",
        help="no GCS link: only the API link (and SIH's display link) per vehicle",
    )
    p.add_argument(
        "--home",
        type=float,
        nargs=3,
        default=list(px4.DEFAULT_HOME),
        metavar=("LAT", "LON", "ALT"),
        help="fleet reference (PX4's default home)",
    )
    p.add_argument(
        "--ideal",
        action="store_true",
        help="the idealised vehicle of Eq. 4 for teaching and debugging: no drag, damping or "
        "thrust lag, a fast attitude loop, the truth as the estimate (default: PX4 SITL's SIH "
        "quadrotor and EKF-like estimate, from the mission's [vehicle])",
    )
    p.add_argument(
        "--noise",
        type=non_negative,
        default=None,
        metavar="SIGMA",
        help="white noise on reported position (m) and velocity (m/s), replacing the "
        "mission's [vehicle.estimator] white noise",
    )
    p.add_argument(
        "--truth-port",
        type=_port,
        default=px4.TRUTH_REMOTE_PORT_BASE,
        metavar="PORT",
        help="vehicle i sends its ground truth (HIL_STATE_QUATERNION, 25 Hz) to PORT+i on "
        f"--remote-host, like SIH's display link (default {px4.TRUTH_REMOTE_PORT_BASE}; 0 = off)",
    )
    p.add_argument(
        "--wind",
        type=non_negative,
        default=0.0,
        metavar="SIGMA",
        help="gust acceleration sigma (m/s^2); default off",
    )
    p.add_argument(
        "--fault-script",
        type=Path,
        default=None,
        metavar="FILE",
        help="JSON list of timed link faults (docs/emulator.md)",
    )
    p.add_argument(
        "--control-port",
        type=_port,
        default=None,
        metavar="PORT",
        help="UDP port on --bind taking JSON fault commands at run time",
    )
    p.add_argument(
        "--duration", type=float, default=None, metavar="S", help="stop after S emulator seconds"
    )
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop when the process that started this one exits (for launchers and tests: no "
        "emulator left running after its ground station is gone)",
    )
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key, the GCS's format (32 raw bytes, 64 hex digits or a "
        "passphrase): every vehicle signs what it sends and drops unsigned or wrongly signed "
        "packets, like PX4 with a key on its SD card",
    )


def _positions(args: argparse.Namespace) -> tuple[np.ndarray, list[int], Mission | None]:
    if args.mission is not None:
        mission = load_mission(args.mission, study=False)
        return mission.initial_positions, mission.sysids(), mission
    if not 1 <= args.vehicles <= 255:
        raise UsageError(f"--vehicles must be 1..255 (MAVLink system ids), got {args.vehicles}")
    n = args.vehicles
    positions = np.zeros((n, 3))
    positions[:, 0] = 5.0 * np.arange(n)  # 5 m apart eastwards
    return positions, [px4.system_id(i) for i in range(n)], None


class _Control:
    """The fault control socket: one JSON object per datagram, answered with ok / error."""

    def __init__(self, fleet: EmulatedFleet) -> None:
        self.fleet = fleet
        self.socket: DatagramSocket | None = None

    def received(self, data: bytes, addr: tuple[str, int]) -> None:
        reply: dict[str, object]
        try:
            change = json.loads(data)
            if not isinstance(change, dict):
                raise ValueError("expected a JSON object")
            self.fleet.faults.apply(change)
            reply = {"ok": True, "t": self.fleet.t}
        except ValueError as exc:
            reply = {"error": str(exc)}
        if self.socket is not None:
            self.socket.send(json.dumps(reply).encode(), addr)


async def _serve(args: argparse.Namespace, fleet: EmulatedFleet, signing_key: bytes | None) -> int:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    bugs: list[BaseException] = []

    def on_error(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        # An exception escaping a callback (a packet handler, the control socket) is a bug:
        # stop and show it, rather than log it and serve on in a state nobody knows.
        exc = context.get("exception")
        if exc is None or isinstance(exc, OSError):  # a socket's trouble: asyncio's own log
            loop.default_exception_handler(context)
            return
        bugs.append(exc)
        stop.set()

    loop.set_exception_handler(on_error)
    links = Links(
        fleet.sysids,
        lambda i, msg: links.send(fleet.receive(i, msg)),
        signing_key,
        lambda vehicles, rows: links.send(fleet.receive_position_targets(vehicles, rows)),
    )
    gcs_links = Links(
        fleet.sysids, lambda i, msg: gcs_links.send(fleet.receive(i, msg, GCS)), signing_key
    )
    truth = None
    control = None
    try:  # the sockets: a port taken or an address not ours is the user's to fix
        if args.shared_port is not None:
            remote = args.shared_remote or (args.remote_host, px4.GCS_PORT)
            await links.open_shared(args.bind, args.shared_port, remote)
        else:
            await links.open_per_vehicle(
                args.bind, args.local_port, args.remote_host, args.remote_port, args.remote_port_max
            )
        if fleet.links > 1:
            await _open_gcs_link(args, fleet, gcs_links)
        if args.truth_port:
            truth = await TruthLink.open(args.remote_host, args.truth_port)
        if args.control_port is not None:
            where = (args.bind, args.control_port)
            try:
                handler = _Control(fleet)
                control = handler.socket = await DatagramSocket.open(handler.received, local=where)
            except OSError as exc:
                message = f"cannot bind {where[0]}:{where[1]}: {exc.strerror}"
                raise OSError(exc.errno, message) from None
    except OSError as exc:
        links.close()
        gcs_links.close()
        if truth is not None:
            truth.close()
        raise UsageError(exc.strerror or str(exc)) from None
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    ports = links.local_ports()
    gcs_ports = gcs_links.local_ports()
    print(
        f"sim serve: {fleet.n} vehicles, sysids {fleet.sysids[0]}..{fleet.sysids[-1]}, "
        f"ports {ports[0]}..{ports[-1]}, speed {args.speed}"
        + (
            f", GCS link ports {gcs_ports[0]}..{gcs_ports[-1]} to "
            f"{args.remote_host}:{args.gcs_link_port}"
            if gcs_ports
            else ""
        )
        + (", signing" if signing_key is not None else ""),
        flush=True,
    )
    dt = fleet.options.control_dt
    start = loop.time()
    parent = os.getppid()
    try:
        while not stop.is_set():
            if args.duration is not None and fleet.t >= args.duration:
                break
            if args.exit_with_parent and os.getppid() != parent:
                # Nobody may read stdout any more (a pipe to the dead parent): say it if it can be.
                with contextlib.suppress(OSError):
                    print("sim serve: the parent process is gone; stopping", flush=True)
                break
            target = (loop.time() - start) * args.speed
            ticks = 0
            while fleet.t + dt <= target + 1e-9 and ticks < BATCH_TICKS:
                out = fleet.tick()
                links.send(out[API])
                if fleet.links > 1:
                    gcs_links.send(out[GCS])
                if truth is not None:
                    truth.send(fleet.truth())
                ticks += 1
            if ticks < BATCH_TICKS and math.isfinite(args.speed):
                wait = (fleet.t + dt - (loop.time() - start) * args.speed) / args.speed
                with contextlib.suppress(TimeoutError):  # not wait_for: see gcs.clock
                    async with asyncio.timeout(max(wait, 0.0)):
                        await stop.wait()
            else:
                await asyncio.sleep(0)  # behind (or flat out): let the sockets in
    finally:
        wall = loop.time() - start
        links.close()
        gcs_links.close()
        if truth is not None:
            truth.close()
        if control is not None:
            control.close()
        s = links.stats
        rejected = f" rejected-by-signing {s['rejected']}" if signing_key is not None else ""
        g = gcs_links.stats
        gcs = (
            f"; GCS link rx {g['rx']} tx {g['tx']} malformed {g['malformed']} "
            f"unreachable {gcs_links.send_errors}"
            if fleet.links > 1
            else ""
        )
        with contextlib.suppress(OSError):  # stdout may be a pipe nobody reads any more
            print(
                f"sim serve: stopped at t={fleet.t:.2f} s after {wall:.2f} s wall; rx {s['rx']} "
                f"tx {s['tx']} malformed {s['malformed']}{rejected} "
                f"dropped-by-faults {fleet.faults.dropped}{gcs}",
                flush=True,
            )
        loop.set_exception_handler(None)
    if bugs:
        raise bugs[0]
    return 0


async def _open_gcs_link(args: argparse.Namespace, fleet: EmulatedFleet, links: Links) -> None:
    """PX4 SITL's GCS link of every vehicle: bind ``--gcs-link-local-port`` + i, send to
    ``--gcs-link-port``. A port already taken (another emulator, a PX4 SITL) turns the GCS link
    off with one line on stderr, as PX4 runs on when one of its links cannot bind: the flight
    on the API link does not depend on it."""
    try:
        await links.open_per_vehicle(
            args.bind,
            args.gcs_link_local_port,
            args.remote_host,
            args.gcs_link_port,
            args.gcs_link_port,  # every vehicle to the same port, as PX4 SITL's instances
        )
    except OSError as exc:
        fleet.close_gcs_link()
        print(f"sim serve: GCS link off: {exc.strerror}", file=sys.stderr, flush=True)


def fleet_options(args: argparse.Namespace, vehicle: VehicleModel) -> FleetOptions:
    """The emulator's options from the command line and the mission's ``[vehicle]``."""
    estimator = vehicle.estimator
    if args.noise is not None:
        estimator = estimator.model_copy(
            update={"white_position_m": args.noise, "white_velocity_mps": args.noise}
        )
    options = FleetOptions(
        # The GCS link needs a port per vehicle; behind one shared port (a router) there is one
        # endpoint already, 14550 by default.
        gcs_link=(
            None
            if args.no_gcs_link or args.shared_port is not None
            else px4.GCS_LINK_STREAM_SETS[args.gcs_link_rates]
        ),
        reference=tuple(args.home),
        seed=args.seed,
        wind_mps2=args.wind,
        airframe=vehicle_airframe(vehicle, real=True),
        errors=ErrorModel.from_mission(estimator),
    )
    if args.ideal:
        options = options.idealised()
        if args.noise is not None:
            options = replace(options, errors=ErrorModel.from_mission(estimator).white_only())
    return options


def run(args: argparse.Namespace) -> int:
    """Start the emulator; returns the process exit code. The user's mistakes are one line on
    stderr (exit code 2); anything else is a bug, and keeps its traceback."""
    try:
        return _run(args)
    except UsageError as exc:
        print(f"sim serve: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


def _run(args: argparse.Namespace) -> int:
    try:
        positions, sysids, mission = _positions(args)
        key = None if args.signing_key is None else load_signing_key(args.signing_key)
    except (MissionError, LinkError) as exc:
        raise UsageError(str(exc)) from None
    script = None
    if args.fault_script is not None:
        try:
            script = args.fault_script.read_text(encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"--fault-script {args.fault_script}: {exc.strerror}") from None
    if args.shared_port is None:
        for option, base in (("--local-port", args.local_port), ("--gcs-link-local-port", None)):
            base = args.gcs_link_local_port if base is None and not args.no_gcs_link else base
            if base is not None and base + len(sysids) - 1 > 65535:
                raise UsageError(f"{option} {base} + {len(sysids)} vehicles > 65535")
    options = fleet_options(args, VehicleModel() if mission is None else mission.vehicle)
    fleet = EmulatedFleet(positions, sysids, options, unix_boot_s=time.time())
    if key is not None:
        for face in fleet.faces:
            face.sign_with(key)
    if script is not None:
        try:
            fleet.faults.load_script(script)
        except ValueError as exc:  # not JSON (JSONDecodeError is one), or not faults
            raise UsageError(f"--fault-script {args.fault_script}: {exc}") from None
    fleet.warm_up()
    return asyncio.run(_serve(args, fleet, key))
