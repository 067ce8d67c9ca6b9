"""The figures' one style, shared by the study (Figs. 3-8 of the paper), ``gcs plot`` and
``gcs mission check``: 3-D trajectories with their target, formation snapshots with the edges in
range, time series per vehicle. matplotlib is the ``[plot]`` extra, imported only when a figure
is drawn (files only, never a display), so the ground station runs without it."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.axes3d import Axes3D

EXTRA = "pip install 'formation-gcs[plot]'"
DPI = 110
SNAPSHOT_COLORS = ("tab:red", "tab:orange", "tab:green", "tab:blue")


class FiguresUnavailable(Exception):
    """matplotlib is not installed: the message says which extra brings it."""


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend, or :class:`FiguresUnavailable`."""
    try:
        import matplotlib
    except ImportError as exc:
        raise FiguresUnavailable(f"figures need {exc.name}: {EXTRA}") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def trajectories(
    ax: Axes3D, p: np.ndarray, labels: list[str], target: np.ndarray | None = None
) -> None:
    """Each vehicle's path ``p`` (T, 3, N) and, dashed, the target's (T, 3) when given."""
    for i, label in enumerate(labels):
        ax.plot(p[:, 0, i], p[:, 1, i], p[:, 2, i], lw=1, label=label)
    if target is not None:
        ax.plot(target[:, 0], target[:, 1], target[:, 2], "k--", lw=0.8, label="target")
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.legend(fontsize=7, loc="upper left")


def formation(ax: Axes3D, p: np.ndarray, a: np.ndarray, color: str, label: str) -> None:
    """Positions ``p`` (3, N) and the edges j -> i where ``a[i, j]`` is non-zero."""
    ax.scatter(p[0], p[1], p[2], color=color, s=18, label=label)
    for i, j in zip(*np.nonzero(a), strict=True):
        ax.plot(*np.stack([p[:, j], p[:, i]], axis=1), color=color, lw=0.6, alpha=0.7)
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.legend(fontsize=7)


def save(fig: Figure, path: Path, title: str | None = None) -> Path:
    """Lay out, write ``path`` (PNG) and free the figure."""
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    pyplot().close(fig)
    return path
