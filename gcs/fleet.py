"""The fleet: slots <-> system ids, and every vehicle's state as arrays in the shared frame.

Slots map to MAVLink system ids as the mission says (``[gcs] sysids``, default slot i -> i + 1), or
in order of discovery (``assign = "discovery"``: the first N autopilots heard take slots 0..N-1).
One link may carry several vehicles; they are told apart by system id only.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs import frames, placement
from gcs.vehicle import Vehicle


class FleetState(NamedTuple):
    """States (3, N) in the shared ENU frame; ``fresh`` marks vehicles with a usable state."""

    p: np.ndarray
    v: np.ndarray
    eta: np.ndarray
    fresh: np.ndarray
    sampled_at: np.ndarray  # (N,) when each state arrived (GCS clock), NaN if none


class Fleet:
    """N vehicle state machines in slot order, and the placement of their local frames."""

    def __init__(
        self, n: int, sysids: list[int] | None, initial_positions: np.ndarray, **vehicle_kw: float
    ) -> None:
        self.n = n
        self.initial_positions = np.asarray(initial_positions, dtype=float)
        self._vehicle_kw = vehicle_kw
        self.slots: list[Vehicle | None] = [None] * n
        self.by_sysid: dict[int, Vehicle] = {}
        self.discovery = sysids is None
        if sysids is not None:
            for slot, sysid in enumerate(sysids):
                self._add(sysid, slot)
        self.offsets = np.zeros((3, n))
        self.placement: str | None = None

    def _add(self, sysid: int, slot: int) -> Vehicle:
        vehicle = Vehicle(sysid, slot, **self._vehicle_kw)  # type: ignore[arg-type]
        self.slots[slot] = vehicle
        self.by_sysid[sysid] = vehicle
        return vehicle

    def vehicle_for(self, sysid: int, is_autopilot_heartbeat: bool) -> Vehicle | None:
        """The vehicle of ``sysid``; in discovery mode a new autopilot takes the next free slot."""
        vehicle = self.by_sysid.get(sysid)
        if vehicle is None and self.discovery and is_autopilot_heartbeat and None in self.slots:
            vehicle = self._add(sysid, self.slots.index(None))
        return vehicle

    @property
    def vehicles(self) -> list[Vehicle]:
        return [v for v in self.slots if v is not None]

    def place(self, use_geodetic: bool = True) -> str:
        """Fix the shared frame from the vehicles' origins (or the mission); returns the source."""
        origins = [v.origin if v is not None and use_geodetic else None for v in self.slots]
        self.offsets, self.placement = placement.origin_offsets(origins, self.initial_positions)
        return self.placement

    def state(self, now: float) -> FleetState:
        """Positions, velocities, attitudes (3, N) in the shared ENU frame at time ``now``."""
        ned_p = np.full((3, self.n), np.nan)
        ned_v = np.full((3, self.n), np.nan)
        att = np.full((3, self.n), np.nan)
        fresh = np.zeros(self.n, dtype=bool)
        sampled = np.full(self.n, np.nan)
        for k, vehicle in enumerate(self.slots):
            if vehicle is None or not vehicle.has_state():
                continue
            if vehicle.position_at is not None:
                sampled[k] = vehicle.position_at
            ned_p[:, k], ned_v[:, k], att[:, k] = (
                vehicle.position_ned,
                vehicle.velocity_ned,
                vehicle.attitude_ned,
            )
            fresh[k] = not vehicle.stale
        p = placement.to_shared(ned_p, self.offsets)
        v = frames.enu_ned(ned_v.T).T
        eta = frames.euler_enu_ned(att.T).T
        return FleetState(p, v, eta, fresh, sampled)
