"""``python -m gcs``: fly a formation mission over MAVLink, or demo it against the emulator.

Exit codes: 0 flown and landed, 1 the flight failed (the report says which vehicle and step),
2 a user mistake (one line on stderr, never a traceback), 130 interrupted (everyone landed).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import json
import re
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO, Literal

from rich.console import Console

from gcs import __version__, budget, figures, flightlog, mission_tool, plot
from gcs.budget import BudgetError
from gcs.bundled import missions_dir
from gcs.core.mission import LAWS, Mission, MissionError, load_mission
from gcs.mavlink import px4
from gcs.mavlink.codec import load_signing_key
from gcs.mavlink.urls import LinkError, parse_url
from gcs.report import report_table
from gcs.sequence import CONNECT_STEP_TIMEOUT_S
from gcs.setpoints import COMMAND_KINDS
from gcs.station import Options, Station, link_capacity

DEFAULT_DEMO_MISSION = missions_dir() / "cube.toml"
EMULATOR_START_S = 600.0  # a cold numba cache on a slow machine; a warm start takes ~2 s
READY = re.compile(rb"sim serve: \d+ vehicles")  # the emulator's banner once it serves
PIPE_WIDTH = 120  # the report table's width in a pipe or a log (rich's default is 80)
# Exit codes: the outcome of the flight (docs/gcs.md, "Outcomes"); 2 is a usage error.
EXIT_CODES = {"ok": 0, "failed": 1, "error": 1, "degraded": 3, "aborted": 130}


class UsageError(Exception):
    """A mistake on the command line: printed as one line, exit code 2."""


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _add_flight_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--command",
        choices=COMMAND_KINDS,
        help="setpoint type streamed to the vehicles (default: the mission's, else acceleration)",
    )
    p.add_argument("--law", choices=LAWS, help="override the mission's formation law")
    p.add_argument(
        "--rate", type=_positive, metavar="HZ", help="control rate (default: mission, else 50)"
    )
    p.add_argument(
        "--log",
        type=Path,
        metavar="DIR",
        help="directory for flight.tlog, ticks.csv and report.json (default: logs/MISSION-TIME)",
    )
    p.add_argument("--no-arm", action="store_true", help="connect, check and stream; never arm")
    p.add_argument(
        "--connect-timeout",
        type=_positive,
        default=CONNECT_STEP_TIMEOUT_S,
        metavar="S",
        help=f"seconds to wait for every vehicle's heartbeat, state and parameters (default "
        f"{CONNECT_STEP_TIMEOUT_S:g}; a SITL with a 3-D simulator, or an emulator's first start, "
        "may need more)",
    )
    p.add_argument("--signing-key", type=Path, metavar="FILE", help="MAVLink 2 signing key")
    p.add_argument("--no-status", action="store_true", help="no live status table")
    p.add_argument(
        "--no-plot", action="store_true", help="no figures at the end (python -m gcs plot LOGDIR)"
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="also print the report as JSON on stdout (it is always in LOGDIR/report.json)",
    )
    p.add_argument(
        "--link-bps",
        type=_positive,
        metavar="BPS",
        help="capacity of a slow link all vehicles share, bit/s (a 57600-baud radio: 57600); "
        "the control rate is lowered to what it carries, or the flight refused (a serial URL's "
        "baud rate is used unasked)",
    )
    p.add_argument(
        "--streams",
        choices=("px4", "minimal"),
        help="px4: PX4's streams minus the fast ones never read (default); minimal: the state "
        "and 1 Hz health only (the default on a slow link)",
    )
    p.add_argument(
        "--state-rate",
        type=_positive,
        metavar="HZ",
        help="rate of LOCAL_POSITION_NED and ATTITUDE asked of each vehicle (default "
        f"{px4.CONTROL_STREAM_RATES_HZ['LOCAL_POSITION_NED']:g}, at least the control rate); "
        "twice the control rate halves how long a state waits for its tick, for more traffic",
    )
    p.add_argument(
        "--second-path",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also take a vehicle's packets from this address (the same vehicles behind "
        "mavlink-router); otherwise a vehicle is pinned to where its first heartbeat came from",
    )


def _add_connect(p: argparse.ArgumentParser, help_text: str) -> None:
    p.add_argument("--connect", action="append", metavar="URL", help=help_text)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gcs",
        description="Ground station flying PX4 multirotors in formation over MAVLink.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="cmd", required=True, metavar="{fly,demo,plot,mission}")

    fly = sub.add_parser("fly", help="fly a mission file against PX4 vehicles (SITL or real)")
    fly.add_argument("mission", type=Path, help="mission file (missions/*.toml)")
    _add_connect(
        fly,
        "udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT, tcpin://HOST:PORT or "
        "serial:///dev/DEVICE[:BAUD] (serial://COMn[:BAUD] on Windows; MAVSDK's spellings); "
        f"repeatable (default: udpin://127.0.0.1:{px4.API_REMOTE_PORT_BASE}+i for vehicle i, "
        "PX4 SITL's layout)",
    )
    fly.add_argument(
        "--time-scale",
        type=_positive,
        default=1.0,
        help="GCS clock rate for an emulator run at --speed F (default 1: real time)",
    )
    fly.add_argument(
        "--clock",
        choices=("wall", "vehicle"),
        default="wall",
        help="wall (default; real vehicles) or vehicle: follow the time_boot_ms of an emulator "
        "that runs all its vehicles on one clock",
    )
    _add_flight_options(fly)

    demo = sub.add_parser("demo", help="start the bundled emulator and fly a mission against it")
    demo.add_argument(
        "mission", type=Path, nargs="?", default=DEFAULT_DEMO_MISSION, help="default: cube"
    )
    demo.add_argument(
        "--speed", type=_positive, default=1.0, help="emulator speed-up (the GCS follows it)"
    )
    _add_connect(
        demo,
        "where the GCS listens, as for fly; with --sim-arg=--remote-port=P the emulator sends "
        f"there instead of PX4 SITL's {px4.API_REMOTE_PORT_BASE}+i",
    )
    demo.add_argument(
        "--no-study",
        action="store_true",
        help="do not set the flight beside the offline study of the same mission",
    )
    demo.add_argument(
        "--sim-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="extra argument for `python -m sim serve` (repeatable, e.g. --sim-arg=--seed=3)",
    )
    _add_flight_options(demo)
    plot.configure(sub)
    mission_tool.configure(sub)
    return parser


def _options(
    args: argparse.Namespace, mission: Mission, time_scale: float, vehicle_clock: bool
) -> Options:
    key = load_signing_key(args.signing_key) if args.signing_key else None
    urls = list(getattr(args, "connect", None) or [])
    for url in urls:
        parse_url(url)  # refuse a bad URL before anything starts
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    options = Options(
        urls=urls,
        command=args.command or mission.gcs.command,
        rate_hz=args.rate or mission.gcs.rate_hz,
        log_dir=args.log or Path("logs") / f"{mission.name}-{stamp}",
        arm=not args.no_arm,
        signing_key=key,
        time_scale=time_scale,
        vehicle_clock=vehicle_clock,
        live=not args.no_status,
        link_bps=args.link_bps,
        streams=args.streams,
        second_paths=[_host_port(text) for text in args.second_path],
        state_rate_hz=args.state_rate,
        connect_timeout_s=args.connect_timeout,
    )
    capacity = link_capacity(options)
    if args.state_rate is not None and capacity is not None:
        raise UsageError(
            f"--state-rate {args.state_rate:g}: a slow link's rates are planned from its "
            'capacity (docs/security.md, "Slow links"); leave it out'
        )
    if args.state_rate is not None and args.state_rate < options.rate_hz:
        raise UsageError(
            f"--state-rate {args.state_rate:g}: below the control rate ({options.rate_hz:g} Hz); "
            "ticks would take the same states again"
        )
    if capacity is not None:  # refuse a link too slow before anything starts
        budget.plan(mission.n, capacity, options.rate_hz, options.command, key is not None)
    return options


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--second-path {text!r}: expected HOST:PORT, e.g. 127.0.0.1:5760")
    return host, int(port)


async def _fly(mission: Mission, options: Options, console: Console) -> dict[str, Any]:
    station = Station(mission, options, console)
    assert options.log_dir is not None
    return await station.run(options.log_dir / "report.json")


class _EmulatorOutput:
    """Copies the emulator's output to its log file and notes when it says it serves."""

    def __init__(self, stream: asyncio.StreamReader, log: BinaryIO) -> None:
        self.stream = stream
        self.log = log
        self.ready = asyncio.Event()

    async def copy(self) -> None:
        while line := await self.stream.readline():
            self.log.write(line)
            self.log.flush()
            if READY.match(line):
                self.ready.set()


async def _demo(
    mission: Mission,
    mission_path: Path,
    options: Options,
    speed: float,
    sim_args: list[str],
    console: Console,
) -> dict[str, Any]:
    """Start ``python -m sim serve`` for the mission, fly it, stop the emulator."""
    assert options.log_dir is not None
    options.log_dir.mkdir(parents=True, exist_ok=True)
    sim_log = (options.log_dir / "sim.log").open("wb")
    cmd = [sys.executable, "-m", "sim", "serve", "--exit-with-parent"]
    cmd += ["--mission", str(mission_path)]
    cmd += ["--speed", f"{speed:g}", *sim_args]
    console.print(f"starting the emulator: {' '.join(cmd[1:])}")
    # Its own session: a terminal Ctrl-C reaches the GCS only, which lands everyone first and
    # then stops the emulator.
    proc = await asyncio.create_subprocess_exec(
        *cmd,
        stdin=asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT,
        start_new_session=True,
    )
    assert proc.stdout is not None
    output = _EmulatorOutput(proc.stdout, sim_log)
    copy = asyncio.ensure_future(output.copy())
    try:
        # The emulator compiles its kernels before it serves (tens of seconds on a first run):
        # fly only once it says it is up, or the GCS's heartbeat timeout runs out meanwhile.
        ready = asyncio.ensure_future(output.ready.wait())
        await asyncio.wait({ready, copy}, timeout=EMULATOR_START_S, return_when="FIRST_COMPLETED")
        ready.cancel()
        if not output.ready.is_set():
            see = f"(see {options.log_dir / 'sim.log'})"
            if copy.done():
                raise UsageError(
                    f"the emulator exited with code {await proc.wait()} before serving {see}"
                )
            raise UsageError(f"the emulator did not come up within {EMULATOR_START_S:g} s {see}")
        fly = asyncio.ensure_future(_fly(mission, options, console))
        exited = asyncio.ensure_future(proc.wait())
        done, _ = await asyncio.wait({fly, exited}, return_when=asyncio.FIRST_COMPLETED)
        if fly not in done:
            fly.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await fly
            raise UsageError(
                f"the emulator exited with code {proc.returncode} before the flight ended "
                f"(see {options.log_dir / 'sim.log'})"
            )
        return fly.result()
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGINT)
            try:
                await asyncio.wait_for(proc.wait(), 10.0)
            except TimeoutError:
                proc.kill()
                await proc.wait()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(copy, 5.0)
        sim_log.close()


def _beside_the_study(
    report: dict[str, Any], mission: Mission, ideal: bool, console: Console
) -> None:
    """Each vehicle's positional RMSE in the offline study of the same mission, law and
    adjacency under what the emulator's vehicles meet (docs/study.md, "What flight sees"): the
    ``px4`` conditions, the error as the vehicles' estimates report it, as the flight measures
    it; with ``--sim-arg=--ideal``, the idealised vehicle's attitude loop and the truth. Added
    to the report beside the flight's."""
    from sim.study import runner as study

    conditions: Literal["paper", "px4"] = "paper" if ideal else "px4"
    console.print(f"the offline study of the same mission ({conditions} conditions) ...")
    run = study.run(mission, attitude_loop="ideal" if ideal else None, conditions=conditions)
    key = "pos_rmse_m" if ideal else "seen_pos_rmse_m"
    for vehicle, uav in zip(report["vehicles"], run.summary()["uavs"], strict=True):
        vehicle["study_pos_rmse_m"] = uav[key]
    report["study"] = {
        "conditions": conditions,
        "law": mission.control.law,
        "adjacency": mission.graph.adjacency,
    }


def _print_report(report: dict[str, Any], console: Console) -> None:
    console.print(report_table(report))
    if report.get("failure"):
        console.print(f"[bold red]flight failed: {report['failure']}[/]")
    for sysid, why in report.get("reasons", {}).items():
        console.print(f"[yellow]vehicle {sysid}: {'; '.join(why)}[/]")


def _keep_mission(path: Path, log_dir: Path, overrides: list[str]) -> None:
    """The mission file beside the flight's logs (``gcs plot`` reads its edges and range)."""
    log_dir.mkdir(parents=True, exist_ok=True)
    head = f"# {path}, as flown by python -m gcs"
    head += f" with {' '.join(overrides)}\n" if overrides else "\n"
    (log_dir / flightlog.MISSION).write_text(head + path.read_text())


def _figures(log_dir: Path, console: Console) -> str:
    """The flight's figures (``gcs plot``); what the last line says about them."""
    try:
        plot.write_figures(flightlog.load(log_dir), log_dir)
    except (figures.FiguresUnavailable, flightlog.FlightLogError) as exc:
        console.print(f"[yellow]no figures: {exc}[/]")
        return "logs and report"
    return "logs, figures and report"


def _plot(args: argparse.Namespace) -> int:
    try:
        paths = plot.run(args)
    except (flightlog.FlightLogError, figures.FiguresUnavailable) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.cmd == "plot":
        return _plot(args)
    if args.cmd == "mission":
        return mission_tool.run(args, argv)
    # soft_wrap: a long line stays one line in a log or a pipe (rich wraps at 80 columns there).
    console = Console(stderr=True, soft_wrap=True)
    if not console.is_terminal:
        console.width = PIPE_WIDTH
    try:
        demo = args.cmd == "demo"
        # Only the study is bound by the study's cost (gcs.core.mission): a flight is not.
        mission = load_mission(args.mission, study=demo and not args.no_study).with_law(args.law)
        scale = args.speed if demo else args.time_scale
        # The bundled emulator runs every vehicle on one clock: follow it, even when it lags.
        options = _options(args, mission, scale, demo or args.clock == "vehicle")
        assert options.log_dir is not None
        _keep_mission(args.mission, options.log_dir, [f"--law {args.law}"] if args.law else [])
        if demo:
            coro = _demo(mission, args.mission, options, args.speed, args.sim_arg, console)
        else:
            coro = _fly(mission, options, console)
        report = asyncio.run(coro)
        assert options.log_dir is not None
        # Only a whole formation phase flown by the slots' own vehicles (each starting where the
        # study starts it: no discovery order) compares with the study.
        comparable = report["outcome"] == "ok" and not report["released"]
        if demo and not args.no_study and comparable and mission.gcs.assign != "discovery":
            _beside_the_study(report, mission, "--ideal" in args.sim_arg, console)
            (options.log_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    except (MissionError, LinkError, UsageError, BudgetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(report, indent=2))
    _print_report(report, console)
    kept = "logs and report" if args.no_plot else _figures(options.log_dir, console)
    style = {"ok": "bold green", "degraded": "bold yellow"}.get(report["outcome"], "bold red")
    console.print(f"[{style}]{report['outcome']}[/]: {kept} in {options.log_dir}")
    return EXIT_CODES.get(report["outcome"], 1)


if __name__ == "__main__":
    sys.exit(main())
