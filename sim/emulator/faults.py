"""Per-vehicle link faults: packet loss, latency and jitter in each direction, kill / revive.

Everything is in emulator time and seeded (one generator per vehicle from ``--seed``), so a
scripted fault run is reproducible at any ``--speed``. Faults are set three ways, all with the
same JSON object for one vehicle (sysid), e.g.::

    {"sysid": 2, "loss_down": 0.3, "latency_up": 0.05, "jitter_up": 0.02}
    {"sysid": 2, "kill": true}        {"sysid": 2, "revive": true}

* ``--fault-script FILE``: a JSON list of such objects, each with ``"t"`` (emulator seconds)
  at which it applies;
* ``--control-port P``: a UDP socket on the bind address taking one such object per datagram
  at run time (answers ``{"ok": true}`` or ``{"error": ...}``);
* :meth:`Faults.apply` from Python.

``up`` is ground station -> vehicle, ``down`` vehicle -> ground station. Loss is a probability
per datagram; latency plus a uniform jitter in [0, jitter] delays each datagram (order can change
under jitter, as on a real radio). A killed link drops everything both ways until revived.
"""

from __future__ import annotations

import heapq
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FIELDS = ("loss_up", "loss_down", "latency_up", "latency_down", "jitter_up", "jitter_down")


@dataclass
class LinkFault:
    """The fault state of one vehicle's link."""

    loss_up: float = 0.0
    loss_down: float = 0.0
    latency_up: float = 0.0
    latency_down: float = 0.0
    jitter_up: float = 0.0
    jitter_down: float = 0.0
    dead: bool = False

    def clean(self) -> bool:
        return not self.dead and not any(getattr(self, f) for f in FIELDS)


@dataclass(order=True)
class _Held:
    due: float
    seq: int
    payload: Any = field(compare=False)


def _number(key: str, value: Any) -> float:
    """A fault field's JSON value as a finite number; ValueError naming it otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{key} must be a finite number, got {value!r}")
    return float(value)


class Faults:
    """Fault states and delayed datagrams of a fleet; direction is ``"up"`` or ``"down"``."""

    def __init__(self, sysids: list[int], seed: int) -> None:
        self.links = {s: LinkFault() for s in sysids}
        seeds = np.random.SeedSequence(seed).spawn(len(sysids))
        self._rng = {s: np.random.default_rng(q) for s, q in zip(sysids, seeds, strict=True)}
        self._held: list[_Held] = []
        self._seq = 0
        self._script: list[tuple[float, dict[str, Any]]] = []
        self.faulty: set[int] = set()  # sysids whose link is not clean (the fast path skips)
        self.dropped = 0

    def apply(self, change: dict[str, Any]) -> None:
        """Apply one JSON fault object (see the module docstring); raises ValueError if bad."""
        sysid = change.get("sysid")
        if isinstance(sysid, bool) or not isinstance(sysid, int) or sysid not in self.links:
            raise ValueError(f"unknown sysid {sysid!r}")
        link = self.links[sysid]
        for key, value in change.items():
            if key in ("sysid", "t"):
                continue
            if key == "kill":
                link.dead = bool(value)
            elif key == "revive":
                link.dead = not bool(value)
            elif key in FIELDS:
                v = _number(key, value)
                if v < 0 or (key.startswith("loss") and v > 1):
                    raise ValueError(f"{key} out of range: {value!r}")
                setattr(link, key, v)
            else:
                raise ValueError(f"unknown fault field {key!r}")
        if link.clean():
            self.faulty.discard(sysid)
        else:
            self.faulty.add(sysid)

    def load_script(self, text: str) -> None:
        """A JSON list of fault objects with ``t``; validated now, applied by :meth:`due`."""
        items = json.loads(text)
        if not isinstance(items, list):
            raise ValueError("fault script must be a JSON list")
        for item in items:
            if not isinstance(item, dict) or "t" not in item:
                raise ValueError(f"fault script entry needs a 't': {item!r}")
            at = _number("t", item["t"])
            trial = Faults(list(self.links), 0)
            trial.apply(item)
            self._script.append((at, item))
        self._script.sort(key=lambda e: e[0])

    def pass_through(self, t: float, sysid: int, direction: str, payload: Any) -> Any | None:
        """The payload if it goes out now, None if dropped or held (released by :meth:`due`)."""
        if sysid not in self.faulty:
            return payload
        link = self.links[sysid]
        rng = self._rng[sysid]
        if link.dead or rng.random() < getattr(link, f"loss_{direction}"):
            self.dropped += 1
            return None
        delay = getattr(link, f"latency_{direction}")
        jitter = getattr(link, f"jitter_{direction}")
        if jitter:
            delay += rng.uniform(0.0, jitter)
        if delay <= 0.0:
            return payload
        self._seq += 1
        heapq.heappush(self._held, _Held(t + delay, self._seq, payload))
        return None

    def due(self, t: float) -> list[Any]:
        """Scripted changes up to ``t`` are applied; held payloads now due are returned."""
        while self._script and self._script[0][0] <= t:
            self.apply(self._script.pop(0)[1])
        out = []
        while self._held and self._held[0].due <= t:
            out.append(heapq.heappop(self._held).payload)
        return out
