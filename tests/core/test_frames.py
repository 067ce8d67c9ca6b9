"""Frames: ENU <-> NED, Euler and quaternions, PX4's geodetic projection."""

import numpy as np
import pytest

from gcs.core import frames

RNG = np.random.default_rng(3)


def test_enu_ned_is_an_involution_and_maps_axes():
    v = RNG.normal(size=(10, 3))
    np.testing.assert_allclose(frames.enu_ned(frames.enu_ned(v)), v)
    np.testing.assert_allclose(frames.enu_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])


def test_euler_conversion_matches_the_rotation_matrices():
    e = RNG.uniform([-1, -1, -3], [1, 1, 3], size=(20, 3))
    q_enu = frames.euler_to_quaternion(e)
    ned = frames.euler_enu_ned(e)
    np.testing.assert_allclose(frames.euler_enu_ned(ned), e, atol=1e-12)

    # the body x axis (forward) must point the same way in both conventions
    def fwd(q):
        w, x, y, z = q.T
        return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)

    np.testing.assert_allclose(
        frames.enu_ned(fwd(q_enu)), fwd(frames.euler_to_quaternion(ned)), atol=1e-12
    )


def test_quaternion_round_trip():
    e = RNG.uniform([-1, -1, -3], [1, 1, 3], size=(20, 3))
    np.testing.assert_allclose(
        frames.quaternion_to_euler(frames.euler_to_quaternion(e)), e, atol=1e-12
    )


def test_geodetic_projection_matches_px4_sitl_homes():
    # HOME_POSITION of PX4 SITL instances 0 and 1 (FACTS.md, four_vehicles): 4.90 m east
    ref = (47.3977433, 8.5455938, 488.0)
    ned = frames.geodetic_to_ned(47.3977427, 8.5456589, 489.0, ref)
    assert ned[0] == pytest.approx(-0.067, abs=0.01)
    assert ned[1] == pytest.approx(4.90, abs=0.01)
    assert ned[2] == pytest.approx(-1.0)
    lat, lon, alt = frames.ned_to_geodetic(ned, ref)
    assert (lat, lon, alt) == pytest.approx((47.3977427, 8.5456589, 489.0), abs=1e-9)
