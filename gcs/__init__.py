"""Ground station: flies formations of PX4 multirotors over MAVLink with the paper's law."""

__version__ = "0.1.0"
