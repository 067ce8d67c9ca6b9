"""What the operator reads: the vehicles' notices digested into few lines (sans-I/O, no clock).

Eight vehicles connect, arm, take off and land together; told one by one that is eight lines per
event, and a cube's vehicles land over 25 s. The same notice from several vehicles is one line
("vehicles 1-8: OFFBOARD, armed, ACTIVE"), told once every vehicle has said it, before the
sequence's next step, or at the latest :data:`HOLD_S` (warnings, errors) or :data:`INFO_HOLD_S`
after it first came; the live status table shows the moment. ``detail`` notices (where each
local origin came from) are not told. The event log (``events.log`` in the log directory,
written by the station) has every notice as it came.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gcs.vehicle import Level, Notice

HOLD_S = 1.0  # a warning or an error is told at most this long after it first came
INFO_HOLD_S = 30.0  # other news: when every vehicle has said it, at the next step, or this late
JOIN_S = 1.0  # a complete group waits this long for companions (PX4 heartbeats come at 1 Hz)
URGENT = frozenset({"warning", "error"})
QUIET_LEVELS = frozenset({"detail"})


@dataclass
class _Group:
    first: float
    sysids: list[int] = field(default_factory=list)
    complete_at: float | None = None


@dataclass(frozen=True)
class Line:
    """One line for the terminal."""

    level: Level
    text: str


class Digest:
    """Groups notices of ``n`` vehicles by (level, text); groups told at the same moment to the
    same vehicles share a line ("vehicles 1-8: says 'Disarmed by landing'; OFFBOARD, disarmed")."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._groups: dict[tuple[Level, str], _Group] = {}

    def add(self, notice: Notice, now: float) -> None:
        """Take one notice (told later by :meth:`due` or :meth:`flush`)."""
        if notice.level in QUIET_LEVELS:
            return
        group = self._groups.setdefault((notice.level, notice.text), _Group(now))
        if notice.sysid not in group.sysids:
            group.sysids.append(notice.sysid)
        if len(group.sysids) >= self.n and group.complete_at is None:
            group.complete_at = now

    def due(self, now: float) -> list[Line]:
        """Lines of the groups whose time has come, oldest first."""

        def ready(level: Level, group: _Group) -> bool:
            if group.complete_at is not None and now - group.complete_at >= JOIN_S:
                return True
            return now - group.first >= (HOLD_S if level in URGENT else INFO_HOLD_S)

        keys = [key for key, group in self._groups.items() if ready(key[0], group)]
        # Complete groups of the same level leave with them (sharing a line where the vehicles
        # are the same), whether or not their own wait is over.
        levels = {key[0] for key in keys}
        keys += [
            key
            for key, group in self._groups.items()
            if key not in keys and key[0] in levels and group.complete_at is not None
        ]
        return self._tell(keys)

    def flush(self) -> list[Line]:
        """Every line still held (before a step of the sequence is told, and at the end)."""
        return self._tell(list(self._groups))

    def _tell(self, keys: list[tuple[Level, str]]) -> list[Line]:
        shared: dict[tuple[Level, tuple[int, ...]], list[str]] = {}
        for key in keys:
            group = self._groups.pop(key)
            shared.setdefault((key[0], tuple(sorted(group.sysids))), []).append(key[1])
        return [
            Line(level, f"{vehicles(list(ids))}: {'; '.join(texts)}")
            for (level, ids), texts in shared.items()
        ]


def vehicles(sysids: list[int]) -> str:
    """``vehicle 3`` or ``vehicles 1-4, 6``: system ids as ranges."""
    ids = sorted(set(sysids))
    if len(ids) == 1:
        return f"vehicle {ids[0]}"
    spans: list[list[int]] = []
    for s in ids:
        if spans and s == spans[-1][1] + 1:
            spans[-1][1] = s
        else:
            spans.append([s, s])
    parts = [f"{a}" if a == b else f"{a}-{b}" for a, b in spans]
    return "vehicles " + ", ".join(parts)
