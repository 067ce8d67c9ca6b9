"""``python -m sim``: ``study`` (the offline reproduction), ``serve`` (the MAVLink emulator),
``sweep`` and ``sweep-report`` (robustness sweeps on Dask, docs/sweeps.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

import sim
from gcs import figures as gcs_figures
from gcs.bundled import missions_dir
from gcs.core.mission import LAWS, Mission, MissionError, load_mission
from sim.emulator import serve
from sim.model.inner import ATTITUDE_LOOPS
from sim.study.runner import CONDITIONS
from sim.sweep import cli as sweep_cli


def _missions(names: list[str]) -> list[Path]:
    if names:
        return [Path(n) for n in names]
    return sorted(missions_dir().glob("*.toml"))


def _study_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("study", help="reproduce the paper's study offline (Tables 6-8, Figs. 3-8)")
    p.add_argument(
        "missions",
        nargs="*",
        metavar="MISSION",
        help="mission files (default: every file in missions/)",
    )
    p.add_argument("--adjacency", choices=("constant", "weighted", "both"), default="both")
    p.add_argument(
        "--law",
        choices=LAWS,
        default=None,
        help="override each mission's control.law",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="override each mission's run.duration_s",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out/study"),
        metavar="DIR",
        help="directory for the figures (default out/study)",
    )
    p.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the study's JSON here (default DIR/study.json)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--control-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="sample the position law at HZ and hold it in between, as a ground station does "
        "(default: every step)",
    )
    p.add_argument(
        "--compare",
        type=Path,
        default=None,
        metavar="FILE",
        help="another study's JSON: print this study's positional RMSE over it, run by run",
    )
    p.add_argument(
        "--conditions",
        choices=CONDITIONS,
        default="paper",
        help="paper (default): the paper's model as printed; px4: what a flight against PX4 "
        "SITL meets, the mission's [vehicle] drag and thrust lag, its [vehicle.estimator] "
        "errors in what the law sees, PX4's attitude loop, the law at 50 Hz (docs/study.md)",
    )
    p.add_argument(
        "--wind",
        type=serve.non_negative,
        default=0.0,
        metavar="SIGMA",
        help="gusts: sigma of an external acceleration (m/s^2, 2 s correlation); default 0",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the estimate errors and gusts")
    p.add_argument(
        "--attitude-loop",
        choices=ATTITUDE_LOOPS,
        default=None,
        help="the vehicles' attitude loop: mission, the law's own (the paper's gains for paper / "
        "literal); px4, what the emulator and PX4 fly; ideal, sim serve --ideal's (default: "
        "mission under --conditions paper, px4 under px4; docs/study.md)",
    )


def _variants(path: Path, args: argparse.Namespace) -> list[Mission]:
    base = load_mission(path).with_law(args.law).with_duration(args.duration)
    modes = ("constant", "weighted") if args.adjacency == "both" else (args.adjacency,)
    return [base.with_adjacency(m) for m in modes]


def _error(message: str) -> int:
    """A user mistake: its lines on stderr as they are (never wrapped, no markup), exit code 2."""
    print(message, file=sys.stderr)
    return 2


def study(args: argparse.Namespace, console: Console) -> int:
    """Run every mission x adjacency, print the tables, write JSON and figures."""
    from sim.study import runner, tables

    figures: ModuleType | None = None
    if not args.no_figures:
        try:
            gcs_figures.pyplot()
        except gcs_figures.FiguresUnavailable as exc:
            return _error(f"the study's {exc} (or pass --no-figures)")
        from sim.study import figures

    if args.duration is not None and args.duration <= 0:
        return _error(f"--duration: expected a positive number of seconds, got {args.duration:g}")
    if args.control_rate is not None and not args.control_rate > 0:
        return _error(f"--control-rate: expected a positive rate in Hz, got {args.control_rate:g}")
    try:
        missions = [m for path in _missions(args.missions) for m in _variants(path, args)]
    except MissionError as exc:  # a bad file, or a bad override of a good one
        return _error(str(exc))
    if not missions:
        return _error(f"no mission files found in {missions_dir()}")
    other: list[dict[str, Any]] = []
    if args.compare is not None:
        try:
            other = json.loads(args.compare.read_text(encoding="utf-8"))["runs"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return _error(f"--compare {args.compare}: expected a study's JSON ({exc})")
    total = sum(round(m.duration_s / m.run.step_s) + 1 for m in missions)
    results = []
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console, transient=False) as progress:
        task = progress.add_task("study", total=total)
        for mission in missions:
            label = f"{mission.name}/{mission.graph.adjacency}/{mission.control.law}"
            progress.update(task, description=label)
            results.append(
                runner.run(
                    mission,
                    lambda k: progress.advance(task, k),
                    args.attitude_loop,
                    args.control_rate,
                    args.conditions,
                    args.wind,
                    args.seed,
                )
            )
    summaries = [r.summary() for r in results]
    tables.table6(summaries, console)
    tables.settling(summaries, console)
    tables.axis_statistics(summaries, console)
    tables.as_seen(summaries, console)
    tables.divergences(summaries, console)
    if args.compare is not None:
        tables.comparison(summaries, other, str(args.compare), console)
    json_path = args.json or args.out / "study.json"
    runner.write_json(results, json_path)
    console.print(f"JSON: {json_path}")
    if figures is not None:
        for r in results:
            figures.write_figures(r, args.out)
        console.print(f"figures: {args.out}/")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim", description=__doc__)
    parser.add_argument("--version", action="version", version=f"%(prog)s {sim.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _study_parser(sub)
    serve.add_arguments(sub.add_parser("serve", help="run the MAVLink emulator"))
    sweep_cli.add_parsers(sub)
    args = parser.parse_args(argv)
    # Tables are wide; keep them whole when the output is a file or a pipe.
    console = Console() if sys.stdout.isatty() else Console(width=180)
    if args.command == "study":
        return study(args, console)
    if args.command == "sweep":
        return sweep_cli.sweep(args, console, missions_dir())
    if args.command == "sweep-report":
        return sweep_cli.sweep_report(args, console)
    return int(serve.run(args))


if __name__ == "__main__":
    sys.exit(main())
