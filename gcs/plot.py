"""``python -m gcs plot LOGDIR``: a flight's figures from its logs (:mod:`gcs.flightlog`), in the
study's style (:mod:`gcs.figures`).

- ``flight-trajectories.png``: (a) every vehicle's path with the law's desired positions dashed,
  (b) the formation at the start, middle and end of the formation phase with the edges in range;
- ``flight-errors.png``: (a) each vehicle's formation error, (b) its commanded acceleration, over
  time, the sequence's phases shaded;
- ``flight-link.png``: (a) messages per second from each vehicle and setpoints per second to it,
  (b) the longest gap between its state messages per second, against the stale threshold.

With a tlog only (no ``ticks.csv``) the paths are each vehicle's LOCAL_POSITION_NED in its own
frame and the error figure is left out (the desired positions are the station's).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gcs import figures
from gcs.core import topology
from gcs.core.formation import setup_from_mission
from gcs.flightlog import FlightLog, Ticks, Traffic, load
from gcs.vehicle import Vehicle

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from mpl_toolkits.mplot3d.axes3d import Axes3D

SNAPSHOTS = (0.0, 0.5, 1.0)  # fractions of the formation phase
PHASE_COLORS = {
    "connect": "0.95",
    "stream": "0.9",
    "offboard": "0.85",
    "arm": "0.8",
    "arm-on-ground": "0.8",
    "goto": "#fde9c9",
    "formation": "#dcefdc",
    "land": "#dde6f5",
}
STALE_AFTER_S = Vehicle.stale_after_s
BIN_S = 1.0


def configure(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """The ``plot`` subcommand's arguments."""
    p = sub.add_parser("plot", help="figures of a flight from its log directory")
    p.add_argument("logdir", type=Path, help="a flight's log directory (ticks.csv, flight.tlog)")
    p.add_argument("--out", type=Path, metavar="DIR", help="where the PNGs go (default: LOGDIR)")
    p.add_argument(
        "--mission",
        type=Path,
        metavar="FILE",
        help="the mission flown, for the edges (default: LOGDIR/mission.toml, else the shipped "
        "mission the report names)",
    )


def run(args: argparse.Namespace) -> list[Path]:
    """Write the figures of ``args.logdir``; returns their paths."""
    return write_figures(load(args.logdir, args.mission), args.out or args.logdir)


def write_figures(log: FlightLog, out: Path) -> list[Path]:
    """Every figure the log supports into ``out``."""
    paths = [trajectories(log, out / "flight-trajectories.png")]
    if log.ticks is not None:
        paths.append(errors(log.ticks, log.labels(), log.name, out / "flight-errors.png"))
    if log.traffic is not None:
        paths.append(link(log.traffic, log.name, out / "flight-link.png"))
    return paths


def trajectories(log: FlightLog, path: Path) -> Path:
    fig = figures.pyplot().figure(figsize=(12, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ticks = log.ticks
    if ticks is not None:
        figures.trajectories(ax, ticks.p, log.labels())
        for k in range(ticks.n):
            d = ticks.target[:, :, k]
            ax.plot(d[:, 0], d[:, 1], d[:, 2], "k--", lw=0.5, alpha=0.6)
        ax.set_title("(a) trajectories, desired dashed")
        ax = fig.add_subplot(1, 2, 2, projection="3d")
        _snapshots(ax, ticks, log)
        ax.set_title("(b) formation and edges in range")
    else:
        assert log.traffic is not None
        local = log.traffic.local
        sysids = [s for s in log.traffic.sysids if local[s].size]
        for s in sysids:
            ax.plot(local[s][:, 1], local[s][:, 2], local[s][:, 3], lw=1, label=f"vehicle {s}")
        ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
        ax.legend(fontsize=7, loc="upper left")
        ax.set_title("(a) LOCAL_POSITION_NED, each vehicle's own frame (no ticks.csv)")
    return figures.save(fig, path, log.name)


def _snapshots(ax: Axes3D, ticks: Ticks, log: FlightLog) -> None:
    """The formation at fractions of its phase, over the ticks where a vehicle was in the graph
    (of the whole flight if there are none)."""
    rows = np.flatnonzero(np.isfinite(ticks.formation_t) & ticks.active.any(axis=1))
    if rows.size == 0:
        rows = np.arange(ticks.t.size)
    setup = setup_from_mission(log.mission) if log.mission is not None else None
    for frac, color in zip(SNAPSHOTS, figures.SNAPSHOT_COLORS, strict=False):
        k = int(rows[round(frac * (rows.size - 1))])
        p = ticks.p[k]
        ok = np.all(np.isfinite(p), axis=0)
        if setup is not None and setup.links.shape[0] == ticks.n:
            a = topology.adjacency(
                np.ascontiguousarray(np.nan_to_num(p)),
                setup.links,
                setup.range_m,
                setup.adjacency_mode,
                setup.eta,
                ok & ticks.active[k],
            )
        else:
            a = np.zeros((ticks.n, ticks.n))
        figures.formation(ax, p, a, color, f"t = {ticks.t[k]:.0f} s")


def _shade_phases(ax: Axes, ticks: Ticks) -> None:
    for name, start, end in ticks.phases():
        ax.axvspan(start, end, color=PHASE_COLORS.get(name, "0.97"), lw=0, zorder=0)


def errors(ticks: Ticks, labels: list[str], name: str, path: Path) -> Path:
    fig, axes = figures.pyplot().subplots(2, 1, figsize=(11, 7), sharex=True)
    accel = np.linalg.norm(ticks.accel, axis=1)
    for ax, series, quantity in (
        (axes[0], ticks.err, "formation error (m)"),
        (axes[1], accel, "|commanded acceleration| (m/s²)"),
    ):
        _shade_phases(ax, ticks)
        for k, label in enumerate(labels):
            ax.plot(ticks.t, series[:, k], lw=0.8, label=label)
        ax.set_ylabel(quantity)
        ax.grid(alpha=0.3)
    axes[0].set_yscale("symlog", linthresh=0.1)
    axes[0].legend(fontsize=7, ncol=4)
    axes[1].set_xlabel("station time (s); phases shaded: " + ", ".join(_phase_names(ticks)))
    return figures.save(fig, path, f"{name}: (a) formation error, (b) commanded acceleration")


def _phase_names(ticks: Ticks) -> list[str]:
    return list(dict.fromkeys(name for name, _, _ in ticks.phases()))


def link(traffic: Traffic, name: str, path: Path) -> Path:
    fig, axes = figures.pyplot().subplots(2, 1, figsize=(11, 7), sharex=True)
    end = max((float(v[-1]) for v in traffic.received.values() if v.size), default=BIN_S)
    bins = np.arange(0.0, end + BIN_S, BIN_S)
    stale_total = 0
    for s in traffic.sysids:
        (line,) = axes[0].step(
            bins[:-1], np.histogram(traffic.received[s], bins)[0] / BIN_S, lw=0.8,
            where="post", label=f"vehicle {s} in",
        )  # fmt: skip
        if traffic.sent[s].size:
            sent = np.histogram(traffic.sent[s], bins)[0] / BIN_S
            axes[0].step(bins[:-1], sent, lw=0.8, ls="--", where="post", color=line.get_color())
        gaps, stale = _longest_gaps(traffic.state[s], bins)
        stale_total += stale
        axes[1].step(bins[:-1], gaps, lw=0.8, where="post", label=f"vehicle {s}: {stale} stale")
    axes[0].set_ylabel("messages/s (setpoints out dashed)")
    axes[0].legend(fontsize=7, ncol=4)
    axes[1].axhline(STALE_AFTER_S, color="tab:red", lw=0.8, ls=":", label="stale after")
    axes[1].set_yscale("log")
    axes[1].set_ylabel("longest state gap in the second (s)")
    axes[1].set_xlabel("time from the first logged packet (s)")
    axes[1].legend(fontsize=7, ncol=4)
    for ax in axes:
        ax.grid(alpha=0.3)
    title = f"{name}: link health ({stale_total} stale gaps > {STALE_AFTER_S:g} s)"
    return figures.save(fig, path, title)


def _longest_gaps(times: np.ndarray, bins: np.ndarray) -> tuple[np.ndarray, int]:
    """Per bin, the longest interval between consecutive arrivals ending in it (NaN where no
    arrival), and how many intervals exceed the stale threshold."""
    out = np.full(bins.size - 1, np.nan)
    if times.size < 2:
        return out, 0
    gaps = np.diff(times)
    where = np.clip(np.searchsorted(bins, times[1:], side="right") - 1, 0, out.size - 1)
    np.fmax.at(out, where, gaps)
    return out, int(np.count_nonzero(gaps > STALE_AFTER_S))
