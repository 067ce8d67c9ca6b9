"""One vehicle as the ground station sees it: a sans-I/O state machine.

Decoded pymavlink messages and the time go in (:meth:`Vehicle.handle`, :meth:`Vehicle.poll`);
messages to send and notices for the operator come out (:meth:`Vehicle.drain`). No sockets, no
clock of its own, so the same object runs under asyncio, in tests and against recorded captures.

What it decodes, as PX4 1.17 means it (FACTS.md):

* HEARTBEAT: ``base_mode`` bit 0x80 = armed, ``custom_mode`` = main << 16 | sub << 24 (decoded by
  :mod:`gcs.px4`), ``system_status`` (0 after landing in OFFBOARD: not armable, not an error).
* SYS_STATUS: ``onboard_control_sensors_health`` bit 0x10000000 (PREARM_CHECK) = armable.
* EXTENDED_SYS_STATE ``landed_state``; COMMAND_ACK ``result`` per command, with retries of
  unanswered commands; PARAM_VALUE of MPC_THR_HOVER (REAL32, so no bytewise decoding needed, but
  the value goes through :func:`gcs.px4.param_from_wire` anyway).
* LOCAL_POSITION_NED and ATTITUDE with staleness tracking: a state older than ``stale_after_s``
  takes the vehicle out of the formation graph until fresh data arrives.
* The geodetic origin of the vehicle's local frame: GPS_GLOBAL_ORIGIN (exact), else
  HOME_POSITION (home lat/lon/alt minus the home's local x, y, z), else GLOBAL_POSITION_INT with
  the latest LOCAL_POSITION_NED. Every PX4 instance has its own origin (FACTS.md, last sections).
* OFFBOARD exit: once the GCS commands the vehicle in OFFBOARD, any other mode (pilot takeover,
  PX4's offboard-loss failsafe to POSCTL) releases it: the GCS reports it and never fights it.
  So does a link silent for ``lost_after_s``: PX4 then fails safe on its own.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs import frames, px4
from gcs.codec import GCS_SYSTEM_ID

Message = mavlink.MAVLink_message
Level = Literal["info", "warning", "error"]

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
class _Pending:
    msg: Message
    command: int
    label: str
    sent_at: float
    attempts: int = 1


@dataclass
class Vehicle:
    """State of one PX4 vehicle (system ``sysid``, formation ``slot``) from its messages."""

    sysid: int
    slot: int
    stale_after_s: float = 0.5
    command_timeout_s: float = 1.0
    command_attempts: int = 4
    param_period_s: float = 1.0
    lost_after_s: float = 3.0
    gcs_sysid: int = GCS_SYSTEM_ID

    # Decoded state (None until first heard).
    last_heard: float | None = None
    heartbeat_at: float | None = None
    custom_mode: int | None = None
    base_mode: int = 0
    system_status: int | None = None
    prearm_ok: bool | None = None
    landed_state: px4.LandedState | None = None
    position_ned: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    velocity_ned: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    attitude_ned: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    position_at: float | None = None
    attitude_at: float | None = None
    origin: tuple[float, float, float] | None = None
    origin_source: str | None = None
    hover_thrust: float | None = None
    acks: dict[int, px4.AckResult] = field(default_factory=dict)
    statustexts: list[tuple[float, int, str]] = field(default_factory=list)

    # What the GCS decided about it.
    commanded: bool = False
    released: bool = False
    stale: bool = False
    stale_events: int = 0

    _pending: deque[_Pending] = field(default_factory=deque)
    _outbox: list[Message] = field(default_factory=list)
    _notices: list[Notice] = field(default_factory=list)
    _param_asked_at: float | None = None
    _connected: bool = False

    # ------------------------------------------------------------------ derived state
    @property
    def armed(self) -> bool:
        return bool(self.base_mode & px4.BaseMode.SAFETY_ARMED)

    @property
    def mode(self) -> str:
        return "?" if self.custom_mode is None else px4.mode_name(self.custom_mode)

    @property
    def in_offboard(self) -> bool:
        return self.custom_mode is not None and (self.custom_mode & 0x00FF0000) == (
            px4.Px4Mode.OFFBOARD & 0x00FF0000
        )

    def link_age(self, now: float) -> float:
        return math.inf if self.last_heard is None else now - self.last_heard

    def has_state(self) -> bool:
        return self.position_at is not None and self.attitude_at is not None

    def ack(self, command: int) -> px4.AckResult | None:
        """The last COMMAND_ACK result for ``command``, None while unanswered."""
        return self.acks.get(command)

    def drain(self) -> tuple[list[Message], list[Notice]]:
        """Messages to send to this vehicle and notices produced since the last drain."""
        out, notes = self._outbox, self._notices
        self._outbox, self._notices = [], []
        return out, notes

    def _note(self, level: Level, text: str) -> None:
        self._notices.append(Notice(self.sysid, level, text))

    # ------------------------------------------------------------------ input
    def handle(self, msg: Message, now: float) -> None:
        """Update the state from one message this vehicle sent."""
        self.last_heard = now
        handler = _HANDLERS.get(msg.get_type())
        if handler is not None:
            handler(self, msg, now)

    def _on_heartbeat(self, msg: Message, now: float) -> None:
        if (
            msg.get_srcComponent() != px4.MAV_COMP_ID_AUTOPILOT1
            or msg.autopilot == px4.MAV_AUTOPILOT_INVALID
        ):
            return  # a camera, gimbal or another GCS on the same system id: not the autopilot
        old_mode, was_armed = self.custom_mode, self.armed
        self.heartbeat_at = now
        self.base_mode, self.custom_mode = msg.base_mode, msg.custom_mode
        self.system_status = msg.system_status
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
        ok = bool(msg.onboard_control_sensors_health & px4.SYS_STATUS_PREARM_CHECK)
        if ok != self.prearm_ok and self.prearm_ok is not None:
            self._note("info" if ok else "warning", f"pre-arm checks {'pass' if ok else 'fail'}")
        self.prearm_ok = ok

    def _on_extended_sys_state(self, msg: Message, now: float) -> None:
        try:
            self.landed_state = px4.LandedState(msg.landed_state)
        except ValueError:
            self.landed_state = px4.LandedState.UNDEFINED

    def _on_local_position(self, msg: Message, now: float) -> None:
        self.position_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
        self.velocity_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        self.position_at = now
        self._refresh(now)

    def _on_attitude(self, msg: Message, now: float) -> None:
        self.attitude_ned = np.array([msg.roll, msg.pitch, msg.yaw], dtype=float)
        self.attitude_at = now
        self._refresh(now)

    def _on_gps_global_origin(self, msg: Message, now: float) -> None:
        self._set_origin(
            (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3), "GPS_GLOBAL_ORIGIN"
        )

    def _on_home_position(self, msg: Message, now: float) -> None:
        home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        self._set_origin(_origin_from(home, (msg.x, msg.y, msg.z)), "HOME_POSITION")

    def _on_global_position(self, msg: Message, now: float) -> None:
        if self.position_at is None:
            return
        here = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        self._set_origin(_origin_from(here, tuple(self.position_ned)), "GLOBAL_POSITION_INT")

    def _on_command_ack(self, msg: Message, now: float) -> None:
        if msg.target_system not in (0, self.gcs_sysid):
            return  # an ACK for another GCS on the same link
        try:
            result = px4.AckResult(msg.result)
        except ValueError:
            result = px4.AckResult.FAILED
        if result == px4.AckResult.IN_PROGRESS:
            return
        self.acks[msg.command] = result
        for pending in self._pending:
            if pending.command == msg.command:
                self._pending.remove(pending)
                if result != px4.AckResult.ACCEPTED:
                    self._note("warning", f"{pending.label} refused: {result.name}")
                break

    def _on_param_value(self, msg: Message, now: float) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
        if name == HOVER_PARAM:
            self.hover_thrust = px4.param_from_wire(msg.param_value, msg.param_type)

    def _on_statustext(self, msg: Message, now: float) -> None:
        text = msg.text.rstrip("\x00").rstrip("\t")
        self.statustexts.append((now, msg.severity, text))
        # MAV_SEVERITY 0-3 are emergency/alert/critical/error (PX4's "Failsafe activated" is 2).
        self._note("error" if msg.severity <= 3 else "info", f"says {text!r}")

    # ------------------------------------------------------------------ helpers
    def _set_origin(self, origin: tuple[float, float, float], source: str) -> None:
        rank = ("GLOBAL_POSITION_INT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN")
        if self.origin_source is not None and rank.index(source) < rank.index(self.origin_source):
            return
        if self.origin_source != source:
            self._note("info", f"local origin from {source}: {origin[0]:.7f}, {origin[1]:.7f}")
        self.origin, self.origin_source = origin, source

    def _refresh(self, now: float) -> None:
        if self.stale and self.has_state():
            self.stale = False
            self._note("info", "state fresh again")

    def _on_connect(self, now: float) -> None:
        """What the GCS asks of a newly heard PX4: the control streams (and no others it does
        not read), the origin, and (in :meth:`poll`) the hover thrust."""
        rates = {**px4.CONTROL_STREAM_RATES_HZ, **SLOW_STREAMS_HZ}
        rates |= {name: 0.0 for name in TRIMMED_STREAMS}
        for name, rate in rates.items():
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
            if msg_id is None:
                continue
            interval = 1e6 / rate if rate > 0 else -1.0  # -1: off (PX4: 0 Hz)
            label = f"{name} at {rate:g} Hz" if rate > 0 else f"{name} off"
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, now, label, msg_id, interval)
        for name in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, now, f"request {name}", msg_id)

    # ------------------------------------------------------------------ output
    def command(self, command: int, now: float, label: str, *params: float) -> None:
        """Queue COMMAND_LONG ``command`` (params padded with 0), tracked until its ACK."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.acks.pop(command, None)
        msg = mavlink.MAVLink_command_long_message(
            self.sysid, px4.MAV_COMP_ID_AUTOPILOT1, command, 0, *p
        )
        self._pending.append(_Pending(msg, command, label, now))
        self._outbox.append(msg)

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
        """NAV_LAND with NaN position: PX4 lands where it is (AUTO.LAND, ACK 0)."""
        self.commanded = False  # the mode change that follows is ours, not a takeover
        nan = math.nan
        self.command(mavlink.MAV_CMD_NAV_LAND, now, "land", 0, 0, 0, nan, nan, nan, nan)

    def send(self, msg: Message) -> None:
        """Queue a message that needs no ACK (setpoints)."""
        self._outbox.append(msg)

    def poll(self, now: float) -> None:
        """Time passes: retry unanswered commands and the hover-thrust read, track staleness."""
        for pending in list(self._pending):
            if now - pending.sent_at < self.command_timeout_s:
                continue
            if pending.attempts >= self.command_attempts:
                self._pending.remove(pending)
                self._note(
                    "warning", f"{pending.label}: no COMMAND_ACK after {pending.attempts} tries"
                )
                continue
            pending.attempts += 1
            pending.sent_at = now
            # MAVLink's command protocol: a retry repeats the command with confirmation + 1.
            pending.msg.confirmation = pending.attempts - 1
            self._outbox.append(pending.msg)
        if (
            self._connected
            and self.hover_thrust is None
            and (self._param_asked_at is None or now - self._param_asked_at >= self.param_period_s)
        ):
            self._param_asked_at = now
            self._outbox.append(
                mavlink.MAVLink_param_request_read_message(
                    self.sysid, px4.MAV_COMP_ID_AUTOPILOT1, HOVER_PARAM.encode(), -1
                )
            )
        if self.commanded and self.link_age(now) > self.lost_after_s:
            # Nothing heard at all (killed, out of range): PX4 flies its own failsafe; the
            # sequence must neither wait for it nor command it again.
            self.commanded = False
            self.released = True
            self._note("error", f"link lost (nothing heard for {self.lost_after_s:g} s)")
        fresh = (
            self.position_at is not None
            and self.attitude_at is not None
            and now - min(self.position_at, self.attitude_at) <= self.stale_after_s
        )
        if self.has_state() and not fresh and not self.stale:
            self.stale = True
            self.stale_events += 1
            self._note("warning", f"state stale (no position/attitude for {self.stale_after_s} s)")


def _origin_from(
    geodetic: tuple[float, float, float], local_ned: tuple[float, ...]
) -> tuple[float, float, float]:
    """Geodetic position of the local origin, given a point's geodetic and local NED position."""
    lat, lon, alt = frames.ned_to_geodetic(-np.asarray(local_ned, dtype=float), geodetic)
    return float(lat), float(lon), float(alt)


def _enum_name(enum: type[IntEnum], value: int | None) -> str:
    try:
        return enum(value).name
    except ValueError:
        return str(value)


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
