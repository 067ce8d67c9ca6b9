"""One vehicle's parameter store: PX4's documented subset (``gcs.mavlink.px4.PARAM_DEFAULTS``).

The MAVLink parameter protocol itself (PARAM_VALUE, bytewise integers) is in
:mod:`sim.emulator.mavface`;
this is only the data, with a stable index per name as PX4 gives (its own list is ~900 long, ours
is the documented subset, so ``param_count`` differs from PX4's and says so).
"""

from __future__ import annotations

from gcs.mavlink import px4


class Params:
    """Name -> (MAV_PARAM_TYPE, value), in a fixed order; values are kept as floats."""

    def __init__(self, sysid: int) -> None:
        self._types = {name: t for name, (t, _) in px4.PARAM_DEFAULTS.items()}
        self._values = {name: float(v) for name, (_, v) in px4.PARAM_DEFAULTS.items()}
        self._values["MAV_SYS_ID"] = float(sysid)
        self.names = sorted(self._values)
        self.version = 0  # bumped on every set, so users can cache what they derive

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def param_type(self, name: str) -> int:
        return self._types[name]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def set(self, name: str, value: float) -> None:
        """Store ``value``; integer parameters are truncated like PX4's int32 storage."""
        if self._types[name] == px4.MAV_PARAM_TYPE_INT32:
            value = float(int(value))
        self._values[name] = float(value)
        self.version += 1
