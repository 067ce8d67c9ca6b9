"""The ground station's time: the wall clock (optionally scaled), or the vehicles' own clock.

* :class:`WallClock`: monotonic seconds since start times ``scale``. Real vehicles, and an
  emulator that keeps up with ``--speed F`` (then ``scale = F``).
* :class:`VehicleClock`: the newest ``time_boot_ms`` the vehicles sent, for an emulator that
  drives all its vehicles from one clock (the bundled one does). Rates, timeouts and the
  formation clock then follow emulator time even when the emulator falls behind its ``--speed``
  on a loaded machine. If every vehicle falls silent, time goes on at ``scale`` after
  ``stall_s``, so timeouts still fire.

Both offer ``now()``, ``observe(msg)`` and ``await wait_until(t)``; the schedule in
:mod:`gcs.station` uses nothing else.
"""

from __future__ import annotations

import asyncio
import contextlib
import time

from pymavlink.dialects.v20 import common as mavlink


class WallClock:
    """Monotonic seconds since start, times ``scale``."""

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale
        self.t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self.t0) * self.scale

    def observe(self, msg: mavlink.MAVLink_message) -> None:
        """Wall time ignores the vehicles."""

    async def wait_until(self, t: float) -> float:
        """Sleep until GCS time ``t``; returns how late we woke, in wall milliseconds."""
        wall = self.t0 + t / self.scale
        await asyncio.sleep(max(0.0, wall - time.monotonic()))
        return (time.monotonic() - wall) * 1000.0


class VehicleClock:
    """The vehicles' ``time_boot_ms`` (seconds), extrapolated at ``scale`` when all are silent."""

    def __init__(self, scale: float = 1.0, stall_s: float = 0.2) -> None:
        self.scale = scale
        self.stall_s = stall_s
        self.t_vehicle = 0.0
        self.w_vehicle = time.monotonic()
        self._event = asyncio.Event()

    def now(self) -> float:
        silent = (time.monotonic() - self.w_vehicle) * self.scale
        return self.t_vehicle + max(0.0, silent - self.stall_s)

    def observe(self, msg: mavlink.MAVLink_message) -> None:
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None and t_ms / 1000.0 > self.t_vehicle:
            self.t_vehicle = t_ms / 1000.0
            self.w_vehicle = time.monotonic()
            self._event.set()

    async def wait_until(self, t: float) -> float:
        """Wait until vehicle time reaches ``t``; returns how late, in vehicle milliseconds."""
        while (now := self.now()) < t:
            self._event.clear()
            # If nothing arrives, extrapolated time reaches t after this many wall seconds.
            wall = (t - self.t_vehicle + self.stall_s) / self.scale
            wall -= time.monotonic() - self.w_vehicle
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._event.wait(), max(wall, 1e-3))
        return (now - t) * 1000.0
