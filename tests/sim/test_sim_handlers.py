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

from gcs.mavlink.codec import PeerCodec
from sim.emulator.autopilot import Autopilot, Kinematics
from sim.emulator.links import Links, _Endpoint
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
