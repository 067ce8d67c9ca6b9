"""The burst form of the receive path (gcs.fleet.Fleet.take_states, gcs.states.StateTable.take)
against the one-by-one form (gcs.vehicle.Vehicle.take): the same states, the same
refusals counted and named, the same jump confirmations, for any burst."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs import inputs
from gcs.fleet import Fleet
from gcs.mavlink.fastcodec import ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED

N = 4
BOUND = 1500.0  # a mission's position bound (inputs.position_bound): refusals at 1e9, not 2e5

# Mostly plausible states, so that most rows are taken and the ones after them are checked
# against them; now and then a jump further than a multirotor flies between two bursts (20 ms),
# and now and then one field on the wrong side of a check: NaN, infinities, beyond the position
# bound, too fast, angles past pi and pitch past pi/2.
SPECIAL_COORDINATES = [math.nan, math.inf, -math.inf, 1e9, BOUND, BOUND + 1.0]
SPECIAL_SPEEDS = [math.nan, 49.0, 60.0, -1e30]
SPECIAL_ANGLES = [math.nan, math.pi + 0.01, -1.6, 1.5707, 4.0]


@st.composite
def row(draw: st.DrawFn) -> tuple[int, int, list[float]]:
    """(slot, message id, values as fastcodec decodes them: time_boot_ms then seven fields)."""
    slot = draw(st.integers(0, N - 1))
    kind = draw(st.sampled_from([LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION]))
    if kind == LOCAL_POSITION_NED:
        spread = 40.0 if draw(st.integers(0, 5)) == 0 else 2.0
        fields = [draw(st.floats(-spread, spread)) for _ in range(3)]
        fields += [draw(st.floats(-10.0, 10.0)) for _ in range(3)]
        special = SPECIAL_COORDINATES if draw(st.booleans()) else SPECIAL_SPEEDS
    else:
        fields = [draw(st.floats(-1.5, 1.5)) for _ in range(3)] + [0.0, 0.0, 0.0]
        special = SPECIAL_ANGLES
    if draw(st.integers(0, 7)) == 0:
        at = draw(st.integers(0, 2)) + (3 if special is SPECIAL_SPEEDS else 0)
        fields[at] = draw(st.sampled_from(special))
    return slot, kind, [0.0, *fields, math.nan]


BURSTS = st.lists(st.lists(row(), min_size=1, max_size=12), min_size=1, max_size=25)


def fleets() -> tuple[Fleet, Fleet]:
    return tuple(  # type: ignore[return-value]
        Fleet(N, [1, 2, 3, 4], np.zeros((N, 3)), max_position_m=BOUND) for _ in range(2)
    )


@settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(bursts=BURSTS)
def test_a_burst_takes_what_one_by_one_takes(
    bursts: list[list[tuple[int, int, list[float]]]],
) -> None:
    burst_fleet, single_fleet = fleets()
    for k, burst in enumerate(bursts):
        now = 0.02 * k
        slots = np.array([s for s, _, _ in burst])
        kinds = np.array([kind for _, kind, _ in burst])
        values = np.array([v for _, _, v in burst])
        for vehicle in burst_fleet.vehicles:
            vehicle.heard(now)
        burst_fleet.take_states(slots, kinds, np.ones_like(kinds), values, now)
        for slot, kind, v in burst:
            vehicle = single_fleet.slots[slot]
            assert vehicle is not None
            vehicle.take(kind, 1, v, now)
        for a, b in zip(burst_fleet.vehicles, single_fleet.vehicles, strict=True):
            np.testing.assert_array_equal(a.position_ned, b.position_ned)
            np.testing.assert_array_equal(a.velocity_ned, b.velocity_ned)
            np.testing.assert_array_equal(a.attitude_ned, b.attitude_ned)
            assert (a.position_at, a.attitude_at) == (b.position_at, b.attitude_at)
            assert a.rejected == b.rejected
            assert a._jump == b._jump
            assert [str(n) for n in a.drain()[1]] == [str(n) for n in b.drain()[1]]


def test_the_burst_screen_refuses_what_the_checks_refuse() -> None:
    """Cases at the bounds: a first position at ``start``, then ``position`` 20 ms later."""
    edge = [0.0, 0.0, -BOUND]
    reach = inputs.MAX_RESET_M + inputs.MAX_SPEED_MPS * 0.02
    still = [0.0, 0.0, 0.0]
    cases = [
        (edge, edge, still, True),
        (edge, [0.0, 0.0, -BOUND - 0.01], still, False),
        (still, still, [inputs.MAX_SPEED_MPS, 0.0, 0.0], True),
        (still, still, [inputs.MAX_SPEED_MPS + 1e-9, 0.0, 0.0], False),
        (still, [reach - 1e-9, 0.0, 0.0], still, True),
        (still, [reach + 1e-6, 0.0, 0.0], still, False),
        (still, [math.nan, 0.0, 0.0], still, False),
    ]
    for start, position, velocity, taken in cases:
        fleet = fleets()[0]
        first = np.array([[0.0, *start, 0.0, 0.0, 0.0, math.nan]])
        one, lpn = np.array([0]), np.array([LOCAL_POSITION_NED])
        fleet.take_states(one, lpn, np.ones(1, dtype=np.int64), first, 0.0)
        values = np.array([[0.0, *position, *velocity, math.nan]])
        fleet.take_states(one, lpn, np.ones(1, dtype=np.int64), values, 0.02)
        vehicle = fleet.slots[0]
        assert vehicle is not None
        assert (vehicle.position_at == 0.02) == taken, (position, velocity)
        assert sum(vehicle.rejected.values()) == (0 if taken else 1), (position, velocity)
