"""The burst form of the receive path (gcs.fleet.Fleet.take_states, gcs.states.StateTable.take)
against the one-by-one form (gcs.vehicle.Vehicle.take): the same states, the same
refusals counted and named, the same jump confirmations, for any burst."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from gcs import inputs
from gcs.fleet import Fleet
from gcs.mavlink import px4
from gcs.mavlink.codec import GCS_SYSTEM_ID
from gcs.mavlink.fastcodec import ATTITUDE, ATTITUDE_QUATERNION, HEARTBEAT, LOCAL_POSITION_NED
from gcs.vehicle import CommandBudget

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


def fleets(budget: int | None = None) -> tuple[Fleet, Fleet]:
    """Two fleets alike, each with its own command budget of ``budget`` a tick if given."""
    return tuple(  # type: ignore[return-value]
        Fleet(
            N,
            [1, 2, 3, 4],
            np.zeros((N, 3)),
            max_position_m=BOUND,
            command_budget=None if budget is None else CommandBudget(budget),
        )
        for _ in range(2)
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
        if k % 5 == 4:  # as a silence of a while would leave it
            for f in (burst_fleet, single_fleet):
                f.vehicle(k % N).lost = f.vehicle((k + 1) % N).stale = True
        news = burst_fleet.heard(np.unique(slots), now)
        news += burst_fleet.take_states(slots, kinds, np.ones_like(kinds), values, now)
        assert {v.slot for v in burst_fleet.vehicles if v.has_news()} <= set(news)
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
            assert (a.stale, a.lost) == (b.stale, b.lost)
            # Within one burst the burst form tells "fresh again" after its refusals.
            notes = [[str(n) for n in v.drain()[1]] for v in (a, b)]
            assert sorted(notes[0]) == sorted(notes[1])
            again = [[n for n in vn if not n.endswith("fresh again")] for vn in notes]
            assert again[0] == again[1]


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


# What happens to a fleet between two polls: time passes (s), a vehicle is heard (anything, or
# a heartbeat, which connects it and queues its requests), its state comes in, a command to it
# is answered, one of its parameters is read.
PX4_HEARTBEAT = [0.0, 0.0, 2.0, px4.MAV_AUTOPILOT_PX4, 0.0, 3.0, 3.0, math.nan]  # fastcodec's
STILL = np.array([[0.0] * 8])  # a state at the origin, still and level
GCS = mavlink.MAVLink(None, GCS_SYSTEM_ID, 190)  # packs what a vehicle is sent, to compare
EVENTS = st.lists(
    st.one_of(
        st.tuples(st.just("time"), st.sampled_from([0.02, 0.3, 0.6, 1.1, 3.5])),
        st.tuples(
            st.sampled_from(["heard", "heartbeat", "state", "ack", "param"]), st.integers(0, N - 1)
        ),
    ),
    min_size=1,
    max_size=60,
)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(events=EVENTS)
def test_the_fleets_poll_does_what_each_vehicles_poll_does(
    events: list[tuple[str, float]],
) -> None:
    """Fleet.poll (the vehicles it finds due on the state table) against Vehicle.poll of every
    vehicle: the same lost and stale vehicles, notices, retries and requests, after any story
    of silences, heartbeats, states, ACKs and parameters, with a command budget shared in slot
    order. Fails with any check of Fleet.poll left out (the silent, the aging, the busy), and
    with the vehicles polled in reverse slot order."""
    fleet, each = fleets(budget=3)  # shared, in slot order: a vehicle polled late gets less
    sent: dict[tuple[int, int], list[Any]] = {}  # (fleet, slot) -> what it was sent, unanswered
    now = 0.0
    for what, arg in events:
        if what == "time":
            now += arg
            for f in (fleet, each):
                assert f.command_budget is not None
                f.command_budget.refill()  # as each tick starts (gcs.sequence)
            fleet.poll(now)
            for vehicle in each.vehicles:
                vehicle.poll(now)
        for f, which in ((fleet, 0), (each, 1)):
            if what == "time":
                continue
            slot = int(arg)
            vehicle, unanswered = f.vehicle(slot), sent.setdefault((which, slot), [])
            if what in ("heard", "heartbeat", "state"):
                f.heard(np.array([slot]), now)
            if what == "heartbeat":
                vehicle.take(HEARTBEAT, 1, PX4_HEARTBEAT, now)
            elif what == "state":
                for kind in (LOCAL_POSITION_NED, ATTITUDE):
                    f.take_states(np.array([slot]), np.array([kind]), np.ones(1), STILL, now)
            elif what == "ack":  # every command it was sent, answered
                for sent_msg in [m for m in unanswered if m.get_type() == "COMMAND_LONG"]:
                    unanswered.remove(sent_msg)
                    ack = mavlink.MAVLink_command_ack_message(sent_msg.command, 0)
                    ack.target_system = GCS_SYSTEM_ID
                    vehicle.handle(ack, now)
            elif what == "param":  # every parameter it was asked for, read
                for sent_msg in [m for m in unanswered if m.get_type() == "PARAM_REQUEST_READ"]:
                    unanswered.remove(sent_msg)
                    name = sent_msg.param_id
                    default = px4.PARAM_DEFAULTS[name][1]
                    value = mavlink.MAVLink_param_value_message(name.encode(), default, 9, 1, 0)
                    vehicle.handle(value, now)
        for a, b in zip(fleet.vehicles, each.vehicles, strict=True):
            assert (a.lost, a.stale, a.lost_events, a.stale_events, a.last_heard) == (
                b.lost,
                b.stale,
                b.lost_events,
                b.stale_events,
                b.last_heard,
            )
            (to_a, notes_a), (to_b, notes_b) = a.drain(), b.drain()
            assert [m.pack(GCS) for m in to_a] == [m.pack(GCS) for m in to_b]
            assert [str(n) for n in notes_a] == [str(n) for n in notes_b]
            sent[(0, a.slot)] = sent.get((0, a.slot), []) + to_a
            sent[(1, b.slot)] = sent.get((1, b.slot), []) + to_b
