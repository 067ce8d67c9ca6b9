"""When each stream of one PX4 MAVLink instance is due (sans-I/O, emulator time).

PX4 runs one MAVLink instance per link, each with its own stream set and rates (its *mode*); a
vehicle of the emulator has one :class:`Schedule` per link it serves. Intervals start at the
mode's default rates and change with SET_MESSAGE_INTERVAL (-1 off, 0 back to the default).
Messages are due on the 10 ms ticks of the fleet with their phase kept, so any rate up to 100 Hz
is exact on average.

Phase, as PX4's MavlinkStream keeps it: a stream's first message goes ``phase_s`` after boot
(PX4 instances do not start their streams in the same instant: the fleet staggers them, see
``FleetOptions.stream_stagger_s``); a new interval for a running stream keeps its last slot (PX4's
``set_interval`` changes the interval, not ``_last_sent``), so the next message is one new
interval after the last one, or at once if that is past; a stream turned on goes at once.
"""

from __future__ import annotations

import math
from collections.abc import Collection

from pymavlink.dialects.v20 import common as mav


class Schedule:
    """The streams of one link: ``rates_hz`` (message name -> Hz) limited to the message ids
    this vehicle can send (``sendable``)."""

    def __init__(
        self, rates_hz: dict[str, float], sendable: Collection[int], phase_s: float = 0.0
    ) -> None:
        self.default = {
            getattr(mav, f"MAVLINK_MSG_ID_{name}"): 1.0 / hz
            for name, hz in rates_hz.items()
            if getattr(mav, f"MAVLINK_MSG_ID_{name}", None) in sendable
        }
        self.interval: dict[int, float] = dict(self.default)  # period of each stream on, s
        self._due: dict[int, float] = dict.fromkeys(self.interval, phase_s)
        self._next_due = phase_s

    def take_due(self, t: float) -> list[int]:
        """The message ids due at ``t``, each then scheduled one interval after its slot."""
        if t < self._next_due:
            return []
        due_now = []
        for msgid, due in self._due.items():
            if due <= t:
                interval = self.interval[msgid]
                # Keep the phase: the next message is one interval after the previous slot.
                self._due[msgid] = due + interval if t - due < interval else t + interval
                due_now.append(msgid)
        self._next_due = min(self._due.values(), default=math.inf)
        return due_now

    def set(self, t: float, msgid: int, period_s: float | None) -> None:
        """Stream ``msgid`` every ``period_s`` from ``t`` on (None: stop it; 0: its default, or
        stop it if it has none)."""
        if period_s is None or (period_s == 0 and msgid not in self.default):
            self.interval.pop(msgid, None)
            self._due.pop(msgid, None)
        else:
            interval = self.default[msgid] if period_s == 0 else period_s
            if msgid in self._due:  # one new interval after its last slot
                self._due[msgid] += interval - self.interval[msgid]
            else:
                self._due[msgid] = t
            self.interval[msgid] = interval
        self._next_due = min(self._due.values(), default=math.inf)

    def stop_all(self) -> None:
        """Every stream off (for runs that read the fleet directly)."""
        self.interval.clear()
        self._due.clear()
        self._next_due = math.inf
