"""The ground station's time: the wall clock (optionally scaled), or the vehicles' own clock.

* :class:`WallClock`: monotonic seconds since start times ``scale``. Real vehicles, and an
  emulator that keeps up with ``--speed F`` (then ``scale = F``).
* :class:`VehicleClock`: the newest ``time_boot_ms`` the vehicles sent, for an emulator that
  drives all its vehicles from one clock (the bundled one does). Rates, timeouts and the
  formation clock then follow emulator time even when the emulator falls behind its ``--speed``
  on a loaded machine. If every vehicle falls silent, time goes on at ``scale`` after
  ``stall_s``, so timeouts still fire. No single packet can move it: a time further ahead than
  the clock could have run since the last sample (:data:`MAX_AHEAD_S` beyond it) is an outlier,
  counted in ``rejected`` and not used, unless :data:`CONFIRM_SAMPLES` consecutive samples agree
  on the new offset between vehicle and wall time (the emulator restarted, ahead). Times behind
  the clock (a vehicle that rebooted) are never followed backwards.

Both offer ``now()``, ``observe(msg)``, ``observe_ms(time_boot_ms)``, ``observe_many`` (a
burst's times), ``vehicle_s`` (the newest vehicle time seen, for the report) and
``await wait_until(t)``; the schedule in :mod:`gcs.station` uses nothing else.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink


class _Clock:
    """What both clocks take from a message: its time_boot_ms, if it has one."""

    def observe(self, msg: mavlink.MAVLink_message) -> None:
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None:
            self.observe_ms(t_ms)

    def observe_ms(self, t_ms: float) -> None:
        raise NotImplementedError

    def observe_many(self, t_ms: np.ndarray) -> None:
        """:meth:`observe_ms` of each of a burst's times, in order."""
        for t in t_ms.tolist():
            self.observe_ms(t)


class WallClock(_Clock):
    """Monotonic seconds since start, times ``scale``."""

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale
        self.t0 = time.monotonic()
        self.rejected = 0  # it follows no vehicle time, so it rejects none
        self._newest_ms = -math.inf

    def now(self) -> float:
        return (time.monotonic() - self.t0) * self.scale

    @property
    def vehicle_s(self) -> float:
        """The newest time_boot_ms a vehicle sent, in seconds (NaN before any): wall time does
        not follow it, the report compares the two (an emulator or SITL behind real time)."""
        return self._newest_ms / 1000.0 if self._newest_ms > -math.inf else math.nan

    def observe_ms(self, t_ms: float) -> None:
        if t_ms > self._newest_ms:
            self._newest_ms = t_ms

    def observe_many(self, t_ms: np.ndarray) -> None:
        """It keeps only the newest: one max for the burst."""
        if t_ms.size:
            self.observe_ms(float(t_ms.max()))

    async def wait_until(self, t: float) -> float:
        """Sleep until GCS time ``t``; returns how late we woke, in wall milliseconds."""
        wall = self.t0 + t / self.scale
        await asyncio.sleep(max(0.0, wall - time.monotonic()))
        return (time.monotonic() - wall) * 1000.0


# How far ahead of the time the clock could have reached a sample may be: the bundled emulator
# catches up by batching up to 10 control ticks (0.2 s) when it fell behind.
MAX_AHEAD_S = 0.5
# Consecutive outliers that agree with each other (offsets within MAX_AHEAD_S) that move it.
CONFIRM_SAMPLES = 25


class VehicleClock(_Clock):
    """The vehicles' ``time_boot_ms`` (seconds), extrapolated at ``scale`` when all are silent."""

    def __init__(self, scale: float = 1.0, stall_s: float = 0.2) -> None:
        self.scale = scale
        self.stall_s = stall_s
        self.t_vehicle = 0.0
        self.w_vehicle = time.monotonic()
        self.rejected = 0  # samples too far ahead, not followed
        self._started = False
        self._candidate: tuple[float, int] | None = None  # (vehicle - wall offset, agreeing)
        self._event = asyncio.Event()

    def now(self) -> float:
        silent = (time.monotonic() - self.w_vehicle) * self.scale
        return self.t_vehicle + max(0.0, silent - self.stall_s)

    @property
    def vehicle_s(self) -> float:
        """The vehicle time this clock follows (NaN before the first sample)."""
        return self.t_vehicle if self._started else math.nan

    def observe_ms(self, t_ms: float) -> None:
        """A vehicle's time_boot_ms (a decoded state's, gcs.mavlink.fastcodec)."""
        t, wall = t_ms / 1000.0, time.monotonic()
        if t <= self.t_vehicle:
            return
        reachable = self.t_vehicle + (wall - self.w_vehicle) * self.scale + MAX_AHEAD_S
        if self._started and t > reachable and not self._confirmed(t - wall * self.scale):
            self.rejected += 1
            return
        self._started, self._candidate = True, None
        self.t_vehicle, self.w_vehicle = t, wall
        self._event.set()

    def _confirmed(self, offset: float) -> bool:
        """Whether an outlier with this vehicle-minus-wall ``offset`` is the last of
        CONFIRM_SAMPLES consecutive ones that agree."""
        if self._candidate is not None and abs(offset - self._candidate[0]) <= MAX_AHEAD_S:
            agreeing = self._candidate[1] + 1
        else:
            agreeing = 1
        self._candidate = (offset, agreeing)
        return agreeing >= CONFIRM_SAMPLES

    async def wait_until(self, t: float) -> float:
        """Wait until vehicle time reaches ``t``; returns how late, in vehicle milliseconds."""
        while (now := self.now()) < t:
            self._event.clear()
            # If nothing arrives, extrapolated time reaches t after this many wall seconds.
            wall = (t - self.t_vehicle + self.stall_s) / self.scale
            wall -= time.monotonic() - self.w_vehicle
            # asyncio.timeout, not wait_for: 3.11's wait_for loses a cancellation that arrives
            # as the event is set (cpython gh-86296), and the station would fly on.
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(wall, 1e-3)):
                    await self._event.wait()
        return (now - t) * 1000.0
