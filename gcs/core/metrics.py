"""Error metrics of a run: Table 6 (RMSE), Table 7 (settling time), Table 8 (mean, MSE, MAE).

Conventions (docs/study.md): positional RMSE = sqrt(mean over samples of ex^2 + ey^2 + ez^2) per
UAV over the whole run, attitude RMSE likewise over phi, theta, psi errors (angle minus the law's
desired angle). A signal has settled at the first time after which |error| stays within its band
until the end of the run: POSITION_BAND_M for x, y, z and ATTITUDE_BAND_RAD for the angles. A
signal that entered the band less than SETTLE_HOLD_S before the end has not settled (chatter
dipping into the band at the last samples is not settling).
"""

from __future__ import annotations

import numpy as np

# The "after 10 s" window of every RMSE the project reports (flights, study, PX4's captures):
# the paper's initial errors are metres, closed within about 10 s.
AFTER_S = 10.0
# The settled error: the mean error vector over the formation's last second, so that one sample
# of the estimate's 0.1 m wander does not decide it (final_pos_err_m is that last sample).
FINAL_WINDOW_S = 1.0
POSITION_BAND_M = 0.05
ATTITUDE_BAND_RAD = 0.02
SETTLE_HOLD_S = 1.0
AXES = ("x", "y", "z", "phi", "theta", "psi")


def rmse(err: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Per-UAV RMSE of a (K, 3, N) error over samples (optionally only where ``mask``)."""
    sq = (err**2).sum(axis=1)
    if mask is not None:
        sq = sq[mask]
    return np.sqrt(sq.mean(axis=0)) if sq.shape[0] else np.full(err.shape[2], np.nan)


def settling_times(t: np.ndarray, err: np.ndarray, band: float) -> np.ndarray:
    """(3, N) settling times of a (K, 3, N) error; NaN where the signal ends outside the band."""
    outside = np.abs(err) > band
    k = err.shape[0]
    # index of the last sample outside the band, per signal (-1 when always inside)
    last_out = np.where(outside.any(axis=0), k - 1 - np.argmax(outside[::-1], axis=0), -1)
    settled = np.where(last_out < 0, t[0], t[np.minimum(last_out + 1, k - 1)])
    return np.where(settled > t[-1] - SETTLE_HOLD_S, np.nan, settled)


def axis_statistics(err: np.ndarray) -> dict[str, np.ndarray]:
    """Table 8's metrics per axis over all samples and UAVs of a (K, 3, N) error: mean, MSE, MAE."""
    flat = err.transpose(1, 0, 2).reshape(3, -1)
    return {
        "mean": flat.mean(axis=1),
        "mse": (flat**2).mean(axis=1),
        "mae": np.abs(flat).mean(axis=1),
    }
