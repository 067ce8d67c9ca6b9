"""``python -m sim sweep SWEEP.toml`` and ``python -m sim sweep-report DIR`` (docs/sweeps.md).

Dask and pyarrow are the ``[sweep]`` extra, imported when a sweep runs or is reported, so
``python -m sim`` works without them."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from gcs.core.mission import MissionError, load_mission
from sim.sweep.runs import Base, check
from sim.sweep.spec import AXES, Sweep, SweepError, expand, load_sweep

EXTRA = "pip install 'formation-gcs[sweep]'"


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    axes = "\n".join(f"  {a.name:<18} {a.doc}" for a in AXES)
    p = sub.add_parser(
        "sweep",
        help="run a robustness sweep on Dask (docs/sweeps.md)",
        epilog=f"axes of [grid] and [random]:\n{axes}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sweep", type=Path, metavar="SWEEP.toml")
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="an existing Dask scheduler (tcp://HOST:8786); default: a local cluster",
    )
    p.add_argument(
        "--workers",
        type=_positive,
        default=None,
        metavar="N",
        help="local worker processes (default: one per core)",
    )
    p.add_argument("--batch", type=_positive, default=None, metavar="RUNS", help="runs per task")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="default out/sweeps/NAME")
    p.add_argument("--resume", action="store_true", help="skip the runs already in DIR")
    r = sub.add_parser("sweep-report", help="tables and heatmaps of a sweep's results")
    r.add_argument("dir", type=Path, metavar="DIR")
    r.add_argument("--x", default=None, metavar="AXIS", help="heatmap columns (default: 1st axis)")
    r.add_argument("--y", default=None, metavar="AXIS", help="heatmap rows (default: 2nd axis)")
    r.add_argument(
        "--figures", type=Path, default=None, metavar="FIGDIR", help="where (default: DIR)"
    )
    r.add_argument(
        "--only", default=None, metavar="AXIS=VALUE", help="only the runs at one value of an axis"
    )
    r.add_argument(
        "--by", default=None, metavar="AXIS", help="one table per value of AXIS (e.g. law)"
    )
    r.add_argument("--no-figures", action="store_true", help="tables only")


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def _error(message: str) -> int:
    print(message, file=sys.stderr)
    return 2


def base_of(sweep: Sweep, path: Path, missions_dir: Path) -> Base:
    """Every mission the sweep names, loaded: a name in ``missions_dir`` or a path (relative
    to the sweep file, else to the working directory)."""
    names = [sweep.mission, *(sweep.grid.model_dump().get("mission") or [])]
    if sweep.random is not None:
        names += sweep.random.model_dump().get("mission") or []
    missions = {}
    for name in dict.fromkeys(names):
        candidates = [missions_dir / f"{name}.toml", path.parent / name, Path(name)]
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise SweepError(
                f"{path}: mission: expected a mission in missions/ or a file, got {name!r}"
            )
        missions[name] = load_mission(found).model_dump()
    return Base(missions, sweep.mission, sweep.duration_s, sweep.step_s, sweep.bar)


def sweep(args: argparse.Namespace, console: Console, missions_dir: Path) -> int:
    """Run a sweep file's runs (those not yet in DIR with --resume), streaming rows to DIR."""
    try:
        from sim.sweep import cluster, store
    except ImportError as exc:
        return _error(f"sweeps need {exc.name}: {EXTRA}")
    try:
        spec = load_sweep(args.sweep)
        base = base_of(spec, args.sweep, missions_dir)
    except (SweepError, MissionError) as exc:
        return _error(str(exc))
    out: Path = args.out or Path("out/sweeps") / spec.name
    if store.has_results(out) and not args.resume:
        return _error(f"{out}: holds a sweep's results: pass --resume, or another --out")
    if args.scheduler is not None and args.workers is not None:
        return _error("--workers: only for the local cluster, expected no --scheduler with it")
    runs = expand(spec)
    try:
        check(base, runs, str(args.sweep))
    except MissionError as exc:
        return _error(str(exc))
    done = store.done_ids(out) if args.resume else set()
    todo = [r for r in runs if r.run_id not in done]
    console.print(f"{spec.name}: {len(runs)} runs, {len(runs) - len(todo)} already in {out}")
    start = time.perf_counter()
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]} runs/s"),
        TimeRemainingColumn(),
    )
    with (
        cluster.connect(args.scheduler, args.workers) as client,
        Progress(*columns, console=console) as progress,
    ):
        workers = cluster.worker_count(client)
        task = progress.add_task(f"{workers} workers", total=len(todo), rate="-")

        def on_batch(rows: list[dict[str, Any]]) -> None:
            store.write_batch(out, rows)
            progress.advance(task, len(rows))
            done_now = progress.tasks[task].completed
            progress.update(task, rate=f"{done_now / (time.perf_counter() - start):.1f}")

        if todo:
            cluster.warm(client, base)
            cluster.run(client, base, cluster.batches(todo, workers, args.batch), on_batch)
    table = store.read(out)
    ok = sum(table["success"].to_pylist())
    console.print(f"{table.num_rows} runs in {out}, {ok} within the bar; sweep-report {out}")
    return 0


def sweep_report(args: argparse.Namespace, console: Console) -> int:
    """Print the per-axis tables of a sweep's results (one per value of ``--by``); write the
    heatmap and, for formations of more than one size, settling against N."""
    try:
        from sim.sweep import report, store
    except ImportError as exc:
        return _error(f"sweep reports need {exc.name}: {EXTRA}")
    known = {a.name for a in AXES} | {"seed"}
    for option, axis in (("--x", args.x), ("--y", args.y), ("--by", args.by)):
        if axis is not None and axis not in known:
            return _error(f"{option}: expected one of {', '.join(sorted(known))}, got {axis!r}")
    if not args.dir.is_dir():
        return _error(f"{args.dir}: no such directory")
    rows = store.read(args.dir).to_pydict()
    if not rows["run_id"]:
        return _error(f"{args.dir}: no sweep results (part-*.parquet)")
    if args.only is not None:
        axis, _, value = args.only.partition("=")
        subsets = report.split(rows, axis) if axis in known else {}
        if value not in subsets:
            return _error(
                f"--only: expected AXIS=VALUE with a value the runs have, got {args.only!r}"
            )
        rows = subsets[value]
    groups = report.split(rows, args.by) if args.by else {"": rows}
    for label, group in groups.items():
        title = f"{args.dir}, {args.by} = {label}" if label else str(args.dir)
        console.print(_levels_table(report.levels(group), f"{title}: {len(group['run_id'])} runs"))
    varying = report.columns(rows)
    x = args.x or (varying[0] if varying else None)
    y = args.y or (varying[1] if len(varying) > 1 else None)
    if args.no_figures or x is None or y is None:
        return 0
    from gcs.figures import FiguresUnavailable

    try:
        where: Path = args.figures or args.dir
        name = f"heatmap-{y}-{x}" + (f"-{args.only.replace('=', '-')}" if args.only else "")
        paths = [report.heatmap(rows, x, y, where / f"{name}.png")]
        if len({len(r) for r in rows["rmse_m"]}) > 1:  # formations of more than one size
            paths.append(report.settling_figure(rows, where / "settling-n.png"))
    except FiguresUnavailable as exc:
        return _error(f"the report's {exc} (or pass --no-figures)")
    console.print(f"figures: {', '.join(str(p) for p in paths)}")
    return 0


_HEADER = ("axis", "value", "runs", "success", "RMSE median", "RMSE p95")
_HEADER_10S = ("after 10 s median", "after 10 s p95")


def _levels_table(levels: list[Any], title: str) -> Table:
    """Per level of each varying axis: runs, success rate, median and p95 worst-UAV RMSE."""
    table = Table(title=title)
    for name in _HEADER + _HEADER_10S:
        table.add_column(name, justify="left" if name in ("axis", "value") else "right")
    for lv in levels:
        values = (lv.rmse_median_m, lv.rmse_p95_m, lv.rmse10_median_m, lv.rmse10_p95_m)
        table.add_row(
            lv.axis, lv.label, str(lv.runs), f"{lv.success_rate:.0%}", *(f"{v:.3g}" for v in values)
        )
    return table
