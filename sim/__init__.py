"""Bundled emulator (N quadrotors of the paper's model, PX4-like over MAVLink) and the study."""

from gcs import __version__  # one version for both packages (pyproject reads it too)

__all__ = ["__version__"]
