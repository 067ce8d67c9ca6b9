"""Metrics: RMSE, settling time with its hold, Table 8 statistics, by hand."""

import numpy as np
import pytest

from gcs.core import metrics


def test_settling_time_is_the_last_entry_into_the_band():
    t = np.arange(0, 10.001, 0.01)
    err = np.zeros((t.size, 3, 1))
    err[:, 0, 0] = np.exp(-t)  # below 0.05 from t = ln(20) = 2.996 s
    err[:, 1, 0] = np.where(t < 4.0, 1.0, 0.0)
    err[:, 2, 0] = np.where(t < 9.5, 1.0, 0.0)  # inside only for the last 0.5 s: not settled
    s = metrics.settling_times(t, err, 0.05)
    assert s[0, 0] == pytest.approx(np.log(20), abs=0.01)
    assert s[1, 0] == pytest.approx(4.0)
    assert np.isnan(s[2, 0])


def test_rmse_and_axis_statistics():
    err = np.zeros((4, 3, 2))
    err[:, 0, 0] = [1, -1, 1, -1]
    err[:, 2, 1] = [2, 2, 2, 2]
    np.testing.assert_allclose(metrics.rmse(err), [1.0, 2.0])
    stats = metrics.axis_statistics(err)
    np.testing.assert_allclose(stats["mean"], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(stats["mse"], [0.5, 0.0, 2.0])
    np.testing.assert_allclose(stats["mae"], [0.5, 0.0, 1.0])
