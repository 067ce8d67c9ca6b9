"""``python -m sim serve``: N emulated PX4 vehicles over MAVLink/UDP (docs/emulator.md).

The one clock: emulator time advances in control ticks (10 ms) of the fleet, paced against the
event loop's monotonic clock times ``--speed`` (``max`` runs as fast as the CPU allows, yielding
to the sockets between batches). Incoming datagrams are handled on arrival, at the current
emulator time. SIGINT / SIGTERM stop it cleanly; user mistakes give one line, no traceback.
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

import numpy as np

from gcs import px4
from gcs.codec import load_signing_key
from gcs.mission import Mission, MissionError, VehicleModel, load_mission
from sim.disturbances import ErrorModel
from sim.dynamics import vehicle_airframe
from sim.fleet import Fleet, FleetOptions
from sim.links import Links, TruthLink

# At most this many ticks between two looks at the sockets when behind: catching up in small
# steps keeps the emulator clock smooth for a GCS that follows time_boot_ms.
BATCH_TICKS = 2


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
        help="vehicle i binds PORT+i (default 14580, PX4's)",
    )
    p.add_argument(
        "--remote-port",
        type=_port,
        default=px4.API_REMOTE_PORT_BASE,
        metavar="PORT",
        help="vehicle i sends to PORT+i (default 14540, PX4's)",
    )
    p.add_argument(
        "--remote-port-max",
        type=_port,
        default=px4.API_REMOTE_PORT_MAX,
        metavar="PORT",
        help="cap of the remote port (default 14549 like PX4)",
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
        help="shared mode: where to send until someone talks (default remote-host:14550)",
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
        "--remote-host, like SIH's display link (default 19410; 0 = off)",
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
        mission = load_mission(args.mission)
        return mission.initial_positions, mission.sysids(), mission
    if args.vehicles < 1:
        raise ValueError("--vehicles must be at least 1")
    n = args.vehicles
    positions = np.zeros((n, 3))
    positions[:, 0] = 5.0 * np.arange(n)  # 5 m apart eastwards
    return positions, [px4.system_id(i) for i in range(n)], None


class _Control(asyncio.DatagramProtocol):
    """The fault control socket: one JSON object per datagram, answered with ok / error."""

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            change = json.loads(data)
            if not isinstance(change, dict):
                raise ValueError("expected a JSON object")
            self.fleet.faults.apply(change)
            reply = {"ok": True, "t": self.fleet.t}
        except ValueError as exc:
            reply = {"error": str(exc)}
        assert self.transport is not None
        self.transport.sendto(json.dumps(reply).encode(), addr)


async def _serve(args: argparse.Namespace, fleet: Fleet, signing_key: bytes | None) -> int:
    loop = asyncio.get_running_loop()
    links = Links(fleet.sysids, lambda i, msg: links.send(fleet.receive(i, msg)), signing_key)
    if args.shared_port is not None:
        remote = args.shared_remote or (args.remote_host, 14550)
        await links.open_shared(args.bind, args.shared_port, remote)
    else:
        await links.open_per_vehicle(
            args.bind, args.local_port, args.remote_host, args.remote_port, args.remote_port_max
        )
    truth = None
    if args.truth_port:
        truth = await TruthLink.open(args.remote_host, args.truth_port)
    control = None
    if args.control_port is not None:
        try:
            control, _ = await loop.create_datagram_endpoint(
                lambda: _Control(fleet), local_addr=(args.bind, args.control_port)
            )
        except OSError as exc:
            raise OSError(
                exc.errno, f"cannot bind {args.bind}:{args.control_port}: {exc.strerror}"
            ) from exc
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    ports = links.local_ports()
    print(
        f"sim serve: {fleet.n} vehicles, sysids {fleet.sysids[0]}..{fleet.sysids[-1]}, "
        f"ports {ports[0]}..{ports[-1]}, speed {args.speed}"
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
                links.send(fleet.tick())
                if truth is not None:
                    truth.send(fleet.truth())
                ticks += 1
            if ticks < BATCH_TICKS and math.isfinite(args.speed):
                wait = (fleet.t + dt - (loop.time() - start) * args.speed) / args.speed
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=max(wait, 0.0))
            else:
                await asyncio.sleep(0)  # behind (or flat out): let the sockets in
    finally:
        wall = loop.time() - start
        links.close()
        if truth is not None:
            truth.close()
        if control is not None:
            control.close()
        s = links.stats
        rejected = f" rejected-by-signing {s['rejected']}" if signing_key is not None else ""
        with contextlib.suppress(OSError):  # stdout may be a pipe nobody reads any more
            print(
                f"sim serve: stopped at t={fleet.t:.2f} s after {wall:.2f} s wall; rx {s['rx']} "
                f"tx {s['tx']} malformed {s['malformed']}{rejected} "
                f"dropped-by-faults {fleet.faults.dropped}",
                flush=True,
            )
    return 0


def fleet_options(args: argparse.Namespace, vehicle: VehicleModel) -> FleetOptions:
    """The emulator's options from the command line and the mission's ``[vehicle]``."""
    estimator = vehicle.estimator
    if args.noise is not None:
        estimator = estimator.model_copy(
            update={"white_position_m": args.noise, "white_velocity_mps": args.noise}
        )
    options = FleetOptions(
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
    """Start the emulator; returns the process exit code."""
    try:
        positions, sysids, mission = _positions(args)
        if args.shared_port is None and args.local_port + len(sysids) - 1 > 65535:
            raise ValueError(f"--local-port {args.local_port} + {len(sysids)} vehicles > 65535")
        options = fleet_options(args, VehicleModel() if mission is None else mission.vehicle)
        key = None if args.signing_key is None else load_signing_key(args.signing_key)
        fleet = Fleet(positions, sysids, options, unix_boot_s=time.time())
        if key is not None:
            for face in fleet.faces:
                face.sign_with(key)
        fleet.warm_up()
        if args.fault_script is not None:
            fleet.faults.load_script(args.fault_script.read_text(encoding="utf-8"))
        return asyncio.run(_serve(args, fleet, key))
    except (MissionError, ValueError, OSError) as exc:
        print(f"sim serve: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
