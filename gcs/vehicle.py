"""One vehicle as the ground station sees it: a sans-I/O state machine.

Decoded pymavlink messages, the compiled decoder's hot rows and the time go in
(:meth:`Vehicle.handle`, :meth:`Vehicle.take`, :meth:`Vehicle.poll`);
messages to send and notices for the operator come out (:meth:`Vehicle.drain`). No sockets, no
clock of its own, so the same object runs under asyncio, in tests and against recorded captures.

What it decodes, as PX4 1.17 means it (FACTS.md):

* HEARTBEAT: ``base_mode`` bit 0x80 = armed, ``custom_mode`` = main << 16 | sub << 24 (decoded by
  :mod:`gcs.mavlink.px4`), ``system_status`` (0 after landing in OFFBOARD: not armable, not an
  error).
* SYS_STATUS: ``onboard_control_sensors_health`` bit 0x10000000 (PREARM_CHECK) = armable.
* EXTENDED_SYS_STATE ``landed_state``; COMMAND_ACK ``result`` per command, with retries of
  unanswered commands; PARAM_VALUE of MPC_THR_HOVER (REAL32, so no bytewise decoding needed, but
  the value goes through :func:`gcs.mavlink.px4.param_from_wire` anyway).
* LOCAL_POSITION_NED and ATTITUDE with staleness tracking: a state older than ``stale_after_s``
  takes the vehicle out of the formation graph until fresh data arrives.
* The geodetic origin of the vehicle's local frame: GPS_GLOBAL_ORIGIN (exact), else
  HOME_POSITION (home lat/lon/alt minus the home's local x, y, z), else GLOBAL_POSITION_INT with
  the latest LOCAL_POSITION_NED. Every PX4 instance has its own origin (FACTS.md, last sections).
* OFFBOARD exit: once the GCS commands the vehicle in OFFBOARD, any other mode (pilot takeover,
  PX4's offboard-loss failsafe to POSCTL) releases it: the GCS reports it and never fights it.
  So does a link silent for ``lost_after_s``: PX4 then fails safe on its own.

Nothing is used before it passes :mod:`gcs.inputs`: a value out of bounds (NaN, a latitude of
214 degrees, a position further than the vehicle can fly since the last one) is counted in
:attr:`Vehicle.rejected` by kind, the first of each kind told to the operator, and dropped with its
message. A link silent for ``lost_after_s`` marks the vehicle :attr:`Vehicle.lost` in every
phase, landing included, until it is heard again.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal, TypeAlias

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs import inputs
from gcs.core import frames
from gcs.mavlink import px4
from gcs.mavlink.codec import GCS_SYSTEM_ID
from gcs.states import StateTable

Message: TypeAlias = mavlink.MAVLink_message
Level = Literal["detail", "info", "warning", "error"]  # detail: the event log only (gcs.digest)

HOVER_PARAM = "MPC_THR_HOVER"
# Streams the GCS turns off on its link (SET_MESSAGE_INTERVAL -1, honoured per link by PX4):
# every default stream above 1 Hz that the formation does not read. At 50 Hz for a swarm they
# would be most of the traffic (ATTITUDE_QUATERNION, HIGHRES_IMU, ODOMETRY, ...).
KEPT_STREAMS = {"SYS_STATUS", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT"}
TRIMMED_STREAMS = tuple(
    name
    for name, rate in px4.DEFAULT_STREAM_RATES_HZ.items()
    if rate > 1.0 and name not in KEPT_STREAMS and name not in px4.CONTROL_STREAM_RATES_HZ
)
# GLOBAL_POSITION_INT is only an origin fallback: 1 Hz is plenty.
SLOW_STREAMS_HZ = {"GLOBAL_POSITION_INT": 1.0}
# The minimal stream set (a slow link: gcs.budget): the state, health at 1 Hz, nothing else.
MINIMAL_HEALTH_HZ = {"SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0}
# As a plain int: an int & IntFlag builds a flag object, read for every vehicle every tick.
SAFETY_ARMED = int(px4.BaseMode.SAFETY_ARMED)
Streams = Literal["px4", "minimal"]
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


@dataclass(frozen=True)
class Notice:
    """Something the operator should read, naming the vehicle."""

    sysid: int
    level: Level
    text: str

    def __str__(self) -> str:
        return f"vehicle {self.sysid}: {self.text}"


@dataclass
class CommandBudget:
    """How many COMMAND_LONGs the whole fleet may still send before the next control tick
    refills it (gcs.sequence): 254 vehicles' connection is 6,350 commands, whose encoding and
    ACKs through pymavlink held every tick of that second past its deadline when they all went
    out as each vehicle's heartbeat came in. A command held back waits in its vehicle's queue,
    as for the command window, and its timeout starts when it is sent. A retry takes a place
    too: a fleet that lost its link for a second (every command unanswered) retries as it
    first sent, a budget a tick."""

    per_tick: int
    left: int = 0

    def refill(self) -> None:
        self.left = self.per_tick

    def take(self) -> bool:
        """One command's place, if there is one left."""
        if self.left <= 0:
            return False
        self.left -= 1
        return True


@dataclass
class _Pending:
    msg: Message
    command: int
    label: str
    sent_at: float | None  # None: waiting for a place in the command window
    attempts: int = 1


@dataclass
class Vehicle:
    """State of one PX4 vehicle (system ``sysid``, formation ``slot``) from its messages."""

    sysid: int
    slot: int
    stale_after_s: float = 0.5  # this and lost_after_s: one value for a fleet (Fleet.poll)
    command_timeout_s: float = 1.0
    command_attempts: int = 4
    param_period_s: float = 1.0
    lost_after_s: float = 3.0
    gcs_sysid: int = GCS_SYSTEM_ID
    state_rate_hz: float = px4.CONTROL_STREAM_RATES_HZ["LOCAL_POSITION_NED"]
    streams: Streams = "px4"
    # Commands awaiting their ACK at once (None: any number). A slow link cannot take the 25
    # SET_MESSAGE_INTERVALs of a connection in one burst; MAVLink's command protocol expects one.
    command_window: int | None = None
    # Shared by the fleet: commands sent per tick by every vehicle together (None: any number).
    command_budget: CommandBudget | None = None
    max_position_m: float = inputs.MAX_POSITION_M  # inputs.position_bound of the mission's fence

    # Decoded state (None until first heard).
    heartbeat_at: float | None = None
    custom_mode: int | None = None
    base_mode: int = 0
    system_status: int | None = None
    prearm_ok: bool | None = None
    landed_state: px4.LandedState | None = None
    # Its row of the fleet's state table (gcs.states; a vehicle of its own has a table of one).
    states: StateTable = field(
        default_factory=lambda: StateTable.empty(1), repr=False, compare=False
    )
    row: int = 0
    origin: tuple[float, float, float] | None = None
    origin_source: str | None = None
    params: dict[str, float] = field(default_factory=dict)  # px4.READ_PARAMS as read
    acks: dict[int, px4.AckResult] = field(default_factory=dict)
    statustexts: deque[tuple[float, int, str]] = field(
        default_factory=lambda: deque(maxlen=inputs.STATUSTEXTS_KEPT)
    )
    rejected: Counter[str] = field(default_factory=Counter)  # values refused, by kind

    # What the GCS decided about it (commanded: a property, in the state table).
    released: bool = False
    lost_events: int = 0
    stale_events: int = 0

    _pending: deque[_Pending] = field(default_factory=deque)
    _outbox: list[Message] = field(default_factory=list)
    _notices: list[Notice] = field(default_factory=list)
    _param_asked_at: float | None = None
    _issued: set[int] = field(default_factory=set)  # command ids sent: the only ACKs kept
    _connected: bool = False
    # The last HOME_POSITION's fields whose origin was set (or outranked): PX4 repeats its home
    # unchanged, and the geodesy of one took 40 us (0.1 ms a tick at 254 vehicles).
    _home_taken: tuple[float, ...] | None = None
    # A position that jumped: where it jumped to, when, and how many samples since agree with it.
    _jump: tuple[tuple[float, float, float], float, int] | None = None

    # ------------------------------------------------------------------ the state, in its table
    @property
    def position_ned(self) -> np.ndarray:
        return self.states.p[self.row]

    @property
    def velocity_ned(self) -> np.ndarray:
        return self.states.v[self.row]

    @property
    def attitude_ned(self) -> np.ndarray:
        return self.states.eta[self.row]

    @property
    def position_at(self) -> float | None:
        t = float(self.states.p_at[self.row])
        return None if math.isnan(t) else t

    @property
    def attitude_at(self) -> float | None:
        t = float(self.states.eta_at[self.row])
        return None if math.isnan(t) else t

    @property
    def last_heard(self) -> float | None:
        """GCS time anything last came from it, None before."""
        t = float(self.states.heard_at[self.row])
        return None if math.isnan(t) else t

    @property
    def lost(self) -> bool:
        """Silent for lost_after_s (any phase); cleared when heard again."""
        return bool(self.states.lost[self.row])

    @lost.setter
    def lost(self, value: bool) -> None:
        self.states.lost[self.row] = value

    @property
    def stale(self) -> bool:
        return bool(self.states.stale[self.row])

    @stale.setter
    def stale(self, value: bool) -> None:
        self.states.stale[self.row] = value

    @property
    def commanded(self) -> bool:
        """Under the GCS's setpoints (the sequence decides; a takeover or a lost link ends it)."""
        return bool(self.states.commanded[self.row])

    @commanded.setter
    def commanded(self, value: bool) -> None:
        self.states.commanded[self.row] = value

    @property
    def params_read(self) -> int:
        """PARAM_VALUEs taken into :attr:`params` (gcs.fleet.Fleet.param_table's cache key)."""
        return int(self.states.params_read[self.row])

    # ------------------------------------------------------------------ derived state
    @property
    def armed(self) -> bool:
        return bool(self.base_mode & SAFETY_ARMED)

    @property
    def mode(self) -> str:
        return "?" if self.custom_mode is None else px4.mode_name(self.custom_mode)

    @property
    def in_offboard(self) -> bool:
        return self.custom_mode is not None and (self.custom_mode & px4.CUSTOM_MODE_MAIN_MASK) == (
            px4.Px4Mode.OFFBOARD & px4.CUSTOM_MODE_MAIN_MASK
        )

    def link_age(self, now: float) -> float:
        return math.inf if self.last_heard is None else now - self.last_heard

    def has_state(self) -> bool:
        return not math.isnan(self.states.p_at[self.row] + self.states.eta_at[self.row])

    def state_age(self, now: float) -> float:
        """Seconds since the older of the last position and attitude (inf before both): the one
        measure of staleness, for the graph (``stale_after_s``) and the blind brake alike."""
        position_at, attitude_at = (
            float(self.states.p_at[self.row]),
            float(self.states.eta_at[self.row]),
        )
        if math.isnan(position_at + attitude_at):
            return math.inf
        return now - min(position_at, attitude_at)

    def ack(self, command: int) -> px4.AckResult | None:
        """The last COMMAND_ACK result for ``command``, None while unanswered."""
        return self.acks.get(command)

    def awaiting(self, command: int) -> bool:
        """Whether any ``command`` issued is still queued or unanswered."""
        return any(p.command == command for p in self._pending)

    def has_news(self) -> bool:
        """Whether :meth:`drain` would give anything (the state table's ``news`` row says it
        for the fleet)."""
        return bool(self._outbox or self._notices)

    def drain(self) -> tuple[list[Message], list[Notice]]:
        """Messages to send to this vehicle and notices produced since the last drain."""
        out, notes = self._outbox, self._notices
        self._outbox, self._notices = [], []
        self.states.news[self.row] = False
        return out, notes

    def _note(self, level: Level, text: str) -> None:
        self._notices.append(Notice(self.sysid, level, text))
        self.states.news[self.row] = True

    def _queue(self, msg: Message) -> None:
        self._outbox.append(msg)
        self.states.news[self.row] = True

    # ------------------------------------------------------------------ input
    def _reject(self, kind: str, detail: str) -> None:
        """Count a value refused by :mod:`gcs.inputs`; the first of each kind is told."""
        self.rejected[kind] += 1
        if self.rejected[kind] == 1:
            self._note("warning", f"ignored {detail} ({kind}; further ones counted)")

    def handle(self, msg: Message, now: float) -> None:
        """Update the state from one message this vehicle sent."""
        self.heard(now)
        handler = _HANDLERS.get(msg.get_type())
        if handler is not None:
            handler(self, msg, now)

    def take(self, msgid: int, compid: int, values: list[float], now: float) -> None:
        """A hot message (gcs.mavlink.fastcodec: a state or a status message) from component
        ``compid`` as the compiled decoder gave it (its fields in the columns the module names),
        taken as :meth:`handle` takes the message: the same field helpers, by :data:`_TAKERS`."""
        self.heard(now)
        taker = _TAKERS.get(msgid)
        if taker is not None:
            taker(self, compid, values, now)

    def heard(self, now: float) -> None:
        """Anything at all came from it (its link is alive)."""
        self.states.heard_at[self.row] = now
        if self.lost:
            self.lost = False
            self._note("info", "link back")

    def _on_heartbeat(self, msg: Message, now: float) -> None:
        autopilot = px4.is_autopilot_heartbeat(msg)
        self._heartbeat(autopilot, msg.base_mode, msg.custom_mode, msg.system_status, now)

    def _take_heartbeat(self, compid: int, values: list[float], now: float) -> None:
        autopilot = px4.is_autopilot(compid, int(values[3]))
        self._heartbeat(autopilot, int(values[4]), int(values[1]), int(values[5]), now)

    def _heartbeat(
        self, autopilot: bool, base_mode: int, custom_mode: int, system_status: int, now: float
    ) -> None:
        if not autopilot:
            return  # a camera, gimbal or another GCS on the same system id: not the autopilot
        old_mode, was_armed = self.custom_mode, self.armed
        self.heartbeat_at = now
        self.base_mode, self.custom_mode = base_mode, custom_mode
        self.system_status = system_status
        if not self._connected:
            self._connected = True
            self._note("info", f"connected: {self.mode}, {'armed' if self.armed else 'disarmed'}")
            self._on_connect(now)
        elif old_mode != self.custom_mode or was_armed != self.armed:
            status = _enum_name(px4.SystemStatus, self.system_status)
            self._note("info", f"{self.mode}, {'armed' if self.armed else 'disarmed'}, {status}")
        if self.commanded and (not self.in_offboard or not self.armed):
            # Never fight a pilot or PX4's failsafe: stop commanding this vehicle for good.
            self.commanded = False
            self.released = True
            why = "disarmed" if not self.armed else f"switched to {self.mode}"
            self._note("error", f"left OFFBOARD ({why}); no longer commanded by the GCS")

    def _on_sys_status(self, msg: Message, now: float) -> None:
        self._sensors_health(msg.onboard_control_sensors_health)

    def _take_sys_status(self, compid: int, values: list[float], now: float) -> None:
        self._sensors_health(int(values[3]))

    def _sensors_health(self, health: int) -> None:
        ok = bool(health & px4.SYS_STATUS_PREARM_CHECK)
        if ok != self.prearm_ok and self.prearm_ok is not None:
            # info either way: failing checks matter only at ARM, whose refusal is a warning
            self._note("info", f"pre-arm checks {'pass' if ok else 'fail'}")
        self.prearm_ok = ok

    def _on_extended_sys_state(self, msg: Message, now: float) -> None:
        self._landed(msg.landed_state)

    def _take_extended_sys_state(self, compid: int, values: list[float], now: float) -> None:
        self._landed(int(values[2]))

    def _landed(self, landed_state: int) -> None:
        try:
            self.landed_state = px4.LandedState(landed_state)
        except ValueError:
            self.landed_state = px4.LandedState.UNDEFINED

    def _on_local_position(self, msg: Message, now: float) -> None:
        position = (float(msg.x), float(msg.y), float(msg.z))
        self._local_state(position, (float(msg.vx), float(msg.vy), float(msg.vz)), now)

    def _take_local_position(self, compid: int, values: list[float], now: float) -> None:
        self._local_state((values[1], values[2], values[3]), (values[4], values[5], values[6]), now)

    def _local_state(
        self, position: tuple[float, float, float], velocity: tuple[float, float, float], now: float
    ) -> None:
        kind = inputs.local_state(position, velocity, self.max_position_m)
        if kind is not None:
            self._reject(kind, f"LOCAL_POSITION_NED {position} {velocity}")
            return
        if self.position_at is not None and not self._reachable(position, now):
            return
        states, row = self.states, self.row
        states.p[row] = position
        states.v[row] = velocity
        states.p_at[row] = now
        self.refresh(now)

    def _reachable(self, position: tuple[float, float, float], now: float) -> bool:
        """Whether ``position`` is where the vehicle can be by now. A jump is refused unless
        the samples after it keep agreeing with it (an estimator reset, not a stray packet)."""
        assert self.position_at is not None
        last = (
            float(self.position_ned[0]),
            float(self.position_ned[1]),
            float(self.position_ned[2]),
        )
        if inputs.reachable(last, position, now - self.position_at) is None:
            self._set_jump(None)
            return True
        if self._jump is not None:
            where, at, count = self._jump
            if inputs.reachable(where, position, now - at) is None:
                if count + 1 >= inputs.JUMP_CONFIRM_SAMPLES:
                    self._set_jump(None)
                    self._note(
                        "warning",
                        f"position estimate moved {math.dist(last, position):.1f} m at once "
                        f"(an estimator reset?); taken after {count + 1} agreeing samples",
                    )
                    return True
                self._set_jump((position, now, count + 1))
                return False
        self._set_jump((position, now, 1))
        self._reject(
            "implausible jump",
            f"LOCAL_POSITION_NED {math.dist(last, position):.1f} m from the last one "
            f"{now - self.position_at:.2f} s earlier",
        )
        return False

    def _set_jump(self, jump: tuple[tuple[float, float, float], float, int] | None) -> None:
        """The jump being confirmed; the state table knows there is one (a burst then leaves
        this vehicle's positions to :meth:`take`, one by one)."""
        self._jump = jump
        self.states.jumping[self.row] = jump is not None

    def _on_attitude(self, msg: Message, now: float) -> None:
        self._attitude((float(msg.roll), float(msg.pitch), float(msg.yaw)), now)

    def _take_attitude(self, compid: int, values: list[float], now: float) -> None:
        self._attitude((values[1], values[2], values[3]), now)

    def _attitude(self, angles: tuple[float, float, float], now: float) -> None:
        kind = inputs.attitude(*angles)
        if kind is not None:
            self._reject(kind, f"ATTITUDE {angles}")
            return
        self.states.eta[self.row] = angles
        self.states.eta_at[self.row] = now
        self.refresh(now)

    def _geodetic(
        self, name: str, lat: int, lon: int, alt: int
    ) -> tuple[float, float, float] | None:
        """A message's degE7 / mm geodetic position, or None (counted) if implausible."""
        point = (lat * 1e-7, lon * 1e-7, alt * 1e-3)
        kind = inputs.geodetic(*point)
        if kind is not None:
            self._reject(kind, f"{name} {point}")
            return None
        return point

    def _on_gps_global_origin(self, msg: Message, now: float) -> None:
        origin = self._geodetic("GPS_GLOBAL_ORIGIN", msg.latitude, msg.longitude, msg.altitude)
        if origin is not None:
            self._set_origin(origin, "GPS_GLOBAL_ORIGIN")

    def _on_home_position(self, msg: Message, now: float) -> None:
        fields = (msg.latitude, msg.longitude, msg.altitude, msg.x, msg.y, msg.z)
        if fields == self._home_taken:
            return  # the same origin, set or outranked already
        home = self._geodetic("HOME_POSITION", msg.latitude, msg.longitude, msg.altitude)
        local = (float(msg.x), float(msg.y), float(msg.z))
        if home is not None and inputs.local_state(local, (0.0,) * 3, self.max_position_m):
            self._reject("home position out of range", f"HOME_POSITION local {local}")
        elif home is not None and self._set_origin(_origin_from(home, local), "HOME_POSITION"):
            self._home_taken = fields

    def _on_global_position(self, msg: Message, now: float) -> None:
        if self.position_at is None or not self.reads_origin_fallback:
            return  # before the geodesy: PX4 streams this at 50 Hz by default
        here = self._geodetic("GLOBAL_POSITION_INT", msg.lat, msg.lon, msg.alt)
        if here is not None:
            self._set_origin(_origin_from(here, tuple(self.position_ned)), "GLOBAL_POSITION_INT")

    def _on_command_ack(self, msg: Message, now: float) -> None:
        if msg.target_system not in (0, self.gcs_sysid) or msg.command not in self._issued:
            return  # an ACK for another GCS on the same link, or for nothing we asked
        try:
            result = px4.AckResult(msg.result)
        except ValueError:
            result = px4.AckResult.FAILED
        if result == px4.AckResult.IN_PROGRESS:
            return
        self.acks[msg.command] = result
        for pending in self._pending:
            if pending.command == msg.command and pending.sent_at is not None:
                self._pending.remove(pending)
                if result != px4.AckResult.ACCEPTED:
                    self._note("warning", f"{pending.label} refused: {result.name}")
                break
        self._send_window(now)

    def _on_param_value(self, msg: Message, now: float) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
        if name not in px4.READ_PARAMS:
            return
        value = px4.param_from_wire(msg.param_value, msg.param_type)
        kind = inputs.parameter(name, value)
        if kind is None:
            self.params[name] = value
        else:
            self.rejected[kind] += 1
            if name in self.params:
                return  # keep what was read (or defaulted) before
            default = px4.PARAM_DEFAULTS[name][1]
            low, high = px4.READ_PARAMS[name]
            self.params[name] = default
            self._note(
                "warning",
                f"{name} = {value!r} is outside PX4's range {low:g}-{high:g}; "
                f"using the default {default:g}",
            )
        self.states.params_read[self.row] += 1

    @property
    def hover_thrust(self) -> float | None:
        """MPC_THR_HOVER once read (attitude setpoints need it), None before."""
        return self.params.get(HOVER_PARAM)

    def param(self, name: str) -> float:
        """One of px4.READ_PARAMS as this vehicle reported it, PX4's default until then."""
        return self.params.get(name, px4.PARAM_DEFAULTS[name][1])

    def _on_statustext(self, msg: Message, now: float) -> None:
        text = msg.text.rstrip("\x00").rstrip("\t")
        self.statustexts.append((now, msg.severity, text))
        # MAV_SEVERITY 0-3 are emergency/alert/critical/error (PX4's "Failsafe activated" is 2).
        self._note("error" if msg.severity <= 3 else "info", f"says {text!r}")

    # ------------------------------------------------------------------ helpers
    def _set_origin(self, origin: tuple[float, float, float], source: str) -> bool:
        """Take ``origin`` from ``source`` unless a better source set one; False if refused."""
        lat, lon, alt = origin
        origin = (lat, (lon + 180.0) % 360.0 - 180.0, alt)  # a derived origin may cross 180 deg
        kind = inputs.geodetic(*origin)
        if kind is not None:  # a fix and a local position each plausible, their origin not
            self._reject(kind, f"local origin {origin} from {source}")
            return False
        if self._outranked(source):
            return True
        if self.origin_source != source:
            self._note("detail", f"local origin from {source}: {origin[0]:.7f}, {origin[1]:.7f}")
        self.origin, self.origin_source = origin, source
        return True

    @property
    def reads_origin_fallback(self) -> bool:
        """Whether a GLOBAL_POSITION_INT may still set the origin (no better source has)."""
        return not self._outranked("GLOBAL_POSITION_INT")

    def _outranked(self, source: str) -> bool:
        """Whether the origin already comes from a better source than ``source``."""
        have = self.origin_source
        return have is not None and _ORIGIN_RANK.index(source) < _ORIGIN_RANK.index(have)

    def refresh(self, now: float) -> None:
        """A state was taken into its row: fresh again if it had gone stale."""
        if self.stale and self.has_state():
            self.stale = False
            self._note("info", "state fresh again")

    def stream_intervals(self) -> list[tuple[str, int, float]]:
        """(label, message id, SET_MESSAGE_INTERVAL interval in us, -1 for off) of every stream
        the GCS sets: the state at ``state_rate_hz``, and the rest as ``streams`` says."""
        state = dict.fromkeys(px4.CONTROL_STREAM_RATES_HZ, self.state_rate_hz)
        if self.streams == "minimal":
            rates = {name: 0.0 for name in px4.DEFAULT_STREAM_RATES_HZ if name != "HEARTBEAT"}
            rates |= MINIMAL_HEALTH_HZ | state
        else:
            rates = state | SLOW_STREAMS_HZ | {name: 0.0 for name in TRIMMED_STREAMS}
        out = []
        for name, rate in rates.items():
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
            if msg_id is not None:
                label = f"{name} at {rate:g} Hz" if rate > 0 else f"{name} off"
                out.append((label, msg_id, 1e6 / rate if rate > 0 else -1.0))
        return out

    def stream_requests(self) -> list[Message]:
        """The SET_MESSAGE_INTERVALs of :meth:`stream_intervals` as bare messages, untracked: for
        a vehicle heard on a slow link before its heartbeat, whose default streams drown it."""
        return [self._interval(msg_id, interval) for _, msg_id, interval in self.stream_intervals()]

    def stream_restores(self) -> list[Message]:
        """What undoes :meth:`stream_requests` when the GCS leaves, untracked: interval 0, PX4's
        "default rate" (``MavlinkReceiver::set_message_interval``), for every stream it set, so
        the link is left as the autopilot's own configuration has it for the next client."""
        return [self._interval(msg_id, 0.0) for _, msg_id, _ in self.stream_intervals()]

    def _interval(self, msg_id: int, interval_us: float) -> Message:
        return mavlink.MAVLink_command_long_message(
            self.sysid,
            px4.MAV_COMP_ID_AUTOPILOT1,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            msg_id,
            interval_us,
            0,
            0,
            0,
            0,
            0,
        )

    def _on_connect(self, now: float) -> None:
        """What the GCS asks of a newly heard PX4: the control streams (and no others it does
        not read), the origin, and (in :meth:`poll`) the hover thrust."""
        for label, msg_id, interval in self.stream_intervals():
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, now, label, msg_id, interval)
        for name in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, now, f"request {name}", msg_id)

    # ------------------------------------------------------------------ output
    def command(
        self, command: int, now: float, label: str, *params: float, first: bool = False
    ) -> None:
        """Queue COMMAND_LONG ``command`` (params padded with 0; ``first``: before the commands
        waiting for their turn), tracked until its ACK."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self._issued.add(command)
        self.acks.pop(command, None)
        msg = mavlink.MAVLink_command_long_message(
            self.sysid, px4.MAV_COMP_ID_AUTOPILOT1, command, 0, *p
        )
        pending = _Pending(msg, command, label, None)
        if first:
            self._pending.appendleft(pending)
        else:
            self._pending.append(pending)
        self.states.busy[self.row] = True
        self._send_window(now)

    def _send_window(self, now: float) -> None:
        """Send waiting commands while fewer than ``command_window`` await their ACK and the
        fleet's ``command_budget`` has room."""
        in_flight = sum(p.sent_at is not None for p in self._pending)
        for pending in self._pending:
            if self.command_window is not None and in_flight >= self.command_window:
                return
            if pending.sent_at is None:
                if self.command_budget is not None and not self.command_budget.take():
                    return
                pending.sent_at = now
                in_flight += 1
                self._queue(pending.msg)

    def set_mode(self, custom_mode: int, now: float) -> None:
        """DO_SET_MODE(1, main, sub): PX4 accepts OFFBOARD before any setpoint (FACTS.md)."""
        main, sub = px4.decode_custom_mode(custom_mode)
        self.command(
            mavlink.MAV_CMD_DO_SET_MODE,
            now,
            f"set mode {px4.mode_name(custom_mode)}",
            MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            main,
            sub,
        )

    def arm(self, now: float, arm: bool = True) -> None:
        self.command(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, now, "arm" if arm else "disarm", float(arm)
        )

    def land(self, now: float) -> None:
        """NAV_LAND with NaN position: PX4 lands where it is (AUTO.LAND, ACK 0). It goes first,
        and the mode changes and arming queued or awaiting their ACK are dropped: an ARM still
        waiting for the fleet's command budget would have gone before it, and a DO_SET_MODE
        OFFBOARD retried after it would take the vehicle out of AUTO.LAND. The stream rates
        and requests keep their place; one NAV_LAND pending is enough."""
        self.commanded = False  # the mode change that follows is ours, not a takeover
        self._pending = deque(p for p in self._pending if p.command not in _SUPERSEDED_BY_LAND)
        if self.awaiting(mavlink.MAV_CMD_NAV_LAND):
            return
        nan = math.nan
        self.command(mavlink.MAV_CMD_NAV_LAND, now, "land", 0, 0, 0, nan, nan, nan, nan, first=True)

    def send(self, msg: Message) -> None:
        """Queue a message that needs no ACK (setpoints)."""
        self._queue(msg)

    @property
    def _params_unread(self) -> bool:
        """Connected, with some of px4.READ_PARAMS not read yet (it only ever holds those)."""
        return self._connected and len(self.params) < len(px4.READ_PARAMS)

    @property
    def busy(self) -> bool:
        """Whether :meth:`poll` has work besides the link's and the state's age: commands
        awaiting their ACK or a place in the window, or parameters still to read. The state
        table's ``busy`` row says it for the fleet: set by every command queued (a connection
        queues its stream rates and requests, so its parameters to read are polled from then
        on), and to this by every poll."""
        return bool(self._pending) or self._params_unread

    def poll(self, now: float) -> None:
        """Time passes: retry unanswered commands and the hover-thrust read, track staleness
        (a fleet's vehicles all at once: gcs.fleet.Fleet.poll)."""
        for pending in list(self._pending) if self._pending else ():
            if pending.sent_at is None or now - pending.sent_at < self.command_timeout_s:
                continue
            if pending.attempts >= self.command_attempts:
                self._pending.remove(pending)
                self._note(
                    "warning", f"{pending.label}: no COMMAND_ACK after {pending.attempts} tries"
                )
                continue
            if self.command_budget is not None and not self.command_budget.take():
                continue  # overdue still: retried at the first tick whose budget has room
            pending.attempts += 1
            pending.sent_at = now
            # MAVLink's command protocol: a retry repeats the command with confirmation + 1.
            pending.msg.confirmation = pending.attempts - 1
            self._queue(pending.msg)
        if self._pending:
            self._send_window(now)
        if self._params_unread and (
            self._param_asked_at is None or now - self._param_asked_at >= self.param_period_s
        ):
            self._param_asked_at = now
            unread = [name for name in px4.READ_PARAMS if name not in self.params]
            for name in unread:
                self._queue(
                    mavlink.MAVLink_param_request_read_message(
                        self.sysid, px4.MAV_COMP_ID_AUTOPILOT1, name.encode(), -1
                    )
                )
        if self._connected and not self.lost and self.link_age(now) > self.lost_after_s:
            # Nothing heard at all (killed, out of range): PX4 flies its own failsafe; the
            # sequence must neither wait for it nor command it again, in any phase.
            self.lost = True
            self.lost_events += 1
            if self.commanded:
                self.commanded = False
                self.released = True
            self._note("error", f"link lost (nothing heard for {self.lost_after_s:g} s)")
        if not self.stale and self.state_age(now) > self.stale_after_s and self.has_state():
            self.stale = True
            self.stale_events += 1
            self._note("warning", f"state stale (no position/attitude for {self.stale_after_s} s)")
        self.states.busy[self.row] = self.busy


def _origin_from(
    geodetic: tuple[float, float, float], local_ned: tuple[float, ...]
) -> tuple[float, float, float]:
    """Geodetic position of the local origin, given a point's geodetic and local NED position."""
    lat, lon, alt = frames.ned_to_geodetic(-np.asarray(local_ned, dtype=float), geodetic)
    return float(lat), float(lon), float(alt)


def _enum_name(enum: type[IntEnum], value: int | None) -> str:
    if value is None:  # what enum(None) would raise ValueError for, named the same
        return str(value)
    try:
        return enum(value).name
    except ValueError:
        return str(value)


# Sources of a local origin, worst first: PX4's own origin beats one derived from home, which
# beats one derived from a position fix and the local position at the same moment.
_ORIGIN_RANK = ("GLOBAL_POSITION_INT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN")
# What a landing cancels (Vehicle.land): the commands that would take it out of AUTO.LAND.
_SUPERSEDED_BY_LAND = frozenset({mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM})

_HANDLERS = {
    "HEARTBEAT": Vehicle._on_heartbeat,
    "SYS_STATUS": Vehicle._on_sys_status,
    "EXTENDED_SYS_STATE": Vehicle._on_extended_sys_state,
    "LOCAL_POSITION_NED": Vehicle._on_local_position,
    "ATTITUDE": Vehicle._on_attitude,
    "GPS_GLOBAL_ORIGIN": Vehicle._on_gps_global_origin,
    "HOME_POSITION": Vehicle._on_home_position,
    "GLOBAL_POSITION_INT": Vehicle._on_global_position,
    "COMMAND_ACK": Vehicle._on_command_ack,
    "PARAM_VALUE": Vehicle._on_param_value,
    "STATUSTEXT": Vehicle._on_statustext,
}
# The hot messages the station handles, as gcs.mavlink.fastcodec decodes them (Vehicle.take):
# each the twin of its _HANDLERS entry, through the same field helper.
_TAKERS = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: Vehicle._take_heartbeat,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: Vehicle._take_sys_status,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: Vehicle._take_extended_sys_state,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: Vehicle._take_local_position,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: Vehicle._take_attitude,
}
# What the station decodes; a link counts and drops the rest unparsed (gcs.mavlink.link).
HANDLED_IDS = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in _HANDLERS)
# Read only while a vehicle may still take its origin from it (Vehicle.reads_origin_fallback;
# gcs.station narrows its links' wanted set once none may). PX4 streams GLOBAL_POSITION_INT at
# 50 Hz on its onboard link, and a link whose streams another GCS sets (or a PX4 that ignores
# SET_MESSAGE_INTERVAL) keeps it there: at 254 vehicles, four of every five messages that went
# through pymavlink, to be thrown away once the vehicle's home was known.
ORIGIN_FALLBACK_IDS = frozenset({mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT})
