"""Where the shipped mission files are: the package data of ``gcs.missions``, which pyproject.toml
maps to the repository's ``missions/``, found with importlib.resources in a wheel, a
``pip install --user`` and an editable install alike."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

# gcs imported straight from a checkout that is not the installed one (``python -m gcs`` in the
# repository after a plain ``pip install .``): no gcs.missions, the missions sit beside it.
_CHECKOUT = Path(__file__).resolve().parent.parent / "missions"


def missions_dir() -> Path:
    """The directory holding the shipped missions (tetrahedron, octahedron, cube, examples)."""
    try:
        root = resources.files("gcs.missions")
    except ModuleNotFoundError:
        return _CHECKOUT
    return Path(str(root))  # installed as files: a wheel is unpacked, never imported zipped
