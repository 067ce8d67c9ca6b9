"""Placing vehicles with their own local origins into the one shared ENU frame of the mission.

Every PX4 instance reports LOCAL_POSITION_NED relative to its own origin (FACTS.md: instances
4.9 m apart both report x = y = 0 at rest). The shared frame is the mission's ENU frame, anchored
so that slot 0's local origin sits at slot 0's initial (x, y) on the ground. The others follow

* from geodetic origins (the default, when every vehicle reported one): the horizontal NED offset
  of each origin from slot 0's, by PX4's azimuthal-equidistant projection (:mod:`gcs.core.frames`);
* from the mission (the fallback): each vehicle's origin at its own initial (x, y), which is
  where PX4 SITL and the bundled emulator put a vehicle started at its initial position.

Heights are not taken from geodetic altitudes: PX4 SITL homes on the same ground scatter 1.1 m
in altitude (FACTS.md, four vehicles), so each vehicle's z comes from its own local frame, whose
origin is within 0.5 m of its ground level.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gcs.core import frames

Origin = tuple[float, float, float]


def origin_offsets(
    origins: Sequence[Origin | None], initial_positions: np.ndarray
) -> tuple[np.ndarray, str]:
    """((3, N) ENU position of every local origin in the shared frame, "geodetic" | "mission").

    ``initial_positions`` is the mission's (N, 3) ENU initial positions.
    """
    anchor = np.array([initial_positions[0, 0], initial_positions[0, 1], 0.0])
    if all(o is not None for o in origins):
        ref = origins[0]
        assert ref is not None
        lat = np.array([o[0] for o in origins if o is not None])
        lon = np.array([o[1] for o in origins if o is not None])
        ned = frames.geodetic_to_ned(lat, lon, np.full(len(lat), ref[2]), ref)
        enu = frames.enu_ned(ned)
        enu[:, 2] = 0.0
        return (enu + anchor).T, "geodetic"
    enu = np.array(initial_positions, dtype=float, copy=True)
    enu[:, 2] = 0.0
    return enu.T, "mission"


def to_shared(local_ned: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Positions (3, N) in the shared ENU frame from each vehicle's local NED (3, N)."""
    return frames.enu_ned(local_ned.T).T + offsets


def to_local(shared_enu: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Positions (3, N) in each vehicle's local NED frame from the shared ENU frame (the
    inverse of :func:`to_shared`)."""
    return frames.enu_ned((shared_enu - offsets).T).T
