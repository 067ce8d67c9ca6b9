"""Bundled emulator (N quadrotors of the paper's model behind PX4-like MAVLink) and offline study."""

__version__ = "0.1.0"
