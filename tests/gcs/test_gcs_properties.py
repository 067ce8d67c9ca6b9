"""Property-based tests (issue 10): whatever arrives from the wire, no exception escapes the
codec, the vehicle state machine or the flight sequence, and nothing non-finite or out of range
is ever encoded.

Every message a vehicle is fed is a real pymavlink message, packed by a PX4-side codec and decoded
back, so its fields hold only what the wire can carry (float32 NaN/inf/1e38, full integer
ranges, non-UTF-8 strings). Examples are derandomized so CI runs the same ones every time.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import itertools
import math
from collections.abc import Callable
from typing import Any
from unittest import mock

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from px4_double import Px4Double, outgoing
from pymavlink.dialects.v20 import common as mavlink
from test_gcs_sequence import RATE, tetrahedron

from gcs import fleet as fleet_module
from gcs import inputs, setpoints
from gcs.core.mission import Mission
from gcs.fleet import Fleet
from gcs.mavlink import px4
from gcs.mavlink.codec import PeerCodec, carries_signature
from gcs.sequence import Config, Sequence
from gcs.vehicle import Vehicle

Message = mavlink.MAVLink_message
Draw = Callable[[st.SearchStrategy[Any]], Any]


def properties(examples: int) -> settings:
    return settings(
        max_examples=examples,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# ---------------------------------------------------------------------------- messages
_INT_BOUNDS = {
    f"{sign}int{bits}_t": (0, 2**bits - 1) if sign else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    for sign in ("", "u")
    for bits in (8, 16, 32, 64)
}
F32 = st.floats(width=32)  # NaN, +-inf, +-3.4e38, subnormals: all a float32 field can carry


def _scalar(kind: str) -> st.SearchStrategy[Any]:
    if kind == "float":
        return F32
    if kind == "double":
        return st.floats()
    low, high = _INT_BOUNDS[kind]
    return st.integers(low, high)


def _field(kind: str, length: int) -> st.SearchStrategy[Any]:
    if kind == "char":
        return st.binary(min_size=0 if length else 1, max_size=max(length, 1))
    if length == 0:
        return _scalar(kind)
    if kind == "uint8_t":
        return st.binary(min_size=length, max_size=length).map(list)
    return st.lists(_scalar(kind), min_size=length, max_size=length)


def message_of(cls: type[Message], **fields: st.SearchStrategy[Any]) -> st.SearchStrategy[Message]:
    """Messages of type ``cls`` with every field drawn from what its wire type can hold
    (``fields`` overrides some). Constructor arguments are in ``fieldnames`` order; array lengths
    are listed in wire (``ordered_fieldnames``) order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args = [
        fields.get(name, _field(kind, lengths[name]))
        for name, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True)
    ]
    return st.tuples(*args).map(lambda values: cls(*values))


ALL_TYPES = sorted(mavlink.mavlink_map.values(), key=lambda cls: cls.id)


@st.composite
def packets(draw: Draw) -> bytes:
    """A valid MAVLink 2 (or, for ids < 256, MAVLink 1) packet of any common message."""
    cls = draw(st.sampled_from(ALL_TYPES))
    msg = draw(message_of(cls))
    mav = mavlink.MAVLink(None, draw(st.integers(0, 255)), draw(st.integers(0, 255)))
    mav.seq = draw(st.integers(0, 255))
    return bytes(msg.pack(mav, force_mavlink1=cls.id < 256 and draw(st.booleans())))


MUTATIONS = ("flip", "truncate", "splice", "insert", "double")


@st.composite
def mutated(
    draw: Draw, packet: st.SearchStrategy[bytes], mutations: tuple[str, ...] = MUTATIONS
) -> bytes:
    """A valid packet with one change: bits flipped, cut short, spliced to another, bytes
    inserted, or glued to a copy of itself."""
    data = bytearray(draw(packet))
    how = draw(st.sampled_from(mutations))
    if how == "flip":
        for _ in range(draw(st.integers(1, 3))):
            data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif how == "truncate":
        del data[draw(st.integers(0, len(data) - 1)) :]
    elif how == "splice":
        other = draw(packet)
        data = data[: draw(st.integers(0, len(data)))] + other[draw(st.integers(0, len(other))) :]
    elif how == "insert":
        at = draw(st.integers(0, len(data)))
        data[at:at] = draw(st.binary(min_size=1, max_size=8))
    else:
        data = data + data
    return bytes(data)


def _check_decoded(result: object) -> list[Message]:
    assert isinstance(result, tuple) and len(result) == 2
    messages, reasons = result
    assert isinstance(messages, list) and isinstance(reasons, list)
    assert all(isinstance(m, Message) for m in messages), messages
    assert all(isinstance(r, str) for r in reasons), reasons
    return messages


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    bounds = [0, *sorted(c % (len(data) + 1) for c in cuts), len(data)]
    return [data[a:b] for a, b in itertools.pairwise(bounds)]


# ---------------------------------------------------------------------------- 1. the codec
@properties(300)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_codec_takes_arbitrary_datagrams(datagrams: list[bytes]) -> None:
    codec = PeerCodec(255, 190)
    for data in datagrams:
        _check_decoded(codec.decode(data))
        assert codec.pending == 0  # a datagram never leaves bytes behind for the next one


@properties(400)
@given(st.lists(st.one_of(mutated(packets()), packets()), min_size=1, max_size=6))
def test_codec_takes_mutated_packets(datagrams: list[bytes]) -> None:
    codec = PeerCodec(255, 190)
    for data in datagrams:
        _check_decoded(codec.decode(data))
        assert codec.pending == 0


@properties(300)
@given(packets())
def test_a_valid_packet_decodes_to_itself(packet: bytes) -> None:
    messages = _check_decoded(PeerCodec(255, 190).decode(packet))
    assert [bytes(m.get_msgbuf()) for m in messages] == [packet]


@properties(200)
@given(st.lists(packets(), min_size=1, max_size=8), st.lists(st.integers(0, 10**6), max_size=12))
def test_valid_packets_split_anywhere_decode_the_same_in_stream_mode(
    stream: list[bytes], cuts: list[int]
) -> None:
    codec = PeerCodec(255, 190, stream=True)
    got: list[bytes] = []
    for chunk in _chunks(b"".join(stream), cuts):
        messages, reasons = codec.decode(chunk)
        assert reasons == []
        got += [bytes(m.get_msgbuf()) for m in messages]
    assert got == stream and codec.pending == 0


@properties(200)
@given(
    st.lists(st.one_of(packets(), mutated(packets()), st.binary(max_size=64)), max_size=8),
    st.lists(st.integers(0, 10**6), max_size=12),
)
def test_codec_takes_any_stream_split_anywhere(parts: list[bytes], cuts: list[int]) -> None:
    codec = PeerCodec(255, 190, stream=True)
    for chunk in _chunks(b"".join(parts), cuts):
        _check_decoded(codec.decode(chunk))
    assert 0 <= codec.pending <= 280  # at most one packet's worth held back


KEY = hashlib.sha256(b"issue 10").digest()
WRONG_KEY = hashlib.sha256(b"not the key").digest()


def _signed_with(msgbuf: bytes, key: bytes) -> bool:
    """Whether a MAVLink 2 packet's signature is the one ``key`` makes."""
    expected = hashlib.sha256(key + msgbuf[:-6]).digest()[:6]
    return hmac.compare_digest(expected, msgbuf[-6:])


@st.composite
def signed_traffic(draw: Draw) -> tuple[list[bytes], list[bytes]]:
    """(datagrams, the genuine ones among them in the order sent): packets signed with the key
    by the vehicle, in order, among unsigned, MAVLink 1, wrongly signed (some from the vehicle's
    own stream with timestamps far in the future) and damaged genuine packets, and junk."""
    sysid, compid = draw(st.integers(1, 255)), draw(st.integers(0, 255))
    vehicle = PeerCodec(sysid, compid, KEY)
    forger = PeerCodec(sysid, compid, WRONG_KEY)
    forger.mav.signing.timestamp += draw(st.integers(0, 2**40))
    plain = PeerCodec(sysid, compid)
    datagrams: list[bytes] = []
    genuine: list[bytes] = []
    kinds = ["genuine", "unsigned", "v1", "forged", "damaged", "junk"]
    for kind in draw(st.lists(st.sampled_from(kinds), min_size=1, max_size=12)):
        cls = draw(st.sampled_from(ALL_TYPES))
        msg = draw(message_of(cls))
        if kind == "genuine":
            genuine.append(vehicle.encode(msg))
            datagrams.append(genuine[-1])
        elif kind == "unsigned":
            datagrams.append(plain.encode(msg))
        elif kind == "v1" and cls.id < 256:
            datagrams.append(bytes(msg.pack(plain.mav, force_mavlink1=True)))
        elif kind == "forged":
            datagrams.append(forger.encode(msg))
        elif kind == "damaged":
            packet = vehicle.encode(msg)  # never delivered intact: bits flipped or cut short
            damaged = draw(mutated(st.just(packet), ("flip", "truncate")))
            if damaged != packet:  # two flips of the same bit
                datagrams.append(damaged)
        else:
            datagrams.append(draw(st.binary(max_size=64)))
    return datagrams, genuine


@properties(200)
@given(signed_traffic(), st.booleans(), st.lists(st.integers(0, 10**6), max_size=10))
def test_with_a_key_only_genuinely_signed_packets_come_through(
    traffic: tuple[list[bytes], list[bytes]], stream: bool, cuts: list[int]
) -> None:
    datagrams, genuine = traffic
    codec = PeerCodec(255, 190, KEY, stream=stream)
    got: list[bytes] = []
    chunks = _chunks(b"".join(datagrams), cuts) if stream else datagrams
    for chunk in chunks:
        for msg in _check_decoded(codec.decode(chunk)):
            buf = bytes(msg.get_msgbuf())
            assert carries_signature(msg) and _signed_with(buf, KEY), buf.hex()
            got.append(buf)
    assert set(got) <= set(genuine)
    if not stream:
        # One datagram each: every genuine packet, delivered once and in order, is taken, whatever
        # forged ones claimed about the stream's timestamp in between.
        assert got == genuine


# ---------------------------------------------------------------------------- 2. the vehicle
PX4_SIDE = mavlink.MAVLink(None, 1, 1)
GCS_SIDE = mavlink.MAVLink(None, 255, 190)


def over_the_wire(msg: Message, sysid: int = 1, comp: int = 1) -> Message:
    """``msg`` as the GCS decodes it from a vehicle (``sysid``, ``comp``)."""
    PX4_SIDE.srcSystem, PX4_SIDE.srcComponent = sysid, comp
    return PX4_SIDE.decode(bytearray(msg.pack(PX4_SIDE)))


# Values that matter most, mixed into the full float32 range: plausible ones (so states are
# taken and the jump logic runs), the edges of the bounds, and what no vehicle sends.
SPECIAL = st.sampled_from(
    [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e30, 0.0, -0.0, 1e-45, 2.0e5, 2.0e5 + 1]
)
PLAUSIBLE = st.floats(-300.0, 300.0, width=32)
ANGLE = st.floats(-3.5, 3.5, width=32)
HOVER = st.one_of(
    st.sampled_from(
        [math.nan, math.inf, -math.inf, 1e30, -0.5, 0.0, 0.0999, 0.1, 0.5, 0.8, 0.8001]
    ),
    st.floats(-2.0, 2.0, width=32),
    F32,
)
LAT = st.one_of(st.integers(-900_000_000, 900_000_000), _scalar("int32_t"))
LON = st.one_of(st.integers(-1_800_000_000, 1_800_000_000), _scalar("int32_t"))
ALT = st.one_of(st.integers(-1_000_000, 10_000_000), _scalar("int32_t"))


def f32(*extra: st.SearchStrategy[float]) -> st.SearchStrategy[float]:
    return st.one_of(F32, SPECIAL, *extra)


def _vehicle_messages() -> st.SearchStrategy[Message]:
    local = {name: f32(PLAUSIBLE, st.floats(-1.0, 1.0, width=32)) for name in ("x", "y", "z")}
    speed = {name: f32(st.floats(-60.0, 60.0, width=32)) for name in ("vx", "vy", "vz")}
    angles = {name: f32(ANGLE) for name in ("roll", "pitch", "yaw")}
    return st.one_of(
        message_of(mavlink.MAVLink_heartbeat_message),
        message_of(
            mavlink.MAVLink_heartbeat_message,
            autopilot=st.just(12),
            custom_mode=st.sampled_from([int(m) for m in px4.Px4Mode]),
            base_mode=st.sampled_from([0x01, 0x1D, 0x81, 0x91, 0x9D, 0xD1]),
        ),
        message_of(mavlink.MAVLink_sys_status_message),
        message_of(mavlink.MAVLink_extended_sys_state_message),
        message_of(mavlink.MAVLink_local_position_ned_message, **local, **speed),
        message_of(mavlink.MAVLink_attitude_message, **angles),
        message_of(mavlink.MAVLink_gps_global_origin_message, latitude=LAT, longitude=LON),
        message_of(
            mavlink.MAVLink_home_position_message,
            latitude=LAT,
            longitude=LON,
            altitude=ALT,
            **{name: f32(PLAUSIBLE, st.floats(-2.1e5, 2.1e5, width=32)) for name in "xyz"},
        ),
        message_of(mavlink.MAVLink_global_position_int_message, lat=LAT, lon=LON, alt=ALT),
        message_of(
            mavlink.MAVLink_command_ack_message,
            command=st.sampled_from([176, 400, 21, 511, 512]) | _scalar("uint16_t"),
            target_system=st.sampled_from([0, 255]) | _scalar("uint8_t"),
        ),
        message_of(
            mavlink.MAVLink_param_value_message,
            param_id=st.sampled_from([b"MPC_THR_HOVER", b"MPC_THR_HOVER\x00x"])
            | _field("char", 16),
            param_value=HOVER,
            param_type=st.sampled_from([px4.MAV_PARAM_TYPE_REAL32, px4.MAV_PARAM_TYPE_INT32])
            | _scalar("uint8_t"),
        ),
        message_of(mavlink.MAVLink_statustext_message),
    )


@st.composite
def vehicle_steps(draw: Draw) -> list[tuple[str, Any]]:
    """What happens to a vehicle: messages from it (any component, mostly the autopilot's),
    time passing (then :meth:`Vehicle.poll`), and the GCS's own commands."""
    message = st.tuples(
        _vehicle_messages(), st.sampled_from([1, 1, 1, 100]) | _scalar("uint8_t")
    ).map(lambda m: ("message", over_the_wire(m[0], 1, m[1])))
    burst = st.tuples(_vehicle_messages(), st.integers(2, 12)).map(
        lambda m: ("burst", (over_the_wire(m[0]), m[1]))
    )
    time = st.one_of(st.floats(0.0, 0.05), st.floats(0.0, 10.0)).map(lambda dt: ("poll", dt))
    command = st.one_of(
        st.just(("arm", None)),
        st.just(("land", None)),
        _scalar("uint32_t").map(lambda mode: ("set_mode", mode)),
    )
    step = st.one_of(message, message, message, burst, time, time, command)
    return draw(st.lists(step, min_size=1, max_size=60))


def _float_fields(msg: Message) -> list[tuple[str, float]]:
    out: list[tuple[str, float]] = []
    for name, kind in zip(type(msg).fieldnames, type(msg).fieldtypes, strict=True):
        if kind in ("float", "double"):
            value = getattr(msg, name)
            for x in value if isinstance(value, list | tuple) else [value]:
                out.append((name, float(x)))
    return out


# NAV_LAND's yaw and position (params 4-7) are NaN on purpose: PX4's "land here, heading as is"
# (Vehicle.land, FACTS.md). Every other float the GCS encodes must be finite.
NAV_LAND_NAN_PARAMS = frozenset({"param4", "param5", "param6", "param7"})


def check_encodable(msg: Message) -> None:
    """``msg`` packs, decodes back as itself, and carries no non-finite float (but NAV_LAND's)."""
    packet = bytes(msg.pack(GCS_SIDE))
    assert GCS_SIDE.decode(bytearray(packet)).get_type() == msg.get_type()
    nan_ok = (
        NAV_LAND_NAN_PARAMS
        if msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_NAV_LAND
        else frozenset()
    )
    bad = [(n, x) for n, x in _float_fields(msg) if not math.isfinite(x) and n not in nan_ok]
    assert not bad, (msg, bad)


REJECTION_KINDS = {
    "non-finite local position",
    "local position out of range",
    "speed out of range",
    "implausible jump",
    "non-finite attitude",
    "attitude out of range",
    "non-finite geodetic position",
    "geodetic position out of range",
    "home position out of range",
    "hover thrust out of range",
}


def check_vehicle_state(v: Vehicle) -> None:
    position = tuple(v.position_ned.tolist())
    velocity = tuple(v.velocity_ned.tolist())
    attitude = tuple(v.attitude_ned.tolist())
    if v.position_at is None:
        assert all(math.isnan(x) for x in (*position, *velocity))
    else:
        assert inputs.local_state(position, velocity) is None, (position, velocity)
    if v.attitude_at is None:
        assert all(math.isnan(x) for x in attitude)
    else:
        assert inputs.attitude(*attitude) is None, attitude
    if v.hover_thrust is not None:
        low, high = inputs.HOVER_THRUST_RANGE
        assert math.isfinite(v.hover_thrust) and low <= v.hover_thrust <= high, v.hover_thrust
    if v.origin is not None:
        assert all(math.isfinite(x) for x in v.origin), v.origin
        assert inputs.geodetic(*v.origin) is None, v.origin
    assert len(v.statustexts) <= inputs.STATUSTEXTS_KEPT
    assert set(v.rejected) <= REJECTION_KINDS, v.rejected  # counters stay bounded


def run_vehicle(steps: list[tuple[str, Any]]) -> Vehicle:
    v = Vehicle(1, 0)
    now = 0.0
    for what, arg in steps:
        if what == "message":
            v.handle(arg, now)
        elif what == "burst":  # the same message many times at once (a confirmed "jump")
            for _ in range(arg[1]):
                v.handle(arg[0], now)
        elif what == "poll":
            now += arg
            v.poll(now)
        elif what == "arm":
            v.arm(now)
        elif what == "land":
            v.land(now)
        else:
            v.set_mode(arg, now)
        out, notices = v.drain()
        for msg in out:
            check_encodable(msg)
        assert all(isinstance(n.text, str) for n in notices)
        check_vehicle_state(v)
    return v


@properties(400)
@given(vehicle_steps())
def test_the_vehicle_takes_anything_and_keeps_only_plausible_state(
    steps: list[tuple[str, Any]],
) -> None:
    run_vehicle(steps)


# ---------------------------------------------------------------------------- 3. the sequence
@functools.cache
def short_mission() -> Mission:
    return tetrahedron(4.0)


ENU_OFFSET = st.tuples(*[st.floats(-3.0e5, 3.0e5, allow_nan=False)] * 3)
NEAR_OFFSET = st.tuples(*[st.floats(-4.0, 4.0, allow_nan=False)] * 3)
HOSTILE = st.one_of(
    # Rejected by gcs.inputs, or on the edge of its bounds.
    st.tuples(st.just("local"), st.lists(f32(), min_size=6, max_size=6)),
    # Taken: a position within reach, with any speed a multirotor could have.
    st.tuples(
        st.just("near"), NEAR_OFFSET, st.lists(f32(st.floats(-50, 50)), min_size=3, max_size=3)
    ),
    # Taken once as many agreeing samples arrive at once as confirm an estimator reset.
    st.tuples(st.just("jump"), ENU_OFFSET, st.integers(1, 15)),
    st.tuples(st.just("attitude"), st.lists(f32(ANGLE), min_size=3, max_size=3)),
    st.tuples(st.just("hover"), HOVER),
    st.tuples(st.just("origin"), st.tuples(LAT, LON, ALT)),
    st.tuples(st.just("home"), st.tuples(LAT, LON, ALT), st.lists(f32(), min_size=3, max_size=3)),
    st.tuples(st.just("global"), st.tuples(LAT, LON, ALT)),
    st.tuples(st.just("flood"), st.integers(1, 80), st.integers(0, 7)),
    # A pilot, PX4's failsafe or a liar: any mode, armed or not; answers to any command.
    st.tuples(st.just("heartbeat"), _scalar("uint8_t"), _scalar("uint32_t")),
    st.tuples(st.just("ack"), st.sampled_from([176, 400, 21, 511, 512]), st.integers(0, 9)),
)
# (first tick, for how many ticks, slot, what): many early (before the frame is placed), some
# sustained (a spoofer that keeps at it).
HOSTILE_AT = st.lists(
    st.tuples(
        st.integers(0, 150) | st.integers(0, 700),
        st.sampled_from([1, 1, 5]) | st.integers(1, 150),
        st.integers(0, 3),
        HOSTILE,
    ),
    min_size=1,
    max_size=8,
)


RELATIVE = ("near", "jump")  # attacks placed relative to where the vehicle is


def hostile_messages(spec: tuple[Any, ...], double: Px4Double) -> list[Message]:
    kind, *args = spec
    if kind in RELATIVE:
        (east, north, up), rest = args
        where = (double.p + np.array([north, east, -up])).tolist()
        if kind == "near":
            msg = mavlink.MAVLink_local_position_ned_message(0, *where, *rest)
            return [over_the_wire(msg, double.sysid)]
        msg = mavlink.MAVLink_local_position_ned_message(0, *where, *double.v.tolist())
        return [over_the_wire(msg, double.sysid)] * rest
    return fixed_hostile(spec, double.sysid)


def fixed_hostile(spec: tuple[Any, ...], sysid: int) -> list[Message]:
    """The messages of an attack that does not depend on where the vehicle is."""
    kind, *args = spec
    if kind == "local":
        msg: Message = mavlink.MAVLink_local_position_ned_message(0, *args[0])
    elif kind == "attitude":
        msg = mavlink.MAVLink_attitude_message(0, *args[0], 0.0, 0.0, 0.0)
    elif kind == "hover":
        msg = mavlink.MAVLink_param_value_message(b"MPC_THR_HOVER", args[0], 9, 1, 0)
    elif kind == "origin":
        msg = mavlink.MAVLink_gps_global_origin_message(*args[0])
    elif kind == "home":
        msg = mavlink.MAVLink_home_position_message(*args[0], *args[1], [1, 0, 0, 0], 0, 0, 0)
    elif kind == "global":
        lat, lon, alt = args[0]
        msg = mavlink.MAVLink_global_position_int_message(0, lat, lon, alt, 0, 0, 0, 0, 0)
    elif kind == "heartbeat":
        msg = mavlink.MAVLink_heartbeat_message(2, 12, args[0], args[1], 4, 3)
    elif kind == "ack":
        msg = mavlink.MAVLink_command_ack_message(args[0], args[1], 0, 0, 255, 190)
    else:
        count, severity = args
        return [
            over_the_wire(mavlink.MAVLink_statustext_message(severity, b"flood %d" % k), sysid)
            for k in range(count)
        ]
    return [over_the_wire(msg, sysid)]


def check_outgoing(msg: Message) -> None:
    assert setpoints.refusal(msg) is None, msg
    check_encodable(msg)
    if isinstance(msg, mavlink.MAVLink_set_attitude_target_message):
        assert 0.0 <= msg.thrust <= 1.0, msg
        assert abs(math.hypot(*msg.q) - 1.0) <= setpoints.QUATERNION_NORM_TOLERANCE, msg
    elif isinstance(msg, mavlink.MAVLink_set_position_target_local_ned_message):
        # Fields a type_mask ignores are zeros: all of them are held to the bounds.
        assert max(abs(msg.x), abs(msg.y), abs(msg.z)) <= inputs.MAX_POSITION_M, msg
        speed = math.hypot(msg.vx, msg.vy, msg.vz)
        assert speed <= setpoints.MAX_VELOCITY_SETPOINT_MPS, msg
        accel = math.hypot(msg.afx, msg.afy, msg.afz)
        assert accel <= setpoints.MAX_ACCEL_SETPOINT_MPS2, msg
        assert abs(msg.yaw) <= 2 * math.pi, msg


def fly_under_attack(
    command: setpoints.CommandKind, attacks: list[tuple[int, int, int, tuple[Any, ...]]]
) -> Sequence:
    """The Flight of test_gcs_sequence (doubles at their initial (x, y), 50 Hz ticks), with
    ``attacks`` delivered to the vehicles after their double's own messages of each tick, and
    every message the GCS sends checked before its double gets it."""
    mission = short_mission()
    xy = mission.initial_positions
    doubles = [Px4Double(k + 1, east_m=xy[k, 0], north_m=xy[k, 1]) for k in range(mission.n)]
    fleet = Fleet(mission.n, mission.sysids(), mission.initial_positions)
    seq = Sequence.for_mission(mission, fleet, Config(command=command))
    vehicles = fleet.vehicles
    plan = [
        (first, span, slot, spec, [] if spec[0] in RELATIVE else fixed_hostile(spec, slot + 1))
        for first, span, slot, spec in attacks
    ]
    dt, t, tick = 1.0 / RATE, 0.0, 0
    while not seq.finished and t < 30.0:
        for vehicle, double in zip(vehicles, doubles, strict=True):
            for msg in double.step(t, dt):
                vehicle.handle(msg, t)
        for first, span, slot, spec, fixed in plan:
            if first <= tick < first + span:
                for msg in fixed or hostile_messages(spec, doubles[slot]):
                    vehicles[slot].handle(msg, t)
        seq.tick(t)
        sent = outgoing(seq)
        for vehicle, double in zip(vehicles, doubles, strict=True):
            for msg in sent[vehicle.sysid]:
                check_outgoing(msg)
                for reply in double.receive(msg, t):
                    vehicle.handle(reply, t)
        t += dt
        tick += 1
    seq.verdict()
    return seq


@properties(75)
@given(command=st.sampled_from(setpoints.COMMAND_KINDS), attacks=HOSTILE_AT)
# Attacks that do get through: a confirmed jump 140 km away in mid-formation (the fence pulls it
# back: the thrust limits hold), a plausible origin 5000 km away before the frame is placed, and
# a vehicle upside down at the edge of its hover thrust range; and finding 1, MPC_THR_HOVER = NaN
# answered again and again.
@example(command="acceleration", attacks=[(200, 150, 1, ("jump", (1e5, -1e5, 30.0), 12))])
@example(command="velocity", attacks=[(0, 100, 2, ("origin", (899_000_000, 1_799_000_000, 0)))])
@example(
    command="attitude",
    attacks=[
        (150, 300, 0, ("attitude", [math.pi, -math.pi / 2, math.pi])),
        (0, 700, 0, ("hover", 0.8)),
        (0, 700, 1, ("hover", 0.1)),
        (150, 300, 3, ("near", (3.9, -3.9, 3.9), [49.0, 0.0, -10.0])),
    ],
)
@example(command="attitude", attacks=[(0, 700, 2, ("hover", math.nan))])
def test_a_flight_under_attack_sends_only_sane_setpoints(
    command: setpoints.CommandKind, attacks: list[tuple[int, int, int, tuple[Any, ...]]]
) -> None:
    """Every command kind (drawn, not parametrized: derandomized parametrizations would all get
    the same attacks), each flown about 25 times."""
    fly_under_attack(command, attacks)


# ---------------------------------------------------------------------------- 4. Fleet.admit
ADDRS = st.sampled_from([("127.0.0.1", p) for p in (14580, 14581, 14582, 40000)])
PATHS = st.tuples(
    st.sampled_from(["udp", "tcp"]),
    st.one_of(ADDRS, st.none(), st.tuples(st.just("10.0.0.1"), st.integers(0, 65535))),
)
SYSIDS = st.sampled_from([1, 2, 3, 7]) | st.integers(0, 255)
FLEET_OPS = st.lists(
    st.one_of(
        st.tuples(st.just("admit"), SYSIDS, st.booleans(), PATHS),
        st.tuples(st.just("admit"), SYSIDS, st.booleans(), PATHS),
        st.tuples(st.just("lost"), SYSIDS, st.booleans()),
        st.tuples(st.just("second"), ADDRS),
    ),
    max_size=200,
)
DROP_KINDS = (fleet_module.UNKNOWN_SYSID, fleet_module.SPOOFED, fleet_module.BEFORE_HEARTBEAT)


@properties(300)
@given(FLEET_OPS, st.booleans(), st.integers(1, 8))
def test_admit_pins_paths_and_bounds_its_counters(
    ops: list[tuple[Any, ...]], discovery: bool, max_keys: int
) -> None:
    fleet = Fleet(3, None if discovery else [1, 2, 3], np.zeros((3, 3)))
    with mock.patch.object(fleet_module, "MAX_DROP_KEYS", max_keys):  # reached in few admits
        for op in ops:
            if op[0] == "lost":
                vehicle = fleet.by_sysid.get(op[1])
                if vehicle is not None:
                    vehicle.lost = op[2]
                continue
            if op[0] == "second":
                fleet.second_paths.add(op[1])
                continue
            _, sysid, heartbeat, path = op
            known = fleet.by_sysid.get(sysid)
            lost = known is not None and known.lost
            before = fleet.paths.get(sysid)
            got = fleet.admit(sysid, heartbeat, path)
            after = fleet.paths.get(sysid)
            if before is not None and after != before:
                assert lost and heartbeat and after == path  # only a lost vehicle is re-pinned
            if before is None and after is not None:
                assert heartbeat and after == path  # pinned by its first heartbeat
            if isinstance(got, Vehicle):
                assert got.sysid == sysid and fleet.by_sysid[sysid] is got
                assert after is not None and (after == path or path[1] in fleet.second_paths)
            else:
                assert got in DROP_KINDS
            # At most one "other" key more per kind of drop (fleet.py's docstring).
            assert len(fleet.dropped) <= max_keys + len(DROP_KINDS)
    assert len(fleet.vehicles) <= fleet.n
    assert len({v.slot for v in fleet.vehicles}) == len(fleet.vehicles)


@properties(200)
@given(st.lists(st.tuples(SYSIDS, st.booleans(), PATHS), max_size=200), st.integers(1, 8))
def test_drops_of_one_kind_keep_at_most_one_key_more(
    admits: list[tuple[int, bool, Any]], max_keys: int
) -> None:
    """Drops of one kind (here: from senders the fleet does not know) keep at most
    MAX_DROP_KEYS + 1 keys, whatever the number of addresses."""
    fleet = Fleet(1, [250], np.zeros((1, 3)))
    with mock.patch.object(fleet_module, "MAX_DROP_KEYS", max_keys):
        for sysid, heartbeat, path in admits:
            if sysid == 250:
                continue  # the one vehicle it knows: its drops would be of other kinds
            assert fleet.admit(sysid, heartbeat, path) == fleet_module.UNKNOWN_SYSID
            assert len(fleet.dropped) <= max_keys + 1


class _Uncached(dict):  # type: ignore[type-arg]
    """A station's ``_pinned`` that keeps nothing: every state admitted the slow way."""

    def setdefault(self, key: Any, default: Any = None) -> Any:
        return {}


# A burst's rows: a state, or the HEARTBEAT of an autopilot, of a camera on its system id
# (component 100) or of another GCS (component 1, MAV_AUTOPILOT_INVALID): not an autopilot's.
ROW_KINDS = st.sampled_from(["state", "state", "autopilot", "camera", "gcs"])
HEARTBEAT_SENDER = {"autopilot": (1, 12), "camera": (100, 12), "gcs": (1, 8)}  # compid, autopilot
STATION_OPS = st.lists(
    st.one_of(
        st.tuples(st.just("heartbeat"), SYSIDS, ADDRS),
        st.tuples(st.just("lost"), SYSIDS, st.booleans()),
        st.tuples(
            st.just("burst"), st.lists(st.tuples(SYSIDS, ADDRS, ROW_KINDS), min_size=1, max_size=12)
        ),
    ),
    max_size=60,
)


def _hot_burst(rows: list[tuple[int, Any, str]], t_ms: float) -> Any:
    """The HotStates gcs.mavlink.fastcodec gives for ``rows``: LOCAL_POSITION_NED at x = the
    row's index, HEARTBEATs in custom_mode = the row's index."""
    from gcs.mavlink.fastcodec import HotStates

    k = len(rows)
    ids = np.zeros((k, 4), dtype=np.int64)
    values = np.full((k, 8), math.nan)
    for j, (sysid, _, kind) in enumerate(rows):
        ids[j, 2] = sysid
        if kind == "state":
            ids[j, 1:4:2] = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1
            values[j, :7] = [t_ms + j, j, 0.0, 0.0, 0.0, 0.0, 0.0]
        else:
            compid, autopilot = HEARTBEAT_SENDER[kind]
            ids[j, 1:4:2] = mavlink.MAVLINK_MSG_ID_HEARTBEAT, compid
            values[j, 1:7] = [j, 2, autopilot, 0x1D, 3, 3]
    return HotStates(ids, values)


def _vehicle_mode(vehicle: Any) -> tuple[Any, ...]:
    """What a heartbeat sets (the connection's commands queued on the first one included)."""
    return (
        vehicle.custom_mode,
        vehicle.base_mode,
        vehicle.system_status,
        vehicle.heartbeat_at is None,
        vehicle.lost,
        vehicle._connected,
        [p.label for p in vehicle._pending],
    )


def _pymavlink_heartbeat(sysid: int, kind: str, j: int) -> Any:
    compid, autopilot = HEARTBEAT_SENDER[kind]
    msg = mavlink.MAVLink_heartbeat_message(2, autopilot, 0x1D, j, 3, 3)
    msg.pack(mavlink.MAVLink(None, sysid, compid))  # its header: system and component ids
    return msg


@properties(200)
@given(STATION_OPS)
@example(  # pinned at one port, lost, heard again at another: the first port's states dropped
    [
        ("heartbeat", 1, ("127.0.0.1", 14580)),
        ("burst", [(1, ("127.0.0.1", 14580), "state")]),
        ("lost", 1, True),
        ("heartbeat", 1, ("127.0.0.1", 14581)),
        ("burst", [(1, ("127.0.0.1", 14580), "state"), (1, ("127.0.0.1", 14581), "state")]),
    ]
)
@example(  # a first heartbeat behind its vehicle's states, a camera's and a spoofer's beside it
    [
        (
            "burst",
            [
                (2, ("127.0.0.1", 14580), "state"),
                (2, ("127.0.0.1", 14580), "camera"),
                (2, ("127.0.0.1", 14580), "autopilot"),
                (2, ("127.0.0.1", 14581), "autopilot"),
                (2, ("127.0.0.1", 14580), "state"),
            ],
        ),
        ("lost", 2, True),
        ("burst", [(2, ("127.0.0.1", 14581), "gcs"), (2, ("127.0.0.1", 14581), "autopilot")]),
    ]
)
def test_a_burst_admitted_from_the_pinned_table_is_taken_as_one_by_one(
    ops: list[tuple[Any, ...]],
) -> None:
    """gcs.station keeps (system id, address) -> slot of every vehicle pinned there, so that a
    burst's hot rows are admitted in one lookup, and takes the burst's heartbeats the compiled
    way (Vehicle.take). Whatever heartbeats pin, lose and move the vehicles, it admits, drops
    and counts the same rows, and leaves the same routes, state table and vehicles (mode,
    armed, status, lost, connected, the commands queued), as a station admitting each state
    through Fleet.admit after the burst's heartbeats went through pymavlink one by one
    (Station._on_message), as they did before they were hot (ahead of the burst's states)."""
    from gcs.mavlink.fastcodec import HotStates
    from gcs.mavlink.link import Link
    from gcs.mavlink.urls import parse_url
    from gcs.station import Options, Station

    mission = tetrahedron()
    link = Link(parse_url("udpin://127.0.0.1:14550"), lambda *_: None)
    cached, uncached = (Station(mission, Options(live=False)) for _ in range(2))
    uncached._pinned = _Uncached()
    t_ms = 0.0
    for op in ops:
        for station in (cached, uncached):
            if op[0] == "heartbeat":
                station._admit(link, op[1], True, op[2])
            elif op[0] == "lost" and op[1] in station.fleet.by_sysid:
                station.fleet.by_sysid[op[1]].lost = op[2]
            elif op[0] == "burst" and station is cached:
                station._on_states(link, _hot_burst(op[1], t_ms), [a for _, a, _ in op[1]])
            elif op[0] == "burst":
                states = [row for row in op[1] if row[2] == "state"]
                for j, (sysid, addr, kind) in enumerate(op[1]):
                    if kind != "state":
                        station._on_message(link, _pymavlink_heartbeat(sysid, kind, j), addr)
                if states:
                    hot = _hot_burst(op[1], t_ms)
                    rows = [j for j, row in enumerate(op[1]) if row[2] == "state"]
                    hot = HotStates(hot.ids[rows], hot.values[rows])
                    station._on_states(link, hot, [a for _, a, _ in states])
        t_ms += 20.0
        assert cached.fleet.dropped == uncached.fleet.dropped
        assert cached.routes == uncached.routes and cached.fleet.paths == uncached.fleet.paths
        np.testing.assert_array_equal(cached.fleet.states.p, uncached.fleet.states.p)
        for a, b in zip(cached.fleet.vehicles, uncached.fleet.vehicles, strict=True):
            assert _vehicle_mode(a) == _vehicle_mode(b)
        assert cached.clock.vehicle_s == uncached.clock.vehicle_s or (
            math.isnan(cached.clock.vehicle_s) and math.isnan(uncached.clock.vehicle_s)
        )
