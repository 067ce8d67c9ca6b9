"""The vehicle state machine with real pymavlink messages (packed and decoded), no sockets."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs import inputs
from gcs.fleet import Fleet
from gcs.mavlink import px4
from gcs.vehicle import CommandBudget, Vehicle

PX4 = mavlink.MAVLink(None, 1, 1)


def from_px4(
    msg: mavlink.MAVLink_message, sysid: int = 1, comp: int = 1
) -> mavlink.MAVLink_message:
    PX4.srcSystem, PX4.srcComponent = sysid, comp
    return PX4.decode(bytearray(msg.pack(PX4)))


def heartbeat(mode: int, base: int, status: int) -> mavlink.MAVLink_message:
    return from_px4(mavlink.MAVLink_heartbeat_message(2, 12, base, mode, status, 3))


def ack(command: int, result: int, target: int = 255) -> mavlink.MAVLink_message:
    return from_px4(mavlink.MAVLink_command_ack_message(command, result, 0, 0, target, 190))


def lpn(x: float = 0.0) -> mavlink.MAVLink_message:
    return from_px4(mavlink.MAVLink_local_position_ned_message(0, x, 2.0, -3.0, 0.1, 0.2, 0.3))


def attitude() -> mavlink.MAVLink_message:
    return from_px4(mavlink.MAVLink_attitude_message(0, 0.1, 0.2, 0.3, 0, 0, 0))


def test_first_heartbeat_asks_for_streams_origin_and_hover() -> None:
    v = Vehicle(1, 0)
    v.handle(heartbeat(px4.Px4Mode.AUTO_LOITER, 0x1D, 3), 0.0)
    v.poll(0.0)
    out, notices = v.drain()
    cmds = [(m.command, m.param1, m.param2) for m in out if m.get_type() == "COMMAND_LONG"]
    assert (511, 32, 20000.0) in cmds and (511, 30, 20000.0) in cmds  # 50 Hz LPN, ATTITUDE
    assert (512, 242, 0.0) in cmds and (512, 49, 0.0) in cmds  # HOME_POSITION, GPS_GLOBAL_ORIGIN
    assert (511, 31, -1.0) in cmds and (511, 105, -1.0) in cmds  # unread 50 Hz streams off
    assert (511, 33, 1e6) in cmds  # GLOBAL_POSITION_INT down to 1 Hz
    assert not any(c[0] == 511 and c[1] in (0, 1, 245) for c in cmds)  # HEARTBEAT, SYS_STATUS
    reads = [m for m in out if m.get_type() == "PARAM_REQUEST_READ"]
    assert reads[0].param_id == "MPC_THR_HOVER" and reads[0].target_system == 1
    assert "AUTO.LOITER" in notices[0].text and not v.armed


@pytest.mark.parametrize(("flag", "interval_us"), [([], 20000.0), (["--state-rate", "100"], 1e4)])
def test_every_vehicle_is_asked_for_its_states_at_the_state_rate(
    tmp_path: Path, flag: list[str], interval_us: float
) -> None:
    """``gcs fly --state-rate HZ`` reaches every vehicle's SET_MESSAGE_INTERVALs (default 50 Hz,
    the control rate's default), for LOCAL_POSITION_NED and ATTITUDE alike."""
    from gcs.__main__ import _options, build_parser
    from gcs.core.mission import load_mission
    from gcs.station import Station

    path = Path(__file__).resolve().parents[2] / "missions" / "tetrahedron.toml"
    mission = load_mission(path)
    args = build_parser().parse_args(["fly", str(path), "--log", str(tmp_path), *flag])
    station = Station(mission, _options(args, mission, 1.0, False))
    for vehicle in station.fleet.vehicles:
        intervals = {msg_id: us for _, msg_id, us in vehicle.stream_intervals()}
        assert intervals[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == interval_us
        assert intervals[mavlink.MAVLINK_MSG_ID_ATTITUDE] == interval_us


def test_the_fleet_s_command_budget_holds_commands_back_to_the_next_ticks() -> None:
    """Two vehicles sharing a budget of 10 commands a tick: their 30 connection commands go out
    10 a tick, in order, the first vehicle's first; none is retried before it was first sent,
    and each one's ACK timeout starts when it goes."""
    budget = CommandBudget(10)
    a, b = Vehicle(1, 0, command_budget=budget), Vehicle(2, 1, command_budget=budget)
    per_tick: list[tuple[int, int]] = []
    for k in range(5):
        now = 0.02 * k
        budget.refill()
        for v in (a, b):
            if k == 0:
                v.handle(heartbeat(px4.Px4Mode.AUTO_LOITER, 0x1D, 3), now)
            v.poll(now)
        per_tick.append(
            tuple(  # type: ignore[arg-type]
                sum(m.get_type() == "COMMAND_LONG" for m in v.drain()[0]) for v in (a, b)
            )
        )
    assert per_tick == [(10, 0), (5, 5), (0, 10), (0, 0), (0, 0)]
    last = b._pending[-1]
    assert last.attempts == 1 and last.sent_at == pytest.approx(0.04)  # sent at tick 2


def test_retries_take_their_place_in_the_fleet_s_command_budget() -> None:
    """Every command of two vehicles unanswered past its timeout: the retries go out as the
    first sends did, at most the budget's 10 a tick, each retried once, none lost."""
    budget = CommandBudget(10)
    a, b = Vehicle(1, 0, command_budget=budget), Vehicle(2, 1, command_budget=budget)
    for k in range(4):  # the 30 connection commands sent, 10 a tick
        budget.refill()
        for v in (a, b):
            if k == 0:
                v.handle(heartbeat(px4.Px4Mode.AUTO_LOITER, 0x1D, 3), 0.02 * k)
            v.poll(0.02 * k)
            v.drain()
    assert all(p.sent_at is not None for v in (a, b) for p in v._pending)
    retried: list[int] = []
    for k in range(6):
        now = 2.0 + 0.02 * k  # past every command's 1 s timeout, heard nothing
        budget.refill()
        for v in (a, b):
            v.heard(now)
            v.poll(now)
        retried.append(sum(m.get_type() == "COMMAND_LONG" for v in (a, b) for m in v.drain()[0]))
    assert retried == [10, 10, 10, 0, 0, 0]
    assert sorted(p.attempts for v in (a, b) for p in v._pending) == [2] * 30


def test_a_landing_goes_first_and_cancels_mode_changes_and_arming() -> None:
    """A DO_SET_MODE sent and unanswered, an ARM and a stream rate waiting for the fleet's
    budget: NAV_LAND goes out at the next place in the budget, first; the mode change and the
    ARM are never sent or retried after it (a retried OFFBOARD would take the vehicle out of
    AUTO.LAND), the stream rate still goes, a late ACK of the mode change is harmless, and a
    second landing queues no second NAV_LAND."""
    budget = CommandBudget(1)
    v = Vehicle(1, 0, command_budget=budget, command_timeout_s=0.5)
    budget.refill()
    v.set_mode(px4.Px4Mode.OFFBOARD, 0.0)
    v.arm(0.0)  # no room left this tick
    v.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0.0, "rate", 32, 20000)
    assert [m.command for m in v.drain()[0]] == [mavlink.MAV_CMD_DO_SET_MODE]
    v.land(0.01)
    v.land(0.015)  # the refused-setpoint path, then the LAND step
    v.handle(ack(mavlink.MAV_CMD_DO_SET_MODE, 4), 0.018)  # FAILED, for a command given up
    sent: list[int] = []
    for k in range(1, 100):  # 2 s: past every try of every command
        now = 0.02 * k
        budget.refill()
        v.heard(now)
        v.poll(now)
        sent += [m.command for m in v.drain()[0] if m.get_type() == "COMMAND_LONG"]
    land, rate = mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert sent[:2] == [land, rate]
    assert set(sent) == {land, rate} and sent.count(rate) == 4  # unanswered: four tries each
    assert sent.count(land) == 4  # one NAV_LAND, retried
    assert not v.awaiting(mavlink.MAV_CMD_DO_SET_MODE)
    assert not v.awaiting(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)


def test_decodes_state_and_ignores_other_components_heartbeats() -> None:
    v = Vehicle(1, 0)
    v.handle(heartbeat(px4.Px4Mode.OFFBOARD, 0x91, 4), 1.0)
    assert v.mode == "OFFBOARD" and v.armed and v.in_offboard
    camera = from_px4(mavlink.MAVLink_heartbeat_message(30, 8, 0, 0, 4, 3), comp=100)
    v.handle(camera, 1.1)
    assert v.mode == "OFFBOARD" and v.armed
    health = px4.SYS_STATUS_SENSORS_HEALTH
    v.handle(
        from_px4(mavlink.MAVLink_sys_status_message(0, 0, health, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)),
        1.2,
    )
    assert v.prearm_ok is True
    v.handle(from_px4(mavlink.MAVLink_extended_sys_state_message(0, 2)), 1.3)
    assert v.landed_state == px4.LandedState.IN_AIR
    v.handle(lpn(), 1.4)
    v.handle(attitude(), 1.4)
    np.testing.assert_allclose(v.position_ned, [0.0, 2.0, -3.0])
    np.testing.assert_allclose(v.velocity_ned, [0.1, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(v.attitude_ned, [0.1, 0.2, 0.3], rtol=1e-6)


def test_command_retries_with_confirmation_then_gives_up() -> None:
    v = Vehicle(1, 0, command_timeout_s=0.5, command_attempts=3)
    v.arm(0.0)
    first, _ = v.drain()
    assert first[0].command == 400 and first[0].param1 == 1.0 and first[0].confirmation == 0
    v.poll(0.4)
    assert v.drain()[0] == []
    v.poll(0.5)
    again, _ = v.drain()
    assert again[0].command == 400 and again[0].confirmation == 1
    v.poll(1.0)
    assert v.drain()[0][0].confirmation == 2
    v.poll(1.5)
    out, notices = v.drain()
    assert out == [] and "no COMMAND_ACK after 3 tries" in notices[0].text
    assert v.ack(400) is None


def test_the_fleet_polls_the_vehicles_with_work_and_only_those() -> None:
    """Fleet.poll reads who is busy off the state table: a vehicle whose command is unanswered
    is retried, one whose parameters are unread is asked again, through the fleet alone; once
    answered, neither is polled (its row says so after its last poll)."""
    fleet = Fleet(3, [1, 2, 3], np.zeros((3, 3)), command_timeout_s=0.5, param_period_s=1.0)
    heard = fleet.states.heard_at
    commanding, reading, idle = fleet.slots
    assert commanding is not None and reading is not None and idle is not None
    for vehicle in fleet.slots:
        assert vehicle is not None
        vehicle.handle(heartbeat(px4.Px4Mode.AUTO_LOITER, 0x1D, 3), 0.0)
        while asked := [m for m in vehicle.drain()[0] if m.get_type() == "COMMAND_LONG"]:
            for m in asked:  # the connection's stream rates and requests, answered
                vehicle.handle(ack(m.command, 0), 0.0)
    for name in px4.READ_PARAMS:  # all but one vehicle's parameters read
        for vehicle in (commanding, idle):
            vehicle.handle(param(name, px4.PARAM_DEFAULTS[name][1]), 0.0)
    heard[:] = 0.0
    fleet.poll(0.0)  # a first poll: each settles its row
    for vehicle in fleet.slots:
        assert vehicle is not None
        vehicle.drain()
    assert fleet.states.busy.tolist() == [False, True, False]
    commanding.arm(0.0)
    commanding.drain()
    assert fleet.states.busy.tolist() == [True, True, False]
    heard[:] = 1.0
    fleet.poll(1.0)
    retried = [m for m in commanding.drain()[0] if m.get_type() == "COMMAND_LONG"]
    assert [(m.command, m.confirmation) for m in retried] == [(400, 1)]
    asked = [m for m in reading.drain()[0] if m.get_type() == "PARAM_REQUEST_READ"]
    assert {m.param_id for m in asked} == set(px4.READ_PARAMS)
    commanding.handle(ack(400, 0), 1.1)
    for name in px4.READ_PARAMS:
        reading.handle(param(name, px4.PARAM_DEFAULTS[name][1]), 1.1)
    heard[:] = 2.0
    fleet.poll(2.0)
    assert not fleet.states.busy.any()
    polled = []
    for vehicle in fleet.slots:
        assert vehicle is not None
        vehicle.poll = polled.append  # type: ignore[method-assign,assignment]
    fleet.poll(2.1)
    assert polled == []


def test_the_state_table_says_what_each_vehicle_says() -> None:
    """The rows the station reads each tick for the whole fleet (gcs.states): ``commanded`` is
    each vehicle's, ``news`` is its has_news (a queued message or a notice sets it, a drain
    clears it), ``params_read`` counts its PARAM_VALUEs and the fleet's parameter table is
    built again at each."""
    fleet = Fleet(3, [1, 2, 3], np.zeros((3, 3)))
    table = fleet.states
    one, two, three = fleet.slots
    assert one is not None and two is not None and three is not None
    two.commanded = True
    assert table.commanded.tolist() == [False, True, False] and two.commanded
    two.commanded = False
    assert not table.commanded.any()
    assert not table.news.any()
    one.send(lpn())  # a message queued
    three.handle(heartbeat(px4.Px4Mode.AUTO_LOITER, 0x1D, 3), 0.0)  # requests on connection
    assert table.news.tolist() == [True, False, True]
    assert [v.has_news() for v in fleet.slots] == table.news.tolist()
    one.drain()
    three.drain()
    assert not table.news.any()
    two._note("warning", "a notice alone")
    assert table.news.tolist() == [False, True, False]
    two.drain()
    assert not table.news.any()
    hover = fleet.param_table()["MPC_THR_HOVER"].copy()
    three.handle(param("MPC_THR_HOVER", 0.3), 0.0)
    assert table.params_read.tolist() == [0, 0, 1] and three.params_read == 1
    assert fleet.param_table()["MPC_THR_HOVER"].tolist() == [*hover[:2].tolist(), np.float32(0.3)]


def test_acks_resolve_commands_and_foreign_acks_are_ignored() -> None:
    v = Vehicle(1, 0)
    v.arm(0.0)
    v.handle(ack(400, 0, target=245), 0.01)  # for MAVSDK on the same link, not for us
    assert v.ack(400) is None
    v.handle(ack(400, px4.AckResult.TEMPORARILY_REJECTED), 0.02)
    assert v.ack(400) == px4.AckResult.TEMPORARILY_REJECTED
    v.drain()
    v.poll(5.0)
    assert v.drain()[0] == []  # answered: no retry


def test_staleness_counts_events_and_recovers() -> None:
    v = Vehicle(1, 0, stale_after_s=0.5)
    v.handle(lpn(), 0.0)
    v.handle(attitude(), 0.0)
    v.poll(0.4)
    assert not v.stale
    v.poll(0.6)
    assert v.stale and v.stale_events == 1
    v.poll(0.7)
    assert v.stale_events == 1
    v.handle(lpn(), 0.8)
    v.handle(attitude(), 0.8)
    assert not v.stale
    assert v.link_age(1.0) == pytest.approx(0.2)


def test_origin_priority_gps_origin_over_home_over_global_position() -> None:
    v = Vehicle(1, 0)
    v.handle(lpn(x=10.0), 0.0)
    gpi = mavlink.MAVLink_global_position_int_message(0, 473977420, 85455940, 489000, 0, 0, 0, 0, 0)
    v.handle(from_px4(gpi), 0.0)
    assert v.origin_source == "GLOBAL_POSITION_INT"
    # The point 10 m north of the origin is at lat 47.397742: the origin is ~10 m south.
    assert v.origin is not None
    assert (47.397742 - v.origin[0]) * math.radians(1) * 6371000 == pytest.approx(10.0, rel=1e-3)
    home = mavlink.MAVLink_home_position_message(
        473977433, 85455938, 489000, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0
    )
    v.handle(from_px4(home), 0.1)
    assert v.origin_source == "HOME_POSITION"
    assert v.origin == pytest.approx((47.3977433, 8.5455938, 489.0))
    v.handle(from_px4(gpi), 0.2)
    assert v.origin_source == "HOME_POSITION"  # a weaker source never overrides
    origin = mavlink.MAVLink_gps_global_origin_message(473977000, 85455000, 488500)
    v.handle(from_px4(origin), 0.3)
    assert v.origin == pytest.approx((47.3977, 8.5455, 488.5))


def test_a_repeated_home_position_is_taken_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """PX4 repeats HOME_POSITION unchanged: its origin is derived once, a new home is taken,
    and a refused one is refused (and counted) every time it comes."""
    from gcs.core import frames

    derived: list[object] = []
    to_geodetic = frames.ned_to_geodetic

    def counted(ned: object, ref: tuple[float, float, float]) -> object:
        derived.append(ref)
        return to_geodetic(ned, ref)  # type: ignore[arg-type]

    monkeypatch.setattr(frames, "ned_to_geodetic", counted)
    v = Vehicle(1, 0)

    def home(lat: int, x: float = 0.0) -> mavlink.MAVLink_message:
        return from_px4(
            mavlink.MAVLink_home_position_message(
                lat, 85455938, 489000, x, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0
            )
        )

    for k in range(3):
        v.handle(home(473977433), 0.1 * k)
    assert len(derived) == 1 and v.origin == pytest.approx((47.3977433, 8.5455938, 489.0))
    v.handle(home(473977433, x=10.0), 0.4)  # 10 m north of a new origin
    assert len(derived) == 2 and v.origin is not None and v.origin[0] < 47.3977433
    for k in range(2):
        v.handle(home(473977433, x=2e6), 0.5 + 0.1 * k)  # 2,000 km from its origin
    assert v.rejected["home position out of range"] == 2 and len(derived) == 2


def test_leaving_offboard_releases_only_a_commanded_vehicle() -> None:
    v = Vehicle(1, 0)
    v.handle(heartbeat(px4.Px4Mode.OFFBOARD, 0x91, 4), 0.0)
    v.commanded = True
    v.handle(heartbeat(px4.Px4Mode.OFFBOARD, 0x91, 4), 1.0)
    assert v.commanded
    v.drain()
    v.handle(heartbeat(px4.Px4Mode.POSCTL, 0xD1, 5), 2.0)  # PX4's offboard-loss failsafe
    assert v.released and not v.commanded
    notices = v.drain()[1]
    assert any(n.level == "error" and "POSCTL" in n.text for n in notices)
    # Our own NAV_LAND is not a takeover.
    w = Vehicle(2, 1)
    w.handle(heartbeat(px4.Px4Mode.OFFBOARD, 0x91, 4), 0.0)
    w.commanded = True
    w.land(1.0)
    w.handle(heartbeat(px4.Px4Mode.AUTO_LAND, 0x9D, 4), 1.5)
    assert not w.released


def test_silent_commanded_vehicle_is_released_as_lost() -> None:
    v = Vehicle(1, 0, lost_after_s=3.0)
    v.handle(heartbeat(px4.Px4Mode.OFFBOARD, 0x91, 4), 0.0)
    v.commanded = True
    v.poll(2.9)
    assert v.commanded
    v.poll(3.1)
    assert v.released and not v.commanded
    assert any("link lost" in n.text for n in v.drain()[1])


# --- Issue 10: nothing from the wire is used unchecked.


def param(name: str, value: float) -> mavlink.MAVLink_message:
    return from_px4(mavlink.MAVLink_param_value_message(name.encode(), value, 9, 1, 0))


def test_an_implausible_hover_thrust_falls_back_to_the_default_with_one_warning() -> None:
    v = Vehicle(1, 0)
    v.handle(heartbeat(px4.Px4Mode.AUTO_LOITER, 0x1D, 3), 0.0)
    v.drain()
    for value in (math.nan, math.inf, 0.0, 1.5):
        v.handle(param("MPC_THR_HOVER", value), 1.0)
    _, notices = v.drain()
    assert v.hover_thrust == 0.5 and v.rejected["hover thrust out of range"] == 4
    assert [n.level for n in notices] == ["warning"] and "default 0.5" in notices[0].text
    v.handle(param("MPC_THR_HOVER", 0.42), 2.0)
    assert v.hover_thrust == pytest.approx(0.42)  # a plausible later answer is taken


@pytest.mark.parametrize(
    ("msg", "kind"),
    [
        (mavlink.MAVLink_local_position_ned_message(0, math.nan, 0, 0, 0, 0, 0), "non-finite"),
        (mavlink.MAVLink_local_position_ned_message(0, 1e9, 0, 0, 0, 0, 0), "out of range"),
        (mavlink.MAVLink_local_position_ned_message(0, 0, 0, 0, 1e30, 0, 0), "speed"),
        (mavlink.MAVLink_attitude_message(0, 0.0, 2.0, 0.0, 0, 0, 0), "attitude out of range"),
        (mavlink.MAVLink_attitude_message(0, math.inf, 0.0, 0.0, 0, 0, 0), "non-finite"),
    ],
)
def test_implausible_states_are_counted_and_never_used(
    msg: mavlink.MAVLink_message, kind: str
) -> None:
    v = Vehicle(1, 0)
    v.handle(lpn(1.0), 0.0)
    v.handle(attitude(), 0.0)
    v.handle(from_px4(msg), 0.02)
    np.testing.assert_array_equal(v.position_ned, [1.0, 2.0, -3.0])
    np.testing.assert_allclose(v.attitude_ned, [0.1, 0.2, 0.3], rtol=1e-6)
    assert v.position_at == 0.0 and v.attitude_at == 0.0
    assert sum(v.rejected.values()) == 1 and kind in next(iter(v.rejected))


def test_a_position_jump_is_refused_unless_it_persists() -> None:
    """One packet 90 m away 20 ms later is not the vehicle; ten agreeing ones are an estimator
    reset, taken with a warning."""
    v = Vehicle(1, 0)
    v.handle(lpn(0.0), 0.0)
    v.handle(lpn(90.0), 0.02)
    v.handle(lpn(0.01), 0.04)
    assert v.position_ned[0] == pytest.approx(0.01) and v.rejected["implausible jump"] == 1
    for k in range(10):
        v.handle(lpn(90.0 + 0.01 * k), 0.06 + 0.02 * k)
    assert v.position_ned[0] == pytest.approx(90.09)
    assert any("estimator reset" in n.text for n in v.drain()[1])


def test_impossible_origins_are_refused() -> None:
    """Finding 6: a latitude of 214.7 degrees gave a local origin 5.7e6 m away."""
    v = Vehicle(1, 0)
    bad = mavlink.MAVLink_home_position_message(
        2147000000, 85000000, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
    )
    v.handle(from_px4(bad), 0.0)
    v.handle(
        from_px4(mavlink.MAVLink_gps_global_origin_message(473977420, 1850000000, 488000)), 0.0
    )
    assert v.origin is None and v.rejected["geodetic position out of range"] == 2
    good = mavlink.MAVLink_gps_global_origin_message(473977420, 85455940, 488000)
    v.handle(from_px4(good), 0.0)
    assert v.origin is not None and v.origin[0] == pytest.approx(47.397742)


def test_statustexts_are_bounded() -> None:
    v = Vehicle(1, 0)
    for k in range(1000):
        v.handle(from_px4(mavlink.MAVLink_statustext_message(6, f"line {k}".encode())), 0.0)
    assert len(v.statustexts) == 32 and v.statustexts[-1][2] == "line 999"


def test_link_loss_is_noticed_whether_commanded_or_not() -> None:
    """Finding 4: landing clears ``commanded``, and a dead link then went unnoticed."""
    v = Vehicle(1, 0, lost_after_s=3.0)
    v.handle(heartbeat(px4.Px4Mode.AUTO_LAND, 0x9D, 4), 0.0)
    v.drain()
    v.poll(3.5)
    assert v.lost and not v.released and v.lost_events == 1
    assert any("link lost" in n.text for n in v.drain()[1])
    v.handle(heartbeat(px4.Px4Mode.AUTO_LAND, 0x9D, 4), 4.0)
    assert not v.lost and any(n.text == "link back" for n in v.drain()[1])


def test_positions_beyond_the_missions_fence_are_refused() -> None:
    """A flight bounds local positions by its geofence plus a margin (the station passes
    inputs.position_bound of the mission's fence), not only by the global bound."""
    bound = inputs.position_bound([-200.0, -200.0, -1.0], [200.0, 200.0, 100.0])
    assert bound == 1200.0
    v = Vehicle(1, 0, max_position_m=bound)
    v.handle(from_px4(mavlink.MAVLink_local_position_ned_message(0, 5000, 0, 0, 0, 0, 0)), 0.0)
    assert v.position_at is None and v.rejected["local position out of range"] == 1


def test_acks_for_commands_never_sent_are_not_kept() -> None:
    """Bounded memory: an ACK for any of 65536 command ids is ignored unless we sent it."""
    v = Vehicle(1, 0)
    for command in range(1000):
        v.handle(ack(command, 0), 0.0)
    assert v.acks == {}


def test_every_px4_parameter_the_station_depends_on_is_read_and_checked() -> None:
    """Issue 11: MPC_THR_HOVER, the velocity gains and limits, the tilt limit and the thrust
    margin are asked of each vehicle; an implausible answer falls back to PX4's default."""
    v = Vehicle(1, 0)
    v.handle(heartbeat(px4.Px4Mode.AUTO_LOITER, 0x1D, 3), 0.0)
    v.poll(0.0)
    asked = [m.param_id for m in v.drain()[0] if m.get_type() == "PARAM_REQUEST_READ"]
    assert asked == list(px4.READ_PARAMS)
    v.handle(param("MPC_XY_VEL_MAX", 8.0), 0.5)
    v.handle(param("MPC_TILTMAX_AIR", 1000.0), 0.5)
    assert v.param("MPC_XY_VEL_MAX") == 8.0 and v.param("MPC_TILTMAX_AIR") == 45.0
    assert v.rejected["MPC_TILTMAX_AIR out of range"] == 1
    v.poll(1.5)
    again = [m.param_id for m in v.drain()[0] if m.get_type() == "PARAM_REQUEST_READ"]
    assert "MPC_XY_VEL_MAX" not in again and "MPC_TILTMAX_AIR" not in again
