"""Figures like the paper's Figs. 3-8: trajectories, formation snapshots, error curves (PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import gcs.figures as figures
from gcs.core import topology
from gcs.core.formation import setup_from_mission
from sim.study.runner import RunResult

SNAPSHOTS_S = (0.0, 7.0, 25.0)
PLOT_EVERY_S = 0.02


def _stride(result: RunResult) -> int:
    return max(1, round(PLOT_EVERY_S / result.mission.run.step_s))


def trajectories(result: RunResult, path: Path) -> None:
    """(a) entire trajectories with the target, (b) positions at 0 s, 7 s, 25 s with the
    communication edges in range at that instant (Figs. 3, 5, 7)."""
    tr, s = result.trace, _stride(result)
    setup = setup_from_mission(result.mission)
    fig = figures.pyplot().figure(figsize=(12, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    labels = [f"UAV {vid}" for vid in result.mission.vehicle_ids]
    figures.trajectories(ax, tr.p[::s], labels, tr.pd[::s, :, 0] - setup.offsets[:, 0])
    ax.set_title("(a) trajectories")
    ax = fig.add_subplot(1, 2, 2, projection="3d")
    for t_snap, color in zip(SNAPSHOTS_S, figures.SNAPSHOT_COLORS, strict=False):
        k = int(np.searchsorted(tr.t, t_snap))
        if k >= tr.t.size:
            continue
        p = tr.p[k]
        a = topology.adjacency(
            np.ascontiguousarray(p),
            setup.links,
            setup.range_m,
            setup.adjacency_mode,
            setup.eta,
            np.ones(p.shape[1], np.bool_),
        )
        figures.formation(ax, p, a, color, f"t = {tr.t[k]:.0f} s")
    ax.set_title("(b) formation and edges")
    figures.save(fig, path, result.label)


def errors(result: RunResult, path: Path) -> None:
    """(a) positional errors and (b) attitude errors per axis and UAV (Figs. 4, 6, 8)."""
    tr, s = result.trace, _stride(result)
    fig, axes = figures.pyplot().subplots(2, 3, figsize=(13, 6.5), sharex=True)
    names = (("e_x (m)", "e_y (m)", "e_z (m)"), ("e_phi (rad)", "e_theta (rad)", "e_psi (rad)"))
    for row, err in enumerate((result.pos_err, result.att_err)):
        for c in range(3):
            ax = axes[row, c]
            for i, vid in enumerate(result.mission.vehicle_ids):
                ax.plot(tr.t[::s], err[::s, c, i], lw=0.8, label=f"UAV {vid}")
            ax.set_ylabel(names[row][c])
            ax.grid(alpha=0.3)
            if row == 1:
                ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7, ncol=2)
    figures.save(fig, path, f"{result.label}: (a) positional errors, (b) attitude errors")


def write_figures(result: RunResult, out: Path) -> list[Path]:
    """Both figures of one run into ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    stem = result.label.replace("/", "-")
    paths = [out / f"{stem}-trajectories.png", out / f"{stem}-errors.png"]
    trajectories(result, paths[0])
    errors(result, paths[1])
    return paths
