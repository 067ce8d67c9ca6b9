"""The fleet: slots <-> system ids, and every vehicle's state as arrays in the shared frame.

Slots map to MAVLink system ids as the mission says (``[gcs] sysids``, default slot i -> i + 1), or
in order of discovery (``assign = "discovery"``: the first N autopilots heard take slots 0..N-1).
One link may carry several vehicles; they are told apart by system id only.

**Pinning.** A vehicle's path (the link and the address it speaks from) is fixed by its first
autopilot HEARTBEAT, as PX4 fixes its partner: the same system id from any other path is counted
as spoofed and ignored, and nothing of a vehicle is taken before that heartbeat. Declared second
paths (``second_paths``: e.g. the same vehicles again behind mavlink-router) are taken too. A
vehicle silent long enough to be lost may be pinned again by a heartbeat from a new path (a
restarted SITL instance, a radio that came back through another port), with a notice.
What was dropped is counted per peer address and kind, in bounded memory.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable
from typing import NamedTuple, TypedDict, Unpack

import numpy as np

from gcs import inputs, placement
from gcs.core import frames
from gcs.mavlink import fastcodec, px4
from gcs.mavlink.codec import Addr
from gcs.states import StateTable
from gcs.vehicle import CommandBudget, Streams, Vehicle

# Where a vehicle's packets come from: (the link, the remote address, or None on a stream link,
# whose one peer changes address with every reconnection).
Path = tuple[Hashable, Addr | None]
# Drop counters keep at most this many (peer, kind) keys; the rest add up under "other" (one
# key more per kind).
MAX_DROP_KEYS = 256
OTHER_PEER: Addr = ("other", 0)

UNKNOWN_SYSID = "unknown system id"
SPOOFED = "spoofed system id"
BEFORE_HEARTBEAT = "before its heartbeat"


class FleetState(NamedTuple):
    """States (3, N) in the shared ENU frame; ``fresh`` marks vehicles with a usable state."""

    p: np.ndarray
    v: np.ndarray
    eta: np.ndarray
    fresh: np.ndarray
    sampled_at: np.ndarray  # (N,) when each state arrived (GCS clock), NaN if none


class VehicleOptions(TypedDict, total=False):
    """What a :class:`Fleet` passes on to each :class:`Vehicle`: its fields of the same names."""

    stale_after_s: float
    command_timeout_s: float
    command_attempts: int
    param_period_s: float
    lost_after_s: float
    gcs_sysid: int
    state_rate_hz: float
    streams: Streams
    command_window: int | None
    command_budget: CommandBudget | None
    max_position_m: float


class Fleet:
    """N vehicle state machines in slot order, and the placement of their local frames."""

    def __init__(
        self,
        n: int,
        sysids: list[int] | None,
        initial_positions: np.ndarray,
        **vehicle_kw: Unpack[VehicleOptions],
    ) -> None:
        self.n = n
        self.initial_positions = np.asarray(initial_positions, dtype=float)
        self._vehicle_kw = vehicle_kw
        self.max_position_m = vehicle_kw.get("max_position_m", inputs.MAX_POSITION_M)
        self.command_budget = vehicle_kw.get("command_budget")  # one, shared by every vehicle
        self.slots: list[Vehicle | None] = [None] * n
        self.slot_sysids = np.zeros(n, dtype=np.int64)  # each slot's system id, 0 while empty
        self.states = StateTable.empty(n)  # every vehicle's row, by slot
        self.by_sysid: dict[int, Vehicle] = {}
        self.discovery = sysids is None
        if sysids is not None:
            for slot, sysid in enumerate(sysids):
                self._add(sysid, slot)
        self.offsets = np.zeros((3, n))
        self.placement: str | None = None
        self.paths: dict[int, Path] = {}  # pinned path per system id
        self.second_paths: set[Addr] = set()
        self.dropped: Counter[tuple[Addr, str]] = Counter()
        self.repinned: list[str] = []  # notices of vehicles pinned again, for the operator
        self._params: tuple[int, dict[str, np.ndarray]] | None = None
        # Every vehicle's, as passed on to each (Fleet.poll reads them for all at once).
        self._lost_after_s = vehicle_kw.get("lost_after_s", Vehicle.lost_after_s)
        self._stale_after_s = vehicle_kw.get("stale_after_s", Vehicle.stale_after_s)

    def _add(self, sysid: int, slot: int) -> Vehicle:
        vehicle = Vehicle(sysid, slot, states=self.states, row=slot, **self._vehicle_kw)
        self.slots[slot] = vehicle
        self.slot_sysids[slot] = sysid
        self.by_sysid[sysid] = vehicle
        return vehicle

    def admit(self, sysid: int, is_autopilot_heartbeat: bool, path: Path) -> Vehicle | str:
        """The vehicle whose message this is, or why it is dropped (counted in :attr:`dropped`
        under the path's address): :data:`UNKNOWN_SYSID`, :data:`SPOOFED` or
        :data:`BEFORE_HEARTBEAT`. In discovery mode a new autopilot takes the next free slot."""
        vehicle = self.by_sysid.get(sysid)
        # System id 0 is MAVLink's broadcast address, never a vehicle's (slot_sysids: 0, empty).
        discovered = self.discovery and is_autopilot_heartbeat and sysid > 0
        if vehicle is None and discovered and None in self.slots:
            vehicle = self._add(sysid, self.slots.index(None))
        if vehicle is None:
            return self._drop(path, UNKNOWN_SYSID)
        pinned = self.paths.get(sysid)
        if pinned is None or (vehicle.lost and is_autopilot_heartbeat and pinned != path):
            if not is_autopilot_heartbeat:
                return self._drop(path, BEFORE_HEARTBEAT)
            if pinned is not None:
                self.repinned.append(
                    f"vehicle {sysid}: heard again from {_where(path)} after it was lost "
                    f"on {_where(pinned)}; following it there"
                )
            self.paths[sysid] = path
            return vehicle
        if pinned == path or path[1] in self.second_paths:
            return vehicle
        return self._drop(path, SPOOFED)

    def _drop(self, path: Path, kind: str) -> str:
        key = (path[1] or OTHER_PEER, kind)
        if key not in self.dropped and len(self.dropped) >= MAX_DROP_KEYS:
            key = (OTHER_PEER, kind)
        self.dropped[key] += 1
        return kind

    def dropped_by_kind(self, kind: str) -> int:
        return sum(n for (_, k), n in self.dropped.items() if k == kind)

    @property
    def vehicles(self) -> list[Vehicle]:
        return [v for v in self.slots if v is not None]

    def place(self, use_geodetic: bool = True) -> str:
        """Fix the shared frame from the vehicles' origins (or the mission); returns the source."""
        origins = [v.origin if v is not None and use_geodetic else None for v in self.slots]
        self.offsets, self.placement = placement.origin_offsets(origins, self.initial_positions)
        return self.placement

    def param_table(self) -> dict[str, np.ndarray]:
        """Every px4.READ_PARAMS value per slot (N,), as each vehicle reported it (PX4's default
        until then, and for an empty slot); built again only after a vehicle read one."""
        read = int(self.states.params_read.sum())
        if self._params is None or self._params[0] != read:
            table = {
                name: np.array(
                    [default if v is None else v.param(name) for v in self.slots], dtype=float
                )
                for name, (_, default) in ((n, px4.PARAM_DEFAULTS[n]) for n in px4.READ_PARAMS)
            }
            self._params = (read, table)
        return self._params[1]

    def poll(self, now: float) -> None:
        """:meth:`Vehicle.poll` for each vehicle, in slot order, that it would change at ``now``:
        one :attr:`Vehicle.busy`, or silent for lost_after_s, or whose state is older than
        stale_after_s. All three are read off the state table for all at once, where a call
        per vehicle cost 0.3 ms a tick at 254 vehicles (asking each whether it was busy, 0.1)."""
        table = self.states
        silent = ~table.lost & ~(now - table.heard_at <= self._lost_after_s)  # NaN: never heard
        age = now - np.minimum(table.p_at, table.eta_at)
        aging = ~table.stale & (age > self._stale_after_s)  # NaN: no state yet
        for slot in np.flatnonzero(silent | aging | table.busy).tolist():
            vehicle = self.slots[slot]
            if vehicle is not None:
                vehicle.poll(now)

    def heard(self, slots: np.ndarray, now: float) -> list[int]:
        """:meth:`Vehicle.heard` of the vehicles in ``slots`` (distinct) at ``now``, at once;
        returns the slots of those that were lost (each has its notice: link back)."""
        table = self.states
        table.heard_at[slots] = now
        back = slots[table.lost[slots]].tolist()
        for slot in back:
            self.vehicle(slot).heard(now)
        return back

    def take_states(
        self,
        slots: np.ndarray,
        kinds: np.ndarray,
        compids: np.ndarray,
        values: np.ndarray,
        now: float,
    ) -> list[int]:
        """A burst of hot states (:mod:`gcs.mavlink.fastcodec`'s rows: message id ``kinds``, from
        components ``compids``, ``values`` (k, 8)) for the vehicles in ``slots``, in arrival
        order, taken as each vehicle's :meth:`Vehicle.take` would take them one by one (the
        vehicles were heard already): :meth:`gcs.states.StateTable.take` writes the plausible
        ones in one compiled call; what it leaves goes through ``take``, which counts and names
        what it refuses. Returns the slots of the vehicles that may have news
        (:meth:`Vehicle.has_news`): those a value was refused of, or fresh again."""
        left = self.states.take(slots, kinds, values, now, self.max_position_m)
        news: list[int] = []
        if left.any():
            for k in np.flatnonzero(left).tolist():
                slot = int(slots[k])
                self.vehicle(slot).take(int(kinds[k]), int(compids[k]), values[k].tolist(), now)
                news.append(slot)
        if self.states.stale[slots].any():
            # Fresh again by a state written (a row of a message it never takes leaves it).
            taken = ~left & (
                (kinds == fastcodec.LOCAL_POSITION_NED) | (kinds == fastcodec.ATTITUDE)
            )
            for slot in set(slots[taken].tolist()):
                self.vehicle(slot).refresh(now)
                news.append(slot)
        return news

    def vehicle(self, slot: int) -> Vehicle:
        """The vehicle in ``slot`` (one that has one)."""
        vehicle = self.slots[slot]
        assert vehicle is not None, f"slot {slot} has no vehicle"
        return vehicle

    def state(self, now: float) -> FleetState:
        """Positions, velocities, attitudes (3, N) in the shared ENU frame at time ``now``: the
        state table's rows with both a position and an attitude (NaN for the others)."""
        table = self.states
        known = table.known()
        nan = np.nan
        ned_p = np.where(known[:, None], table.p, nan).T
        ned_v = np.where(known[:, None], table.v, nan)
        att = np.where(known[:, None], table.eta, nan)
        p = placement.to_shared(ned_p, self.offsets)
        v = frames.enu_ned(ned_v).T
        eta = frames.euler_enu_ned(att).T
        return FleetState(p, v, eta, known & ~table.stale, np.where(known, table.p_at, nan))


def _where(path: Path) -> str:
    addr = path[1]
    return "the stream link" if addr is None else f"{addr[0]}:{addr[1]}"
