"""What each vehicle's estimator reports, for all vehicles at once, from the physics state.

The physics runs in one shared ENU frame (:mod:`sim.model.dynamics`); every PX4 instance reports in
its
own local NED frame whose origin is its home on the ground (FACTS.md, "one local frame each"), so
a vehicle at rest reports x = y = z = 0 wherever it stands (up to its estimate error).
Geodetic positions come from the fleet reference through PX4's projection (:mod:`gcs.core.frames`).
The estimate is the truth plus the errors of :mod:`sim.model.disturbances` (PX4 EKF2-like by
default,
none with ``sim serve --ideal``); without errors this is the ground truth SIH sends as
HIL_STATE_QUATERNION.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs.core import frames
from sim.model.disturbances import Errors


class Telemetry(NamedTuple):
    """Per-vehicle estimates, each array indexed by vehicle first."""

    pos: np.ndarray  # (N, 3) local NED, m
    vel: np.ndarray  # (N, 3) local NED, m/s
    acc: np.ndarray  # (N, 3) specific force in NED, m/s^2 (what an IMU would integrate)
    euler: np.ndarray  # (N, 3) roll, pitch, yaw of FRD in NED, rad
    rates: np.ndarray  # (N, 3) body rates FRD, rad/s
    q: np.ndarray  # (N, 4) attitude quaternion w, x, y, z (FRD in NED)
    lat: np.ndarray  # (N,) deg
    lon: np.ndarray  # (N,) deg
    alt: np.ndarray  # (N,) m AMSL
    ground: np.ndarray  # (N,) bool, resting on the ground


def estimate(
    x: np.ndarray,
    origins_enu: np.ndarray,
    reference: tuple[float, float, float],
    specific_force_enu: np.ndarray,
    ground: np.ndarray,
    errors: Errors | None = None,
) -> Telemetry:
    """Telemetry from the (12, N) ENU state; ``origins_enu`` (N, 3) are the local origins;
    ``errors`` (NED, FRD) are added to what the estimator reports (None: the truth)."""
    pos = frames.enu_ned(x[0:3].T - origins_enu)
    vel = frames.enu_ned(x[3:6].T)
    euler = frames.euler_enu_ned(x[6:9].T)
    if errors is not None:
        pos = pos + errors.position
        vel = vel + errors.velocity
        euler = euler + errors.attitude
    rates = frames.body_rates_flu_frd(frames.euler_rates_to_body_rates(x[6:9].T, x[9:12].T))
    lat, lon, alt = frames.ned_to_geodetic(pos + frames.enu_ned(origins_enu), reference)
    return Telemetry(
        pos=pos,
        vel=vel,
        acc=frames.enu_ned(specific_force_enu.T),
        euler=euler,
        rates=rates,
        q=frames.euler_to_quaternion(euler),
        lat=lat,
        lon=lon,
        alt=alt,
        ground=ground,
    )
