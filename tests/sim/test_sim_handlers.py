"""The emulator's packet handlers: only what fails to decode counts as malformed.

A datagram that pymavlink cannot decode is counted (``stats["malformed"]``) and dropped; a
decoded message that a handler chokes on is a bug of ours, and propagates: it is never counted
as the sender's fault. For that to be safe every handler must take any value the wire can carry,
which the property test below checks, field by field, for every message the emulator handles.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav

from gcs.mavlink import px4
from gcs.mavlink.burst import Burst
from gcs.mavlink.codec import PeerCodec
from gcs.mavlink.px4 import Px4Mode
from sim.emulator.autopilot import Autopilot, Kinematics
from sim.emulator.fleet import EmulatedFleet, FleetOptions
from sim.emulator.links import FAST_BURST, Links, _Endpoint
from sim.emulator.mavface import MavFace
from sim.emulator.params import Params
from sim.emulator.telemetry import Telemetry

ADDR = ("127.0.0.1", 14540)
GCS = PeerCodec(255, 190)


def _packet(msg: mav.MAVLink_message) -> bytes:
    return GCS.encode(msg)


def _heartbeat() -> mav.MAVLink_message:
    return mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)


def test_a_handler_that_raises_is_a_bug_not_a_malformed_packet() -> None:
    def broken(i: int, msg: Any) -> None:
        raise TypeError("a bug of ours")

    links = Links([1], broken)
    endpoint = _Endpoint(links, [0], ADDR)
    with pytest.raises(TypeError, match="a bug of ours"):
        endpoint.received(_packet(_heartbeat()), ADDR)
    assert links.stats["malformed"] == 0

    delivered: list[Any] = []
    links = Links([1], lambda i, msg: delivered.append(msg))
    endpoint = _Endpoint(links, [0], ADDR)
    endpoint.received(b"\xfd\x09 not MAVLink", ADDR)
    endpoint.received(_packet(_heartbeat())[:-1], ADDR)  # truncated
    assert links.stats["malformed"] == 2 and delivered == []
    endpoint.received(_packet(_heartbeat()), ADDR)
    assert links.stats["malformed"] == 2 and [m.get_type() for m in delivered] == ["HEARTBEAT"]


# ------------------------------------------------------------------ every handler, any value
INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
FLOATS = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, 3.4e38, -3.4e38, 1e-45]),
    st.floats(width=32),
)
STREAMED = [mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_HEARTBEAT, 395, 12345]
HANDLED = {name: getattr(mav, f"MAVLink_{name.lower()}_message") for name in MavFace._handlers}


def _field(ftype: str, length: int) -> st.SearchStrategy[Any]:
    if ftype == "char":
        return st.text(max_size=length or 1).map(lambda s: s.encode("utf-8", "replace")[:length])
    one = FLOATS if ftype in ("float", "double") else st.integers(*INT_RANGES[ftype])
    if ftype == "uint8_t" and length:  # a byte array is packed as bytes
        return st.lists(one, min_size=length, max_size=length)
    return st.lists(one, min_size=length, max_size=length) if length else one


def _message(cls: type) -> st.SearchStrategy[mav.MAVLink_message]:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    fields = {}
    for name in cls.fieldnames:
        if name == "target_system":  # addressed to the vehicle (or everyone), else ignored
            fields[name] = st.sampled_from([0, 1])
        elif name == "command":  # the commands the emulator runs, and any other
            known = [
                mav.MAV_CMD_COMPONENT_ARM_DISARM,
                mav.MAV_CMD_DO_SET_MODE,
                mav.MAV_CMD_NAV_TAKEOFF,
                mav.MAV_CMD_NAV_LAND,
                mav.MAV_CMD_REQUEST_MESSAGE,
                mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                mav.MAV_CMD_GET_MESSAGE_INTERVAL,
                mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            ]
            fields[name] = st.one_of(st.sampled_from(known), st.integers(0, 2**16 - 1))
        elif name == "param_id":  # the emulator's parameters, and any other name
            names = st.sampled_from(Params(1).names).map(str.encode)
            fields[name] = st.one_of(names, _field("char", 16))
        elif name == "param1":
            # a message id the emulator streams (REQUEST_MESSAGE, SET/GET_MESSAGE_INTERVAL)
            fields[name] = st.one_of(st.sampled_from([float(i) for i in STREAMED]), FLOATS)
        else:
            fields[name] = _field(types[name], lengths.get(name, 0))
    return st.fixed_dictionaries(fields).map(lambda kw: cls(**kw))


def _vehicle() -> tuple[MavFace, Autopilot, Telemetry]:
    params = Params(1)
    autopilot = Autopilot(1, params)
    face = MavFace(1, 0, autopilot, params, (47.397742, 8.545594, 488.0), time.time())
    zeros = np.zeros((1, 3))
    tel = Telemetry(
        pos=zeros,
        vel=zeros,
        acc=zeros,
        euler=zeros,
        rates=zeros,
        q=np.array([[1.0, 0.0, 0.0, 0.0]]),
        lat=np.array([47.397742]),
        lon=np.array([8.545594]),
        alt=np.array([488.0]),
        ground=np.array([True]),
    )
    return face, autopilot, tel


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example(  # found by this test: a period beyond MESSAGE_INTERVAL's int32 could not be reported
    [
        mav.MAVLink_command_long_message(
            1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 3.4e38, 0, 0, 0, 0, 0
        ),
        mav.MAVLink_command_long_message(
            1, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0
        ),
    ]
)
@example(  # found by this test: a message id beyond MESSAGE_INTERVAL's uint16 could not be said
    [mav.MAVLink_command_long_message(0, 0, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 3.4e38, *[0] * 6)]
)
@given(st.lists(st.one_of(*(_message(cls) for cls in HANDLED.values())), min_size=1, max_size=6))
def test_every_handler_takes_any_value_the_wire_can_carry(
    messages: list[mav.MAVLink_message],
) -> None:
    """Each message is encoded and decoded as the emulator's socket would (what cannot be
    encoded never reaches a handler), then handled at 5 s after boot; the vehicle then runs on,
    streaming, for a second. Nothing raises."""
    face, autopilot, tel = _vehicle()
    receiver = PeerCodec(1, 1)
    kin = Kinematics(np.zeros(3), np.zeros(3), 0.0, True)
    face.poll(0.0, tel)
    for t in np.arange(0.0, 5.0, 0.5):
        autopilot.update(float(t), kin)
    for msg in messages:
        try:
            packet = GCS.encode(msg)
        except Exception:  # a value pymavlink cannot pack: it never arrives either
            continue
        decoded, _ = receiver.decode(packet)
        for m in decoded:
            face.handle(5.0, m)
    for t in np.arange(5.0, 6.0, 0.01):
        autopilot.update(float(t), kin)
        face.poll(float(t), tel)


def test_an_infinite_body_frame_setpoint_turns_without_a_warning() -> None:
    """A BODY_NED velocity of inf (the wire carries any float) turned by the heading: inf
    times the rotation's zeros is NaN, quietly, and the setpoint is not a finite one (the
    property test above drew it and numpy warned five times in a CI run)."""
    import warnings

    from sim.emulator.autopilot import trajectory_setpoints

    inf, nan = math.inf, math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = trajectory_setpoints(
            np.array([px4.MAV_FRAME_BODY_NED]),
            np.array([0b110_000_111]),  # velocity only
            np.full((1, 3), nan),
            np.array([[inf, 0.0, 0.0]]),
            np.full((1, 3), nan),
            np.array([nan]),
            np.array([nan]),
            np.array([0.0]),
        )
    assert not np.isfinite(out.vel).all()


def test_a_crash_is_streamed_with_its_readings_saturated() -> None:
    """A vehicle hitting the ground at speed decelerates beyond the 32 g that
    HIL_STATE_QUATERNION's int16 mG fields hold, and a diverged one may exceed GLOBAL_POSITION_INT's
    327 m/s: the readings saturate as a sensor's do, and the packets still go out (a struct error
    here stopped the emulator)."""
    face, _, still = _vehicle()
    tel = still._replace(
        vel=np.array([[700.0, -700.0, 1e4]]),
        acc=np.array([[0.0, 0.0, 1e4]]),
        alt=np.array([5e4]),  # above the ISA pressure model's 44 km
    )
    receiver = PeerCodec(1, 1)
    (truth,), _ = receiver.decode(face.hil_state(1.0, tel))
    assert (truth.vx, truth.vy, truth.vz, truth.zacc) == (32767, -32768, 32767, 32767)
    assert truth.ind_airspeed == 2**16 - 1
    kinds = set()
    for t in np.arange(0.0, 1.0, 0.01):
        for link in face.poll(float(t), tel):
            for packet in link:
                kinds |= {m.get_type() for m in receiver.decode(packet)[0]}
    assert "GLOBAL_POSITION_INT" in kinds


# ------------------------------------------------------------------ a burst read by numpy
def _burst_fleet(
    fast: bool,
) -> tuple[EmulatedFleet, Links, _Endpoint, list[tuple[int, bytes]], list[int]]:
    """Six vehicles behind one shared socket, in OFFBOARD, each with its own heading, vehicle 3
    under an uplink latency; ``fast``: setpoints read as rows (Links.deliver_setpoints)."""
    n = 6
    positions = np.zeros((n, 3))
    positions[:, 0] = 5.0 * np.arange(n)
    fleet = EmulatedFleet(positions, list(range(1, n + 1)), FleetOptions().idealised(), time.time())
    for i, ap in enumerate(fleet.autopilots):
        fleet.faces[i].stop_streams()
        ap.mode = Px4Mode.OFFBOARD
        ap.update(0.0, Kinematics(np.zeros(3), np.zeros(3), 0.4 * i, True))
    fleet.faults.apply({"sysid": 3, "latency_up": 0.015})
    replies: list[tuple[int, bytes]] = []

    def rows(vehicles: list[int], found: np.ndarray) -> None:
        fast_rows.append(len(vehicles))
        replies.extend(fleet.receive_position_targets(vehicles, found))

    fast_rows: list[int] = []
    links = Links(
        fleet.sysids,
        lambda i, msg: replies.extend(fleet.receive(i, msg)),
        None,
        rows if fast else None,
    )
    return fleet, links, _Endpoint(links, list(range(n)), ADDR), replies, fast_rows


def _setpoint(target: int, acc: tuple[float, float, float], frame: int = 1, mask: int = 0xC3F):
    return mav.MAVLink_set_position_target_local_ned_message(
        1000, target, 1, frame, mask, 0.0, 0.0, 0.0, *acc, *acc, 0.25, 0.0
    )


def test_a_burst_of_setpoints_read_as_rows_acts_as_each_one_decoded() -> None:
    """The emulator's shared socket reads a burst's clean SET_POSITION_TARGET_LOCAL_NED with
    numpy (links._Endpoint.received_batch, fleet.receive_position_targets): every vehicle ends
    with the same setpoint, replies, counters and reply address as when each datagram is decoded
    by pymavlink, whatever else the burst holds, in order (a mode change between two setpoints,
    a refused setpoint, a broadcast, a stranger, a body-frame setpoint, garbage, a datagram of
    two frames, a signed frame, a vehicle under faults)."""
    velocity_only = px4.TYPEMASK_VELOCITY_ONLY
    signed = PeerCodec(255, 190, signing_key=bytes(range(32))).encode(_setpoint(4, (9.0, 9.0, 9.0)))
    posctl = mav.MAVLink_command_long_message(5, 1, 176, 0, 1, 3, 0, 0, 0, 0, 0)  # POSCTL
    burst = [
        (_packet(_setpoint(1, (0.1, 0.2, -0.3))), ADDR),
        (_packet(_setpoint(2, (1.0, 0.0, 0.0))), ADDR),
        (_packet(_setpoint(5, (0.5, 0.5, 0.5))), ADDR),
        (_packet(posctl), ADDR),
        (_packet(_setpoint(5, (7.0, 7.0, 7.0))), ADDR),  # not in OFFBOARD any more: not flown
        (_packet(_setpoint(2, (2.0, 0.0, 0.0), mask=0xC3F | px4.TYPEMASK_FORCE_SET)), ADDR),
        (_packet(_setpoint(0, (3.0, 3.0, 3.0))), ADDR),  # every vehicle on the port
        (_packet(_setpoint(77, (4.0, 4.0, 4.0))), ADDR),  # nobody here
        (
            _packet(
                _setpoint(6, (0.0, 0.0, 0.0), frame=px4.MAV_FRAME_BODY_NED, mask=velocity_only)
            ),
            ADDR,
        ),
        (b"\xfd\x09 not MAVLink", ADDR),
        (_packet(_setpoint(4, (5.0, 5.0, 5.0))) + _packet(_heartbeat()), ADDR),
        (signed, ADDR),
        (_packet(_setpoint(3, (6.0, 6.0, 6.0))), ADDR),  # held by the fault
        (_packet(_setpoint(1, (0.7, 0.8, -0.9))), ADDR),
        (_packet(_setpoint(6, (1.0, 2.0, 3.0))), ("127.0.0.1", 14999)),  # a new reply address
    ]
    assert len(burst) >= FAST_BURST
    ran = []
    for fast in (False, True):
        fleet, links, endpoint, replies, fast_rows = _burst_fleet(fast)
        if fast:
            endpoint.received_batch(Burst.of(burst))
        else:
            for data, addr in burst:
                endpoint.received(data, addr)
        outcome = [dict(links.stats), endpoint.remote, list(replies)]
        for _ in range(3):  # the held setpoint comes in
            replies.extend(fleet.tick()[0])
        for ap in fleet.autopilots:
            sp = ap._setpoint  # None once out of OFFBOARD (vehicle 5)
            values = [] if sp is None else [sp.kind, sp.yaw, sp.yaw_rate, sp.thrust]
            if sp is not None:
                values += np.concatenate([sp.pos, sp.vel, sp.acc, sp.q]).round(12).tolist()
            outcome.append((ap.mode, ap._last_setpoint_t, *values))
        outcome.append(list(replies))
        ran.append((outcome, fast_rows))
    (slow, _), (fast, fast_rows) = ran
    assert sum(fast_rows) >= 6  # most setpoints went the numpy way
    assert repr(fast) == repr(slow)  # repr: NaN compares equal to NaN
