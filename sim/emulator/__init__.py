"""The PX4-like emulator: autopilot and MAVLink face of each vehicle (sans-I/O), PX4's
control loops, the fleet on one clock, faults, and the asyncio edge (``sim serve``)."""
