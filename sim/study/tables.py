"""The study's terminal tables, in the layout of the paper's Tables 6-8, beside its numbers."""

from __future__ import annotations

import math
from typing import Any

from rich.console import Console
from rich.table import Table

from gcs.core import metrics
from sim.study.paper_tables import TABLE6

FIXED_BELOW = 1e6  # larger numbers (a run far off its target) are shown in e-notation


def _f(value: float | None, digits: int = 4, missing: str = "never") -> str:
    """A number in fixed point, or in e-notation from FIXED_BELOW up, so any float keeps its
    column narrow; ``missing`` for None (a JSON null: never settled, or not finite)."""
    if value is None:
        return missing
    if abs(value) < FIXED_BELOW or not math.isfinite(value):
        return f"{value:.{digits}f}"
    return f"{value:.{digits}e}"


def _e(value: float | None) -> str:
    """A number in e-notation (Table 8's), "n/a" for None (not finite)."""
    return "n/a" if value is None else f"{value:.3e}"


def table6(summaries: list[dict[str, Any]], console: Console) -> None:
    """Per-UAV positional (m) and attitude (rad) RMSE, constant vs weighted, ours | paper."""
    by_key = {(s["mission"], s["law"], s["adjacency"]): s for s in summaries}
    for law in sorted({s["law"] for s in summaries}):
        table = Table(title=f"Table 6 — RMSE over the run, law = {law} (ours | paper)")
        table.add_column("formation")
        table.add_column("UAV", justify="right")
        for adj in ("constant", "weighted"):
            table.add_column(f"{adj}: pos (m)", justify="right")
            table.add_column(f"{adj}: att (rad)", justify="right")
        for mission in dict.fromkeys(s["mission"] for s in summaries if s["law"] == law):
            runs = {adj: by_key.get((mission, law, adj)) for adj in ("constant", "weighted")}
            n = max(len(r["uavs"]) for r in runs.values() if r)
            for i in range(n):
                row = [mission if i == 0 else "", str(i + 1)]
                for adj, r in runs.items():
                    paper = TABLE6.get(mission, {}).get(adj)
                    ref = paper[i] if paper and i < len(paper) else None
                    for col, key in ((0, "pos_rmse_m"), (1, "att_rmse_rad")):
                        if r is None:
                            row.append("—")
                            continue
                        ours = _f(r["uavs"][i][key])
                        row.append(f"{ours} | {ref[col]:.4f}" if ref else ours)
                table.add_row(*row)
            table.add_section()
        console.print(table)


def settling(summaries: list[dict[str, Any]], console: Console) -> None:
    """Per-UAV settling times (Table 7's metric)."""
    table = Table(
        title=(
            f"Table 7 metric — settling time (s): last entry into the band "
            f"|e| <= {metrics.POSITION_BAND_M} m (x, y, z), "
            f"{metrics.ATTITUDE_BAND_RAD} rad (angles)"
        )
    )
    for col in ("run", "UAV", *metrics.AXES, "final err (m)"):
        table.add_column(col, justify="right" if col != "run" else "left")
    for s in summaries:
        for i, u in enumerate(s["uavs"]):
            label = f"{s['mission']}/{s['adjacency']}/{s['law']}" if i == 0 else ""
            table.add_row(
                label,
                str(u["id"]),
                *(_f(u["settling_s"][ax], 2) for ax in metrics.AXES),
                _f(u["final_pos_err_m"], 5),
            )
        table.add_section()
    console.print(table)


def as_seen(summaries: list[dict[str, Any]], console: Console) -> None:
    """Runs under flight conditions: per-UAV error as the vehicles' estimates report it (what a
    ground station measures and its bars are about) beside the true one."""
    runs = [s for s in summaries if s.get("conditions", "paper") != "paper"]
    if not runs:
        return
    table = Table(
        title="What flight sees (--conditions px4): position error as the estimate reports it, "
        "and the truth's"
    )
    for col in (
        "run",
        "UAV",
        "RMSE after 10 s (m)",
        "last 1 s mean (m)",
        "true RMSE after 10 s (m)",
    ):
        table.add_column(col, justify="right" if col != "run" else "left")
    for s in runs:
        for i, u in enumerate(s["uavs"]):
            label = f"{s['mission']}/{s['adjacency']}/{s['law']}" if i == 0 else ""
            table.add_row(
                label,
                str(u["id"]),
                _f(u["seen_pos_rmse_after_10s_m"], 3),
                _f(u["final_mean_seen_pos_err_m"], 3),
                _f(u["pos_rmse_after_10s_m"], 3),
            )
        table.add_section()
    console.print(table)


def axis_statistics(summaries: list[dict[str, Any]], console: Console) -> None:
    """Mean error, MSE and MAE per axis over all UAVs (Table 8's metrics)."""
    table = Table(title="Table 8 metrics — mean / MSE / MAE per axis over all UAVs and samples")
    table.add_column("run")
    table.add_column("metric")
    for ax in metrics.AXES:
        table.add_column(ax, justify="right")
    for s in summaries:
        for k, name in enumerate(("mean", "mse", "mae")):
            label = f"{s['mission']}/{s['adjacency']}/{s['law']}" if k == 0 else ""
            stats = s["axis_statistics"][name]
            table.add_row(label, name, *(_e(stats[ax]) for ax in metrics.AXES))
        table.add_section()
    console.print(table)


def divergences(summaries: list[dict[str, Any]], console: Console) -> None:
    """One line per run that diverged."""
    for s in summaries:
        if s["diverged_at_s"] is not None:
            console.print(
                f"[bold red]{s['mission']}/{s['adjacency']}/{s['law']}: diverged at "
                f"t = {s['diverged_at_s']:.1f} s (error > 1 km or non-finite state)"
            )


def comparison(
    summaries: list[dict[str, Any]], other: list[dict[str, Any]], name: str, console: Console
) -> None:
    """Positional RMSE of these runs over the same runs of another study (``name``), per run:
    the range of the per-UAV ratios and of the RMSE itself on each side."""
    by_key = {(s["mission"], s["law"], s["adjacency"]): s for s in other}
    table = Table(title=f"positional RMSE: this study / {name}, per UAV")
    for col in ("run", "attitude loops", "this (m)", f"{name} (m)", "ratio"):
        table.add_column(col, justify="left" if col in ("run", "attitude loops") else "right")
    for s in summaries:
        o = by_key.get((s["mission"], s["law"], s["adjacency"]))
        label = f"{s['mission']}/{s['adjacency']}/{s['law']}"
        if o is None or len(o["uavs"]) != len(s["uavs"]):
            table.add_row(label, "", "", "not in " + name, "")
            continue
        ours = [u["pos_rmse_m"] for u in s["uavs"]]
        theirs = [u["pos_rmse_m"] for u in o["uavs"]]
        ratios = [a / b for a, b in zip(ours, theirs, strict=True) if a is not None and b]
        table.add_row(
            label,
            f"{s.get('attitude_loop', 'mission')} / {o.get('attitude_loop', 'mission')}",
            _range(ours, 2),
            _range(theirs, 2),
            _range(ratios, 2),
        )
    console.print(table)


def _range(values: list[float | None], digits: int) -> str:
    finite = [v for v in values if v is not None]
    if not finite:
        return "never"
    return f"{_f(min(finite), digits)}-{_f(max(finite), digits)}"
