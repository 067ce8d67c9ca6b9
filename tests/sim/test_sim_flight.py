"""The emulated autopilot and physics without sockets: the fleet driven tick by tick.

Each test checks one measured PX4 behaviour (FACTS.md): acceleration setpoints as a pure
feed-forward command, hover at MPC_THR_HOVER, tilt / thrust limits, PX4's setpoint rejections,
arming rules, own local frames per vehicle.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from gcs.mavlink import px4
from gcs.mavlink.codec import PeerCodec
from gcs.mavlink.px4 import AckResult, LandedState, Px4Mode
from sim.emulator.fleet import EmulatedFleet, FleetOptions, stream_phase
from sim.emulator.streams import Schedule
from sim.model.disturbances import ErrorModel

NAN3 = np.full(3, np.nan)
ACCEL_ONLY = px4.TYPEMASK_ACCEL_ONLY  # 2111


def _fleet(n: int = 1, ideal: bool = True) -> EmulatedFleet:
    """``ideal``: the exact vehicle of Eq. 4 (``sim serve --ideal``), for the tests of PX4's
    logic; else the default PX4 SIH-like airframe and estimate."""
    positions = np.zeros((n, 3))
    positions[:, 0] = 5.0 * np.arange(n)
    options = FleetOptions().idealised() if ideal else FleetOptions()
    fleet = EmulatedFleet(positions, list(range(1, n + 1)), options, time.time())
    for face in fleet.faces:  # no streams: these tests read the fleet directly, and run faster
        face.stop_streams()
    return fleet


def _run(f: EmulatedFleet, seconds: float, each=None) -> None:
    for _ in range(round(seconds / f.options.control_dt)):
        if each is not None:
            each()
        f.tick()


def _ready_offboard(f: EmulatedFleet, setpoint) -> None:
    """Boot, OFFBOARD with a setpoint stream, armed."""
    ap = f.autopilots[0]
    _run(f, px4.BOOT_UNTIL_READY_S + 0.1)
    assert ap.set_mode(f.t, 6, 0)[0] == AckResult.ACCEPTED
    _run(f, 0.2, setpoint)
    assert ap.arm(f.t, True)[0] == AckResult.ACCEPTED


def _sp(f: EmulatedFleet, mask: int, pos=(0, 0, 0), vel=(0, 0, 0), acc=(0, 0, 0), frame=1):
    return f.autopilots[0].position_target(
        f.t, frame, mask, np.array(pos, float), np.array(vel, float), np.array(acc, float), 0.0, 0.0
    )


def _climb(f: EmulatedFleet, z: float = -3.0) -> None:
    def hold() -> None:
        _sp(f, 3576, pos=(0, 0, z))

    _ready_offboard(f, hold)
    _run(f, 8.0, hold)
    assert f.tel.pos[0][2] == pytest.approx(z, abs=0.2)


def test_acceleration_setpoint_is_pure_feed_forward() -> None:
    f = _fleet()
    _climb(f)
    ap = f.autopilots[0]
    z0 = f.tel.pos[0][2]
    # +1 m/s^2 north for 1 s, vertical acceleration 0: no position / velocity loop fights it.
    _run(f, 1.0, lambda: _sp(f, ACCEL_ONLY, acc=(1.0, 0.0, 0.0)))
    mask, _p, _v, a, _y = ap.position_target_echo()
    assert mask == 63 and a[0] == 1.0  # PX4's echo: type_mask 63, acceleration as sent
    v_after_pulse = f.tel.vel[0][0]
    assert 0.6 < v_after_pulse < 1.1
    _run(f, 3.0, lambda: _sp(f, ACCEL_ONLY))
    # a = 0: it coasts (no drag in Eq. 4), nothing pulls it back to the old position.
    assert f.tel.vel[0][0] == pytest.approx(v_after_pulse, abs=0.15)
    assert f.tel.pos[0][0] > 2.0
    assert abs(f.tel.pos[0][2] - z0) < 0.5


def test_hover_thrust_holds_altitude() -> None:
    f = _fleet()
    _climb(f)
    z0 = f.tel.pos[0][2]
    q = [1.0, 0.0, 0.0, 0.0]
    ap = f.autopilots[0]
    _run(f, 5.0, lambda: ap.attitude_target(f.t, 7, np.array(q), 0.5))
    assert abs(f.tel.pos[0][2] - z0) < 0.3  # thrust 0.5 = MPC_THR_HOVER = weight
    assert abs(f.tel.vel[0][2]) < 0.1
    # ATTITUDE_TARGET echoes the thrust sent, as PX4 does.
    assert f.faces[0]._attitude_target(f.t).thrust == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("acc", "tilt_deg", "thrust"),
    [
        ((30.0, 0.0, 0.0), 45.0, 0.707),
        ((0.0, 0.0, -30.0), 0.0, 1.0),
        ((-30.0, 0.0, -30.0), 17.5, 1.0),
    ],
)
def test_tilt_and_thrust_limits(acc, tilt_deg, thrust) -> None:
    f = _fleet()
    _climb(f, -10.0)
    _run(f, 0.5, lambda: _sp(f, ACCEL_ONLY, acc=acc))
    roll, pitch, _ = f.tel.euler[0]
    tilt = math.degrees(math.acos(math.cos(roll) * math.cos(pitch)))
    assert tilt == pytest.approx(tilt_deg, abs=1.5)
    assert f.faces[0].target_thrust == pytest.approx(thrust, abs=0.02)


def test_px4_rejections_of_position_targets() -> None:
    f = _fleet()
    texts = _sp(f, 3576, frame=7)  # MAV_FRAME_LOCAL_OFFSET_NED
    assert texts[0].text == "SET_POSITION_TARGET_LOCAL_NED coordinate frame 7 unsupported\t"
    assert _sp(f, ACCEL_ONLY | px4.TYPEMASK_FORCE_SET)[0].text == px4.TEXT_OFFBOARD_FORCE
    assert _sp(f, 511)[0].text == px4.TEXT_OFFBOARD_INVALID  # everything ignored
    assert not f.autopilots[0].offboard_signal(f.t)  # none of them counts as a setpoint


def test_body_ned_velocity_is_rotated_by_yaw() -> None:
    f = _fleet()
    ap = f.autopilots[0]
    _run(f, px4.BOOT_UNTIL_READY_S + 0.1)
    ap.set_mode(f.t, 6, 0)
    ap._kin = ap._kin._replace(yaw=math.pi / 2)  # facing east
    _sp(f, px4.TYPEMASK_VELOCITY_ONLY, vel=(1.0, 0.0, 0.0), frame=px4.MAV_FRAME_BODY_NED)
    sp = ap._setpoint
    assert sp is not None and sp.vel == pytest.approx([0.0, 1.0, 0.0], abs=1e-9)


def test_arming_rules() -> None:
    f = _fleet()
    ap = f.autopilots[0]
    result, texts = ap.arm(f.t, True)  # booting
    assert result == AckResult.TEMPORARILY_REJECTED and texts[0].text == px4.TEXT_ARMING_DENIED
    _run(f, px4.BOOT_UNTIL_READY_S + 0.1)
    ap.set_mode(f.t, 6, 0)
    assert ap.heartbeat(f.t) == (0x01, Px4Mode.OFFBOARD, 0)
    assert ap.arm(f.t, True)[0] == AckResult.TEMPORARILY_REJECTED  # OFFBOARD, no setpoints
    _sp(f, 3576, pos=(0, 0, -2))
    assert ap.heartbeat(f.t) == (0x11, Px4Mode.OFFBOARD, 3)
    ap.set_mode(f.t, 4, 3)
    assert ap.arm(f.t, True)[0] == AckResult.ACCEPTED
    assert ap.heartbeat(f.t) == (0x9D, Px4Mode.AUTO_LOITER, 4)
    # Armed on the ground and never taking off: PX4's preflight auto-disarm.
    _run(f, px4.PARAM_DEFAULTS["COM_DISARM_PRFLT"][1] + 0.5)
    assert not ap.armed


def test_takeoff_land_and_auto_disarm() -> None:
    f = _fleet()
    ap = f.autopilots[0]
    _run(f, px4.BOOT_UNTIL_READY_S + 0.1)
    ap.arm(f.t, True)
    assert ap.takeoff(f.t, math.nan)[1][0].text == "Using default takeoff altitude: 2.5 m\t"
    _run(f, 1.5)
    assert ap.landed in (LandedState.TAKEOFF, LandedState.IN_AIR)
    _run(f, 8.0)
    assert ap.mode == Px4Mode.AUTO_LOITER and ap.landed == LandedState.IN_AIR
    assert f.tel.pos[0][2] == pytest.approx(-2.5, abs=0.25)
    assert ap.arm(f.t, False)[0] == AckResult.TEMPORARILY_REJECTED  # not landed
    ap.land(f.t)
    assert ap.landed == LandedState.LANDING
    _run(f, 15.0)
    assert not ap.armed and ap.landed == LandedState.ON_GROUND
    assert ap.mode == Px4Mode.AUTO_LOITER  # the mode before NAV_LAND


def test_each_vehicle_has_its_own_local_frame_and_home() -> None:
    f = _fleet(3)
    _run(f, 0.5)
    assert np.abs(f.tel.pos[:, :2]).max() < 1e-9  # all report x = y = 0 at rest
    homes = [face.home for face in f.faces]
    assert homes[0][:2] == pytest.approx(px4.DEFAULT_HOME[:2])
    # 5 m apart eastwards: longitude steps of 5 m at this latitude.
    m_per_deg = 6371000.0 * math.radians(1.0) * math.cos(math.radians(px4.DEFAULT_HOME[0]))
    assert (homes[1][1] - homes[0][1]) * m_per_deg == pytest.approx(5.0, abs=0.01)
    assert f.tel.lon[2] == pytest.approx(homes[2][1], abs=1e-9)


def test_estimate_and_wind_are_seeded_and_ideal_has_neither() -> None:
    def run(seed: int, ideal: bool, wind: float) -> np.ndarray:
        options = FleetOptions(seed=seed, wind_mps2=wind)
        f = EmulatedFleet(
            np.zeros((2, 3)), [1, 2], options.idealised() if ideal else options, time.time()
        )
        zs = []
        for _ in range(200):
            f.tick()
            zs.append(f.tel.pos[:, 2].copy())
        return np.array(zs)

    assert np.all(run(0, True, 0.0) == 0.0)  # ideal at rest: exactly 0, unlike PX4's EKF
    a, b, c = run(3, False, 0.5), run(3, False, 0.5), run(4, False, 0.5)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # PX4's z at rest is never 0 (FACTS.md: -0.52..+0.44 m across boots): the estimate's
    # wandering error is drawn from its stationary distribution at boot.
    assert np.abs(a).max() > 0.01


def test_real_airframe_drag_and_lag_as_px4() -> None:
    """FACTS.md: after a 1 s +1 m/s^2 pulse PX4 SIH reaches vx 0.59 m/s, then coasts, slowed only
    by drag (0.59 -> 0.07 m/s in 3 s). The airframe alone: a true estimate, so the position hold
    before the pulse leaves the vehicle at rest."""
    f = EmulatedFleet(np.zeros((1, 3)), [1], FleetOptions(errors=ErrorModel.ideal()), time.time())
    _climb(f)
    v0 = f.x[4, 0]  # ENU north
    _run(f, 1.0, lambda: _sp(f, ACCEL_ONLY, acc=(1.0, 0.0, 0.0)))
    v_pulse = f.x[4, 0] - v0
    assert v_pulse == pytest.approx(0.59, abs=0.08)
    _run(f, 3.0, lambda: _sp(f, ACCEL_ONLY))
    assert abs(f.x[4, 0]) < 0.12


def test_real_airframe_hovers_at_its_own_thrust_not_mpc_thr_hover() -> None:
    """SIH hovers at SIH_MASS g / (4 SIH_T_MAX) = 0.49 (measured 0.496 +/- 0.009); PX4's
    MPC_THR_HOVER is 0.5, so a GCS that trusts it climbs slowly: a bias its law must absorb."""
    f = _fleet(ideal=False)
    _climb(f)
    ap = f.autopilots[0]
    q = np.array([1.0, 0.0, 0.0, 0.0])
    z0 = f.x[2, 0]
    _run(f, 5.0, lambda: ap.attitude_target(f.t, 7, q, 0.49))
    assert abs(f.x[2, 0] - z0) < 0.3
    _run(f, 5.0, lambda: ap.attitude_target(f.t, 7, q, 0.5))
    assert f.x[5, 0] > 0.1  # climbing at about (0.5 / 0.49 - 1) g / drag = 0.2 m/s


def test_truth_goes_out_as_hil_state_quaternion_at_25_hz() -> None:
    from pymavlink.dialects.v20 import common as mav

    f = _fleet(2, ideal=False)
    parser = mav.MAVLink(None)
    got: list[tuple[float, int, object]] = []
    for _ in range(100):  # 1 s
        f.tick()
        for i, data in f.truth():
            got.append((f.t, i, parser.parse_char(data)))
    assert sum(1 for _, i, _ in got if i == 0) == pytest.approx(25, abs=1)
    msg = got[-1][2]
    assert msg.get_type() == "HIL_STATE_QUATERNION"
    # The truth sits on the ground at home; the estimate does not (EKF-like error).
    assert msg.alt == round(f.faces[1].home[2] * 1e3)
    assert f.tel.alt[1] != pytest.approx(f.faces[1].home[2], abs=1e-6)


def test_a_stream_turned_on_while_every_stream_is_off_starts_at_once() -> None:
    """A vehicle with every stream off sends nothing; a SET_MESSAGE_INTERVAL starts the stream
    at once, as PX4 does, and only on that vehicle."""
    f = _fleet(2)
    gcs = PeerCodec(255, 190)
    _run(f, 0.5)
    assert f.tick() == [[]]  # every stream off
    lpn = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    on = mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, lpn, 100_000, 0, 0, 0, 0, 0
    )
    (ack,) = [m for _, p in f.receive(0, on) for m in gcs.decode(p)[0]]
    assert (ack.get_type(), ack.result) == ("COMMAND_ACK", AckResult.ACCEPTED)
    sent = [(i, m.get_type()) for _ in range(95) for i, p in f.tick()[0] for m in gcs.decode(p)[0]]
    assert sent == [(0, "LOCAL_POSITION_NED")] * 10  # at 10 Hz from the tick after, 0.95 s


def test_streams_start_spread_over_the_fleet_and_keep_their_phase() -> None:
    """Each vehicle starts its streams 10 ms after the one before (PX4 SITL instances launched
    one after another), modulo a second: four vehicles within 30 ms, as in the four-instance
    SITL capture, and 254 vehicles' 1 Hz messages never all in one 20 ms period of a ground
    station. A new interval for a running stream keeps its last slot (PX4's set_interval); a
    stream turned on goes at once."""
    assert [stream_phase(i, 0.01) for i in range(4)] == pytest.approx([0.0, 0.01, 0.02, 0.03])
    phases = np.array([stream_phase(i, 0.01) for i in range(254)])
    assert phases.min() >= 0.0 and phases.max() < 1.0
    ticks = np.round(phases / 0.01).astype(int)  # the fleet's 10 ms ticks
    assert np.bincount(ticks // 2).max() <= 6  # of 254, in a 20 ms period
    heartbeat, status = mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_SYS_STATUS
    attitude = mav.MAVLINK_MSG_ID_ATTITUDE
    schedule = Schedule(
        {"HEARTBEAT": 1.0, "SYS_STATUS": 1.0}, {heartbeat, status, attitude}, phase_s=0.37
    )
    due: list[tuple[float, int]] = []
    for k in range(300):
        t = round(k * 0.01, 9)
        if k == 150:
            schedule.set(t, status, 0.5)  # from 1 Hz to 2 Hz at 1.5 s: last slot 1.37 s
            schedule.set(t, attitude, 0.25)  # off until now: at once
        due += [(t, msgid) for msgid in schedule.take_due(t)]
    assert [t for t, m in due if m == heartbeat] == [0.37, 1.37, 2.37]
    assert [t for t, m in due if m == status] == [0.37, 1.37, 1.87, 2.37, 2.87]
    assert [t for t, m in due if m == attitude] == [1.5, 1.75, 2.0, 2.25, 2.5, 2.75]
