"""Where the shipped mission files are: the checkout's ``missions/``, or, for an installed wheel,
the copy it installs under ``<prefix>/share/formation-gcs/missions`` (pyproject's data-files)."""

from __future__ import annotations

import sys
from pathlib import Path

_CHECKOUT = Path(__file__).resolve().parent.parent / "missions"
_INSTALLED = Path(sys.prefix) / "share" / "formation-gcs" / "missions"


def missions_dir() -> Path:
    """The directory holding the shipped missions (tetrahedron, octahedron, cube, examples)."""
    return _CHECKOUT if _CHECKOUT.is_dir() else _INSTALLED
