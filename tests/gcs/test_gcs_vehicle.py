"""The vehicle state machine with real pymavlink messages (packed and decoded), no sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs import px4
from gcs.vehicle import Vehicle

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
