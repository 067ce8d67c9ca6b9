"""The fleet's latest accepted states as arrays, one row per slot: what the law reads, and
when each vehicle was last heard and whether it is lost, busy, commanded or has news (what the
fleet, the sequence and the station read for all vehicles at once, each tick).

Each :class:`gcs.vehicle.Vehicle` reads and writes its own row (``position_ned`` and the rest
are views of it), so a message decoded by pymavlink lands here exactly as before; the receive
path's burst form (:meth:`StateTable.take`, for :meth:`gcs.fleet.Fleet.take_states`) checks
and writes a whole burst of states in one compiled call, where one Python call per state cost
about 2.3 us; and :meth:`gcs.fleet.Fleet.state` reads the table with
no per-vehicle gather. A row is NaN (times NaN) until its first accepted sample. Frames: NED
positions and velocities of each vehicle's own local frame, FRD-in-NED Euler angles, as
LOCAL_POSITION_NED and ATTITUDE carry them (``gcs.core.frames`` converts, nowhere else).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs import inputs
from gcs.core.jit import jit
from gcs.mavlink.fastcodec import ATTITUDE, LOCAL_POSITION_NED


@dataclass
class StateTable:
    p: np.ndarray  # (n, 3) LOCAL_POSITION_NED x, y, z (m)
    v: np.ndarray  # (n, 3) vx, vy, vz (m/s)
    eta: np.ndarray  # (n, 3) ATTITUDE roll, pitch, yaw (rad)
    p_at: np.ndarray  # (n,) GCS time the position was taken (s), NaN before
    eta_at: np.ndarray  # (n,) GCS time the attitude was taken (s), NaN before
    stale: np.ndarray  # (n,) bool: older than the vehicle's stale_after_s (Vehicle.poll)
    jumping: np.ndarray  # (n,) bool: confirming a position jump (Vehicle._reachable)
    # The link's side, beside the states for the same reason (gcs.fleet.Fleet.poll and heard
    # read them for every vehicle at once):
    heard_at: np.ndarray  # (n,) GCS time anything last came from it (s), NaN before
    lost: np.ndarray  # (n,) bool: silent for its lost_after_s (Vehicle.poll)
    busy: np.ndarray  # (n,) bool: Vehicle.busy, set as it may become so, kept by its poll
    # What the station reads of every vehicle each tick (gcs.sequence, gcs.station, gcs.fleet):
    commanded: np.ndarray  # (n,) bool: Vehicle.commanded, under the GCS's setpoints
    news: np.ndarray  # (n,) bool: Vehicle.has_news, something queued or noted since its drain
    params_read: np.ndarray  # (n,) int64: Vehicle.params_read, Fleet.param_table's cache key

    @classmethod
    def empty(cls, n: int) -> StateTable:
        nan3 = np.full((n, 3), np.nan)
        return cls(
            p=nan3,
            v=nan3.copy(),
            eta=nan3.copy(),
            p_at=np.full(n, np.nan),
            eta_at=np.full(n, np.nan),
            stale=np.zeros(n, dtype=bool),
            jumping=np.zeros(n, dtype=bool),
            heard_at=np.full(n, np.nan),
            lost=np.zeros(n, dtype=bool),
            busy=np.zeros(n, dtype=bool),
            commanded=np.zeros(n, dtype=bool),
            news=np.zeros(n, dtype=bool),
            params_read=np.zeros(n, dtype=np.int64),
        )

    def known(self) -> np.ndarray:
        """(n,) rows with both a position and an attitude."""
        return ~(np.isnan(self.p_at) | np.isnan(self.eta_at))

    def warm_up(self) -> None:
        """Compile :meth:`take` (seconds on a cold cache) before any state arrives."""
        none = np.zeros(0, dtype=np.int64)
        self.take(none, none, np.zeros((0, 8)), 0.0, inputs.MAX_POSITION_M)

    def take(
        self, slots: np.ndarray, kinds: np.ndarray, values: np.ndarray, now: float, bound_m: float
    ) -> np.ndarray:
        """Write a burst of hot states (gcs.mavlink.fastcodec rows: message ids ``kinds``,
        ``values`` (k, 8); rows ``slots``) taken at ``now``, in order, each checked as
        :mod:`gcs.inputs` checks one (coordinates within ``bound_m``); returns (k,) bool, the
        rows left for :meth:`gcs.vehicle.Vehicle.take` to take one by one, in order: every
        row those checks refuse (it names why) and, after a refused position, every later
        position of that vehicle (each is checked against the last one taken); every position
        of a vehicle confirming a jump."""
        return _take(
            self.p,
            self.v,
            self.eta,
            self.p_at,
            self.eta_at,
            self.jumping,
            np.ascontiguousarray(slots, dtype=np.int64),
            np.ascontiguousarray(kinds, dtype=np.int64),
            np.ascontiguousarray(values, dtype=np.float64),
            now,
            bound_m,
            inputs.MAX_SPEED_MPS,
            inputs.MAX_RESET_M,
            inputs.ANGLE_SLACK_RAD,
        )


@jit
def _take(
    p: np.ndarray,
    v: np.ndarray,
    eta: np.ndarray,
    p_at: np.ndarray,
    eta_at: np.ndarray,
    jumping: np.ndarray,
    slots: np.ndarray,
    kinds: np.ndarray,
    values: np.ndarray,
    now: float,
    bound: float,
    max_speed: float,
    max_reset: float,
    slack: float,
) -> np.ndarray:
    # The checks of gcs.inputs.local_state, reachable and attitude, row by row in arrival order.
    # A sum of squares may differ from math.hypot in the last bit: at a bound to the ulp a row
    # may be left to the one-by-one path, which then decides; never the other way round.
    k = slots.shape[0]
    left = np.zeros(k, dtype=np.bool_)
    diverted_p = np.zeros(p.shape[0], dtype=np.bool_)
    for j in range(k):
        s = slots[j]
        x0, x1, x2 = values[j, 1], values[j, 2], values[j, 3]
        if kinds[j] == LOCAL_POSITION_NED:
            if diverted_p[s] or jumping[s]:
                left[j] = diverted_p[s] = True
                continue
            v0, v1, v2 = values[j, 4], values[j, 5], values[j, 6]
            ok = (
                np.isfinite(x0 + x1 + x2 + v0 + v1 + v2)
                and max(abs(x0), abs(x1), abs(x2)) <= bound
                and np.sqrt(v0 * v0 + v1 * v1 + v2 * v2) <= max_speed
            )
            if ok and not np.isnan(p_at[s]):
                d0, d1, d2 = x0 - p[s, 0], x1 - p[s, 1], x2 - p[s, 2]
                reach = max_speed * max(now - p_at[s], 0.0) + max_reset
                ok = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) <= reach
            if not ok:
                left[j] = diverted_p[s] = True
                continue
            p[s, 0], p[s, 1], p[s, 2] = x0, x1, x2
            v[s, 0], v[s, 1], v[s, 2] = v0, v1, v2
            p_at[s] = now
        elif kinds[j] == ATTITUDE:  # no history: a refused one leaves the next ones alone
            ok = (
                np.isfinite(x0 + x1 + x2)
                and max(abs(x0), abs(x2)) <= np.pi + slack
                and abs(x1) <= np.pi / 2 + slack
            )
            if not ok:
                left[j] = True
                continue
            eta[s, 0], eta[s, 1], eta[s, 2] = x0, x1, x2
            eta_at[s] = now
    return left
