"""A finished (or partial) sweep's report: per value of every axis that varies, the success
rate and the median and 95th percentile of the worst vehicle's RMSE; heatmaps of the success
rate and the median RMSE after 10 s over two axes; settling time against the number of
vehicles, per law. An axis of more than MAX_LEVELS values (a ``[random]`` range) is cut into
BINS quantile bins."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.figures import pyplot, save
from sim.sweep.spec import AXIS_NAMES

MAX_LEVELS = 12
BINS = 6


@dataclass(frozen=True)
class Level:
    """The runs at one value (or bin) of one axis."""

    axis: str
    label: str
    runs: int
    success_rate: float
    rmse_median_m: float
    rmse_p95_m: float
    rmse10_median_m: float
    rmse10_p95_m: float


def columns(rows: dict[str, list[Any]]) -> list[str]:
    """The axes that vary over the runs (the seed last, when it does)."""
    varying = [a for a in AXIS_NAMES if len(set(rows[a])) > 1]
    return varying + (["seed"] if len(set(rows["seed"])) > 1 else [])


def labels(values: list[Any]) -> tuple[list[str], list[str]]:
    """Each run's level label on one axis, and the levels in order."""
    distinct = sorted(set(values), key=lambda v: (v is None, v))
    numeric = all(isinstance(v, int | float) for v in distinct)
    if not numeric or len(distinct) <= MAX_LEVELS:
        shown = [_shown(v) for v in distinct]
        return [_shown(v) for v in values], shown
    edges = np.quantile(np.asarray(values, dtype=float), np.linspace(0, 1, BINS + 1))
    names = [f"{edges[b]:.3g}-{edges[b + 1]:.3g}" for b in range(BINS)]
    index = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, BINS - 1)
    return [names[i] for i in index], names


def split(rows: dict[str, list[Any]], axis: str) -> dict[str, dict[str, list[Any]]]:
    """The runs at each level of ``axis``, as columns like ``rows``."""
    per_run, names = labels(rows[axis])
    return {
        name: {
            k: [v for v, at in zip(col, per_run, strict=True) if at == name]
            for k, col in rows.items()
        }
        for name in names
    }


def _shown(value: Any) -> str:
    return (
        "(mission's)" if value is None else f"{value:g}" if isinstance(value, float) else str(value)
    )


def levels(rows: dict[str, list[Any]]) -> list[Level]:
    """Per varying axis and level: runs, success rate, median and p95 worst-UAV RMSE."""
    success = np.asarray(rows["success"], dtype=bool)
    rmse = np.asarray(rows["worst_rmse_m"], dtype=float)
    rmse10 = np.asarray(rows["worst_rmse_after_10s_m"], dtype=float)
    out = []
    for axis in columns(rows):
        per_run, names = labels(rows[axis])
        at = np.asarray(per_run)
        for name in names:
            m = at == name
            out.append(
                Level(
                    axis,
                    name,
                    int(m.sum()),
                    float(success[m].mean()),
                    *_median_p95(rmse[m]),
                    *_median_p95(rmse10[m]),
                )
            )
    return out


def _median_p95(x: np.ndarray) -> tuple[float, float]:
    """NaN-aware (a diverged run's RMSE after 10 s may be missing)."""
    finite = x[np.isfinite(x)]
    if finite.size == 0:
        return float("nan"), float("nan")
    return float(np.median(finite)), float(np.percentile(finite, 95))


def grid(rows: dict[str, list[Any]], x: str, y: str) -> tuple[list[str], list[str], np.ndarray]:
    """(x levels, y levels, (2, Y, X)): the success rate and the median worst RMSE after 10 s
    in each cell (NaN where no run falls)."""
    px, xs = labels(rows[x])
    py, ys = labels(rows[y])
    success = np.asarray(rows["success"], dtype=float)
    rmse10 = np.asarray(rows["worst_rmse_after_10s_m"], dtype=float)
    cells = np.full((2, len(ys), len(xs)), np.nan)
    ax, ay = np.asarray(px), np.asarray(py)
    for j, yv in enumerate(ys):
        for i, xv in enumerate(xs):
            m = (ax == xv) & (ay == yv)
            if m.any():
                cells[0, j, i] = success[m].mean()
                cells[1, j, i] = _median_p95(rmse10[m])[0]
    return xs, ys, cells


def heatmap(rows: dict[str, list[Any]], x: str, y: str, path: Path) -> Path:
    """The success rate and median worst RMSE after 10 s over axes ``x`` and ``y``, side by
    side, in the figures' style (gcs.figures)."""
    plt = pyplot()
    xs, ys, cells = grid(rows, x, y)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    titles = ("success rate", "median worst RMSE after 10 s (m)")
    maps = ("RdYlGn", "viridis_r")
    for k, ax in enumerate(axes):
        data = cells[k] if k == 0 else np.log10(cells[k])
        bounds = {"vmin": 0.0, "vmax": 1.0} if k == 0 else {}
        im = ax.imshow(data, origin="lower", aspect="auto", cmap=maps[k], **bounds)
        ax.set(xticks=range(len(xs)), yticks=range(len(ys)), xlabel=x, ylabel=y)
        ax.set_xticklabels(xs, rotation=30, ha="right", fontsize=8)
        ax.set_yticklabels(ys, fontsize=8)
        for j in range(len(ys)):
            for i in range(len(xs)):
                v = cells[k, j, i]
                if np.isfinite(v):
                    ax.text(i, j, f"{v:.2f}" if k == 0 else f"{v:.3g}", ha="center", fontsize=7)
        fig.colorbar(im, ax=ax, label=titles[k] if k == 0 else f"log10 {titles[k]}")
        ax.set_title(titles[k], fontsize=9)
    return save(fig, path, f"{y} x {x}, {len(rows['run_id'])} runs")


def settling_by_n(rows: dict[str, list[Any]]) -> dict[str, tuple[list[int], np.ndarray]]:
    """Per law: the formation sizes N and, per N, (3, len(N)) the median worst settling time
    of the runs that settled, their 95th percentile, and the fraction that settled."""
    n = np.asarray([len(r) for r in rows["rmse_m"]])
    settle = np.asarray(rows["worst_settling_s"], dtype=float)
    laws = np.asarray([str(v) for v in rows["law"]])
    out = {}
    for law in sorted(set(laws)):
        sizes = sorted(set(n[laws == law].tolist()))
        stats = np.full((3, len(sizes)), np.nan)
        for k, size in enumerate(sizes):
            s = settle[(laws == law) & (n == size)]
            stats[0, k], stats[1, k] = _median_p95(s)
            stats[2, k] = np.isfinite(s).mean()
        out[law] = (sizes, stats)
    return out


def settling_figure(rows: dict[str, list[Any]], path: Path) -> Path:
    """Median and p95 settling time (0.05 m band, worst vehicle) against N, one line per law,
    with the fraction of runs that settled."""
    plt = pyplot()
    fig, (ax, frac) = plt.subplots(1, 2, figsize=(10, 3.8))
    for law, (sizes, stats) in settling_by_n(rows).items():
        line = ax.plot(sizes, stats[0], "o-", label=f"{law}, median")[0]
        ax.plot(sizes, stats[1], "s--", color=line.get_color(), label=f"{law}, p95")
        frac.plot(sizes, stats[2], "o-", color=line.get_color(), label=law)
    ax.set(xlabel="vehicles N", ylabel="settling time (s), runs that settled")
    frac.set(xlabel="vehicles N", ylabel="fraction of runs settled", ylim=(-0.05, 1.05))
    ax.legend(fontsize=7)
    frac.legend(fontsize=7)
    return save(fig, path, f"settling against N, {len(rows['run_id'])} runs")
