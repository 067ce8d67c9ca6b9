"""Bundled emulator (N quadrotors of the paper's model, PX4-like over MAVLink) and the study."""

__version__ = "0.1.0"
