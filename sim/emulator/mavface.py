"""The MAVLink face of one emulated PX4 vehicle, sans-I/O: decoded messages in, packed bytes out.

It mirrors what PX4 SITL 1.17 does on its API link (FACTS.md, docs/px4-conformance.md) and,
optionally, on its GCS link: one :class:`Channel` per link, as PX4 runs one MAVLink instance per
link, each with its own sequence numbers and streams, and the same message handlers:

* streams at PX4's default rates of the link (API: ``gcs.mavlink.px4.DEFAULT_STREAM_RATES_HZ``,
  GCS: one of ``px4.GCS_LINK_STREAM_SETS``), changed per link by SET_MESSAGE_INTERVAL (-1 off,
  0 default), reported by GET_MESSAGE_INTERVAL, one-shot by REQUEST_MESSAGE (the message goes out
  before its ACK, as PX4's);
* replies (ACKs, parameters, requested messages) on the link the request came from; STATUSTEXTs
  on every link, as PX4's log messages;
* COMMAND_LONG / COMMAND_INT answered with PX4's COMMAND_ACK results; unknown ids UNSUPPORTED,
  REQUEST_MESSAGE of a message PX4 cannot send DENIED; a wrong target_system gets no reply;
* parameters (read by name or index, list, set) with PX4's bytewise integer encoding; unknown
  names get no reply; an empty mission on MISSION_REQUEST_LIST;
* HEARTBEAT per state exactly as PX4's (:meth:`sim.emulator.autopilot.Autopilot.heartbeat`),
  STATUSTEXT
  split into 50-character chunks, PING at 1 Hz and answers to pings, TIMESYNC at 10 Hz and
  answers to timesync requests.

Time ``t`` is the vehicle's time since boot in seconds, passed in by the caller. Packets are
encoded with the ground station's codec (:class:`gcs.mavlink.codec.PeerCodec`); after
:meth:`MavFace.sign_with` every one is signed, timestamps on the wall clock, as PX4 does once a
key is on its SD card. A stream message due on both links in the same tick is built and packed
once, then only re-sequenced for the second link (:meth:`PeerCodec.resequence`): the GCS link
costs the emulator a fraction of what a second vehicle would.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink.dialects.v20 import common as mav

from gcs.mavlink import packer, px4
from gcs.mavlink.codec import PeerCodec
from gcs.mavlink.px4 import AckResult
from sim.emulator.autopilot import FORCE_DISARM_MAGIC, Autopilot, Demand, DemandKind, Text
from sim.emulator.params import Params
from sim.emulator.streams import Schedule
from sim.emulator.telemetry import Telemetry

# Messages PX4 acknowledges in REQUEST_MESSAGE / SET_MESSAGE_INTERVAL although pymavlink's
# bundled common dialect cannot encode them (COMPONENT_INFORMATION, COMPONENT_METADATA,
# CURRENT_MODE): ACCEPTED like PX4, nothing sent.
KNOWN_UNENCODABLE = {395, 397, 436}
CUSTOM_VERSION = list(b"fgcs-emu")  # AUTOPILOT_VERSION custom version bytes: this emulator
BATTERY_CELL_MV = 4050  # a 4S pack at rest, as PX4 SITL's simulated battery (16.2 V)
INTERVAL_MAX_US = 2**31 - 1  # MESSAGE_INTERVAL.interval_us is an int32 (any period may be set)
MESSAGE_ID_MAX = 2**16 - 1  # MESSAGE_INTERVAL.message_id is a uint16
# HIGHRES_IMU.fields_updated: all 13 fields, xacc ... temperature (HIGHRES_IMU_UPDATED_FLAGS bits
# 0-12), as an IMU with a baro and a magnetometer reports them.
HIGHRES_IMU_ALL_FIELDS = (1 << 13) - 1
# ESTIMATOR_STATUS.flags: ESTIMATOR_ATTITUDE ... ESTIMATOR_PRED_POS_HORIZ_ABS (bits 0-9, every
# flag below ESTIMATOR_GPS_GLITCH).
ESTIMATOR_FLAGS = (1 << 10) - 1
# AUTOPILOT_VERSION.uid: "FGCS" in the high 4 bytes, the system id in the low ones.
UID_BASE = int.from_bytes(b"FGCS", "big") << 32


API, GCS = 0, 1  # a vehicle's links, indices of MavFace.channels
# The 50 Hz streams every ground station asks for: built as rows for the whole fleet at once and
# framed in one compiled call (gcs.mavlink.packer), where pymavlink packed them one by one.
BATCHED = (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE)


def state_rows(msgid: int, t: float, tel: Telemetry, index: list[int]) -> packer.Batch:
    """LOCAL_POSITION_NED or ATTITUDE of the vehicles ``index`` at emulator time ``t``: their
    estimates (local NED; FRD Euler angles and body rates), time_boot_ms in milliseconds."""
    rows = packer.rows(msgid, len(index))
    rows["time_boot_ms"] = int(t * 1e3)
    if msgid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        fields = (("x", "y", "z"), ("vx", "vy", "vz"))
        values = (tel.pos[index], tel.vel[index])
    else:
        fields = (("roll", "pitch", "yaw"), ("rollspeed", "pitchspeed", "yawspeed"))
        values = (tel.euler[index], tel.rates[index])
    for names, columns in zip(fields, values, strict=True):
        for axis, name in enumerate(names):
            rows[name] = columns[:, axis]
    return packer.Batch(msgid, rows)


@dataclass
class Channel:
    """One MAVLink instance of a vehicle (PX4: one per link): its codec (its own sequence
    numbers), its streams and what it has queued since the last flush, one packet per datagram."""

    codec: PeerCodec
    schedule: Schedule
    packets: list[bytes] = field(default_factory=list)

    def flush(self) -> list[bytes]:
        out, self.packets = self.packets, []
        return out


def _int(value: float) -> int:
    """A command parameter as an integer; MAVSDK sends NaN for unused ones."""
    return int(value) if math.isfinite(value) else 0


class MavFace:
    """PX4's MAVLink behaviour for one vehicle (system ``sysid``, component 1) on its API link
    and, with ``gcs_link``, on its GCS link too."""

    def __init__(
        self,
        sysid: int,
        index: int,
        autopilot: Autopilot,
        params: Params,
        home: tuple[float, float, float],
        unix_boot_s: float,
        gcs_link: dict[str, float] | None = None,
        stream_phase_s: float = 0.0,
    ) -> None:
        self.sysid = sysid
        self.index = index  # row of this vehicle in the fleet's telemetry arrays
        self.autopilot = autopilot
        self.params = params
        self.home = home
        self.unix_boot_s = unix_boot_s
        self._builders: dict[int, Callable[[float], mav.MAVLink_message]] = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mav.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mav.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            mav.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            mav.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._gps_global_origin,
            mav.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            mav.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._attitude_target,
            mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target_local_ned,
            mav.MAVLINK_MSG_ID_TIMESYNC: self._timesync,
            mav.MAVLINK_MSG_ID_PING: self._ping,
            mav.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            mav.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            mav.MAVLINK_MSG_ID_ALTITUDE: self._altitude,
            mav.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            mav.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self._estimator_status,
            mav.MAVLINK_MSG_ID_VIBRATION: self._vibration,
            mav.MAVLINK_MSG_ID_SCALED_PRESSURE: self._scaled_pressure,
            mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self._servo_output_raw,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            mav.MAVLINK_MSG_ID_FLIGHT_INFORMATION: self._flight_information,
        }
        rates = [px4.DEFAULT_STREAM_RATES_HZ]
        if gcs_link is not None:
            rates.append(gcs_link)
        self.channels = [
            Channel(
                PeerCodec(sysid, px4.MAV_COMP_ID_AUTOPILOT1),
                Schedule(r, self._builders, stream_phase_s),
            )
            for r in rates
        ]
        self._out = self.channels[API]  # where replies go: the link last handled
        self._tel: Telemetry | None = None
        self._text_id = 0
        self._ping_seq = 0
        # The fleet writes the controller's attitude / thrust setpoint here each control tick.
        self.target_q = np.array([1.0, 0.0, 0.0, 0.0])
        self.target_thrust = 0.0

    # ------------------------------------------------------------------ output plumbing
    def sign_with(self, key: bytes) -> None:
        """Sign every packet from now on, on every link, with the 32-byte MAVLink 2 secret
        ``key``."""
        for ch in self.channels:
            ch.codec = PeerCodec(self.sysid, px4.MAV_COMP_ID_AUTOPILOT1, key)

    def _send(self, msg: mav.MAVLink_message) -> None:
        # A signed codec keeps its signing timestamp on the wall clock (PeerCodec.encode), or a
        # ground station starting a minute later would take us for a replay.
        self._out.packets.append(self._out.codec.encode(msg))

    def statustexts(self, texts: list[Text]) -> list[list[bytes]]:
        """STATUSTEXTs as PX4 sends them, chunks of 50 characters sharing an id; per link."""
        self._queue_texts(texts)
        return [ch.flush() for ch in self.channels]

    def _queue_texts(self, texts: list[Text]) -> None:
        """Queue ``texts`` on every link (PX4's log messages go out on each MAVLink instance)."""
        for severity, text in texts:
            n = px4.STATUSTEXT_CHUNK
            chunks = [text[i : i + n] for i in range(0, len(text), n)]
            text_id, self._text_id = self._text_id, (self._text_id + 1) & 0xFFFF
            for seq, chunk in enumerate(chunks):
                msg = mav.MAVLink_statustext_message(severity, chunk.encode(), text_id, seq)
                for ch in self.channels:
                    ch.packets.append(ch.codec.encode(msg))

    # ------------------------------------------------------------------ streams
    def poll(
        self, t: float, tel: Telemetry, batched: list[tuple[int, int, int]] | None = None
    ) -> list[list[bytes]]:
        """Every stream message due at ``t`` (intervals in emulator time), per link. With
        ``batched``, the :data:`BATCHED` ones of an unsigned link are left to the fleet to frame
        for every vehicle at once (:func:`state_rows`): (message id, vehicle, link) appended."""
        self._tel = tel
        packed: dict[int, tuple[mav.MAVLink_message, bytes]] = {}  # this tick's, by message id
        for link, ch in enumerate(self.channels):
            for msgid in ch.schedule.take_due(t):
                if batched is not None and msgid in BATCHED and not ch.codec.signing:
                    batched.append((msgid, self.index, link))
                    continue
                done = packed.get(msgid)
                if done is None:
                    msg = self._builders[msgid](t)
                    done = packed[msgid] = (msg, ch.codec.encode(msg))
                    ch.packets.append(done[1])
                else:  # due on an earlier link this tick: the same message, our sequence
                    ch.packets.append(ch.codec.resequence(*done))
        return [ch.flush() for ch in self.channels]

    def drop_gcs_link(self) -> None:
        """Serve the API link only (nothing more is queued for the GCS link)."""
        del self.channels[GCS:]

    def stop_streams(self) -> None:
        """Every stream of every link off (for runs that read the fleet directly)."""
        for ch in self.channels:
            ch.schedule.stop_all()

    def _set_message_interval(self, t: float, msgid: int, interval_us: float) -> AckResult:
        """SET_MESSAGE_INTERVAL on the link being handled: -1 stops, 0 restores PX4's default,
        else the period in µs."""
        if msgid in KNOWN_UNENCODABLE:
            return AckResult.ACCEPTED
        if msgid not in self._builders:
            return AckResult.DENIED
        self._out.schedule.set(t, msgid, None if interval_us < 0 else interval_us * 1e-6)
        return AckResult.ACCEPTED

    # ------------------------------------------------------------------ input
    def handle(self, t: float, msg: mav.MAVLink_message, link: int = API) -> list[bytes]:
        """React to one message from a ground station on ``link``; returns the packets to send
        back on that link (STATUSTEXTs it causes are queued on the other links too)."""
        kind = msg.get_type()
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            return []  # PX4 ignores what is addressed to another system
        handler = self._handlers.get(kind)
        if handler is not None:
            self._out = self.channels[link]
            handler(self, t, msg)
        return self.channels[link].flush()

    def _command(self, t: float, msg: mav.MAVLink_message, params: tuple[float, ...]) -> None:
        if msg.target_component not in (0, px4.MAV_COMP_ID_AUTOPILOT1):
            return
        result, texts = self._run_command(t, int(msg.command), params)
        ack = mav.MAVLink_command_ack_message(
            msg.command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._send(ack)
        self._queue_texts(texts)  # after the ACK, as PX4 mostly orders them

    def _run_command(
        self, t: float, command: int, p: tuple[float, ...]
    ) -> tuple[AckResult, list[Text]]:
        ap = self.autopilot
        if command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return ap.arm(t, p[0] == 1.0, _int(p[1]) == FORCE_DISARM_MAGIC)
        if command == mav.MAV_CMD_DO_SET_MODE:
            return ap.set_mode(t, _int(p[1]), _int(p[2]))
        if command == mav.MAV_CMD_NAV_TAKEOFF:
            return ap.takeoff(t, p[6])
        if command == mav.MAV_CMD_NAV_LAND:
            return ap.land(t)
        if command == mav.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(t, _int(p[0])), []
        if command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(t, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION), []
        if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            interval = p[1] if math.isfinite(p[1]) else 0.0
            return self._set_message_interval(t, _int(p[0]), interval), []
        if command == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            msgid = _int(p[0])
            if not 0 <= msgid <= MESSAGE_ID_MAX:  # no message has that id, and none could say so
                return AckResult.DENIED, []
            period = self._out.schedule.interval.get(msgid)
            interval_us = -1 if period is None else min(round(period * 1e6), INTERVAL_MAX_US)
            if msgid not in self._builders:
                interval_us = 0
            self._send(mav.MAVLink_message_interval_message(msgid, interval_us))
            return AckResult.ACCEPTED, []
        return AckResult.UNSUPPORTED, []

    def _request_message(self, t: float, msgid: int) -> AckResult:
        if msgid in KNOWN_UNENCODABLE:
            return AckResult.ACCEPTED
        builder = self._builders.get(msgid)
        if builder is None:
            return AckResult.DENIED
        self._send(builder(t))
        return AckResult.ACCEPTED

    def _on_command_long(self, t: float, msg: mav.MAVLink_message) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(t, msg, p)

    def _on_command_int(self, t: float, msg: mav.MAVLink_message) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(t, msg, p)

    def _on_set_position_target(self, t: float, msg: mav.MAVLink_message) -> None:
        texts = self.autopilot.position_target(
            t,
            msg.coordinate_frame,
            msg.type_mask,
            np.array([msg.x, msg.y, msg.z]),
            np.array([msg.vx, msg.vy, msg.vz]),
            np.array([msg.afx, msg.afy, msg.afz]),
            msg.yaw,
            msg.yaw_rate,
        )
        self._queue_texts(texts)

    def _on_set_attitude_target(self, t: float, msg: mav.MAVLink_message) -> None:
        self.autopilot.attitude_target(t, msg.type_mask, np.array(msg.q, dtype=float), msg.thrust)

    def _param_value(self, name: str) -> None:
        ptype = self.params.param_type(name)
        wire = px4.param_to_wire(self.params[name], ptype)
        self._send(
            mav.MAVLink_param_value_message(
                name.encode(), wire, ptype, len(self.params.names), self.params.index(name)
            )
        )

    def _on_param_request_read(self, t: float, msg: mav.MAVLink_message) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if msg.param_index >= 0:
            if msg.param_index < len(self.params.names):
                self._param_value(self.params.names[msg.param_index])
        elif name in self.params:
            self._param_value(name)

    def _on_param_request_list(self, t: float, msg: mav.MAVLink_message) -> None:
        for name in self.params.names:
            self._param_value(name)

    def _on_param_set(self, t: float, msg: mav.MAVLink_message) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if name not in self.params:
            return
        ptype = self.params.param_type(name)
        self.params.set(name, px4.param_from_wire(msg.param_value, ptype))
        self._param_value(name)

    def _on_mission_request_list(self, t: float, msg: mav.MAVLink_message) -> None:
        self._send(
            mav.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
            )
        )

    def _on_mission_clear_all(self, t: float, msg: mav.MAVLink_message) -> None:
        self._send(
            mav.MAVLink_mission_ack_message(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                mav.MAV_MISSION_ACCEPTED,
                msg.mission_type,
            )
        )

    def _on_ping(self, t: float, msg: mav.MAVLink_message) -> None:
        if msg.target_system == 0:  # a request; target == us is an answer to our own ping
            self._send(
                mav.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )

    def _on_timesync(self, t: float, msg: mav.MAVLink_message) -> None:
        if msg.tc1 == 0:
            self._send(mav.MAVLink_timesync_message(int(t * 1e9), msg.ts1))

    _handlers: ClassVar[dict[str, Callable[[MavFace, float, mav.MAVLink_message], None]]] = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target,
        "SET_ATTITUDE_TARGET": _on_set_attitude_target,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_SET": _on_param_set,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "PING": _on_ping,
        "TIMESYNC": _on_timesync,
    }

    # ------------------------------------------------------------------ message builders
    @property
    def tel(self) -> Telemetry:
        assert self._tel is not None, "poll() supplies telemetry before anything is sent"
        return self._tel

    def _heartbeat(self, t: float) -> mav.MAVLink_message:
        base, custom, status = self.autopilot.heartbeat(t)
        return mav.MAVLink_heartbeat_message(
            px4.MAV_TYPE_QUADROTOR, px4.MAV_AUTOPILOT_PX4, base, custom, status, 3
        )

    def _sys_status(self, t: float) -> mav.MAVLink_message:
        health = px4.SYS_STATUS_SENSORS_HEALTH
        if not self.autopilot.armable(t) and not self.autopilot.armed:
            health &= ~px4.SYS_STATUS_PREARM_CHECK
        return mav.MAVLink_sys_status_message(
            px4.SYS_STATUS_SENSORS_PRESENT,
            px4.SYS_STATUS_SENSORS_ENABLED,
            health,
            60,
            4 * BATTERY_CELL_MV,
            -1,
            100,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            1,
        )

    def _extended_sys_state(self, t: float) -> mav.MAVLink_message:
        return mav.MAVLink_extended_sys_state_message(0, int(self.autopilot.landed))

    def _attitude(self, t: float) -> mav.MAVLink_message:
        return packer.messages(state_rows(mav.MAVLINK_MSG_ID_ATTITUDE, t, self.tel, [self.index]))[
            0
        ]

    def _attitude_quaternion(self, t: float) -> mav.MAVLink_message:
        i, tel = self.index, self.tel
        q, r = tel.q[i], tel.rates[i]
        return mav.MAVLink_attitude_quaternion_message(
            int(t * 1e3), q[0], q[1], q[2], q[3], r[0], r[1], r[2], [0.0] * 4
        )

    def _local_position_ned(self, t: float) -> mav.MAVLink_message:
        lpn = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        return packer.messages(state_rows(lpn, t, self.tel, [self.index]))[0]

    def _global_position_int(self, t: float) -> mav.MAVLink_message:
        i, tel = self.index, self.tel
        v = tel.vel[i]
        hdg = math.degrees(tel.euler[i][2]) % 360.0
        return mav.MAVLink_global_position_int_message(
            int(t * 1e3),
            round(tel.lat[i] * 1e7),
            round(tel.lon[i] * 1e7),
            round(tel.alt[i] * 1e3),
            round((tel.alt[i] - self.home[2]) * 1e3),
            *(_int16(x * 100) for x in v),
            round(hdg * 100) % 36000,
        )

    def _odometry(self, t: float) -> mav.MAVLink_message:
        i, tel = self.index, self.tel
        p, v, q, r = tel.pos[i], tel.vel[i], tel.q[i], tel.rates[i]
        # PX4 sends the velocity in the body frame (child_frame_id BODY_FRD).
        cy, sy = math.cos(tel.euler[i][2]), math.sin(tel.euler[i][2])
        vb = (cy * v[0] + sy * v[1], -sy * v[0] + cy * v[1], v[2])
        nan21 = [math.nan] + [0.0] * 20
        return mav.MAVLink_odometry_message(
            int(t * 1e6),
            mav.MAV_FRAME_LOCAL_NED,
            mav.MAV_FRAME_BODY_FRD,
            p[0],
            p[1],
            p[2],
            list(q),
            vb[0],
            vb[1],
            vb[2],
            r[0],
            r[1],
            r[2],
            nan21,
            nan21,
            0,
            mav.MAV_ESTIMATOR_TYPE_VIO,
            100,
        )

    def _home_position(self, t: float) -> mav.MAVLink_message:
        lat, lon, alt = self.home
        return mav.MAVLink_home_position_message(
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1e3),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(t * 1e6),
        )

    def _gps_global_origin(self, t: float) -> mav.MAVLink_message:
        lat, lon, alt = self.home
        return mav.MAVLink_gps_global_origin_message(
            round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), int(t * 1e6)
        )

    def _battery_status(self, t: float) -> mav.MAVLink_message:
        cells = [BATTERY_CELL_MV] * 4 + [65535] * 6
        return mav.MAVLink_battery_status_message(
            0,
            mav.MAV_BATTERY_FUNCTION_ALL,
            mav.MAV_BATTERY_TYPE_LIPO,
            32767,
            cells,
            -1,
            -1,
            -1,
            100,
            0,
            mav.MAV_BATTERY_CHARGE_STATE_OK,
            [0, 0, 0, 0],
            0,
            0,
        )

    def _attitude_target(self, t: float) -> mav.MAVLink_message:
        d: Demand = self.autopilot.demand()
        q, thrust = self.target_q, self.target_thrust
        if d.kind == DemandKind.ATTITUDE:
            q, thrust = d.q, d.thrust  # PX4 echoes the offboard attitude and thrust
        return mav.MAVLink_attitude_target_message(
            int(t * 1e3), 0, [float(v) for v in q], 0.0, 0.0, 0.0, float(thrust)
        )

    def _position_target_local_ned(self, t: float) -> mav.MAVLink_message:
        mask, p, v, a, yaw = self.autopilot.position_target_echo()
        return mav.MAVLink_position_target_local_ned_message(
            int(t * 1e3),
            mav.MAV_FRAME_LOCAL_NED,
            mask,
            p[0],
            p[1],
            p[2],
            v[0],
            v[1],
            v[2],
            a[0],
            a[1],
            a[2],
            yaw,
            0.0,
        )

    def _timesync(self, t: float) -> mav.MAVLink_message:
        return mav.MAVLink_timesync_message(0, int(t * 1e9))

    def _ping(self, t: float) -> mav.MAVLink_message:
        self._ping_seq += 1
        return mav.MAVLink_ping_message(int(t * 1e6), self._ping_seq - 1, 0, 0)

    def hil_state(self, t: float, truth: Telemetry) -> bytes:
        """HIL_STATE_QUATERNION of the ground truth, as SIH sends it on its display link
        (fields as in ../shared/px4/flights/README.md: degE7, mm AMSL, cm/s NED, mG)."""
        i = self.index
        q, r, v, a = truth.q[i], truth.rates[i], truth.vel[i], truth.acc[i]
        speed = _uint16(math.hypot(v[0], v[1]) * 100)
        mg = 1000.0 / px4.ONE_G
        return self.channels[API].codec.encode(
            mav.MAVLink_hil_state_quaternion_message(
                int(t * 1e6),
                list(q),
                r[0],
                r[1],
                r[2],
                round(truth.lat[i] * 1e7),
                round(truth.lon[i] * 1e7),
                round(truth.alt[i] * 1e3),
                *(_int16(x * 100) for x in v),
                speed,
                speed,
                *(_int16(x * mg) for x in a),
            )
        )

    def _highres_imu(self, t: float) -> mav.MAVLink_message:
        i, tel = self.index, self.tel
        a, r = tel.acc[i], tel.rates[i]
        return mav.MAVLink_highres_imu_message(
            int(t * 1e6),
            a[0],
            a[1],
            a[2],
            r[0],
            r[1],
            r[2],
            0.2,
            0.0,
            0.4,
            1013.25,
            0.0,
            float(tel.alt[i]),
            25.0,
            HIGHRES_IMU_ALL_FIELDS,
            0,
        )

    def _gps_raw_int(self, t: float) -> mav.MAVLink_message:
        i, tel = self.index, self.tel
        v = tel.vel[i]
        speed = math.hypot(v[0], v[1])
        cog = math.degrees(math.atan2(v[1], v[0])) % 360.0
        return mav.MAVLink_gps_raw_int_message(
            int(t * 1e6),
            mav.GPS_FIX_TYPE_3D_FIX,
            round(tel.lat[i] * 1e7),
            round(tel.lon[i] * 1e7),
            round(tel.alt[i] * 1e3),
            70,
            100,
            _uint16(speed * 100),
            round(cog * 100),
            10,
            round(tel.alt[i] * 1e3),
            500,
            800,
            200,
            0,
            0,
        )

    def _vfr_hud(self, t: float) -> mav.MAVLink_message:
        i, tel = self.index, self.tel
        v = tel.vel[i]
        hdg = round(math.degrees(tel.euler[i][2])) % 360
        return mav.MAVLink_vfr_hud_message(
            0.0, math.hypot(v[0], v[1]), hdg, round(self.target_thrust * 100), tel.alt[i], -v[2]
        )

    def _altitude(self, t: float) -> mav.MAVLink_message:
        i, tel = self.index, self.tel
        amsl = float(tel.alt[i])
        rel = amsl - self.home[2]
        return mav.MAVLink_altitude_message(
            int(t * 1e6), amsl, amsl, -float(tel.pos[i][2]), rel, math.nan, rel
        )

    def _system_time(self, t: float) -> mav.MAVLink_message:
        return mav.MAVLink_system_time_message(int((self.unix_boot_s + t) * 1e6), int(t * 1e3))

    def _mission_current(self, t: float) -> mav.MAVLink_message:
        return mav.MAVLink_mission_current_message(0, 0, mav.MISSION_STATE_NO_MISSION, 0)

    def _estimator_status(self, t: float) -> mav.MAVLink_message:
        return mav.MAVLink_estimator_status_message(
            int(t * 1e6), ESTIMATOR_FLAGS, 0.05, 0.05, 0.05, 0.05, 0.0, 0.0, 0.5, 0.8
        )

    def _vibration(self, t: float) -> mav.MAVLink_message:
        return mav.MAVLink_vibration_message(int(t * 1e6), 0.01, 0.01, 0.01, 0, 0, 0)

    def _scaled_pressure(self, t: float) -> mav.MAVLink_message:
        i, tel = self.index, self.tel
        # ISA barometric pressure at the reported altitude (hPa).
        press = 1013.25 * max(0.0, 1.0 - 2.25577e-5 * float(tel.alt[i])) ** 5.25588
        return mav.MAVLink_scaled_pressure_message(int(t * 1e3), press, 0.0, 2500, 0)

    def _servo_output_raw(self, t: float) -> mav.MAVLink_message:
        pwm = 1000 + round(1000 * self.target_thrust) if self.autopilot.armed else 900
        return mav.MAVLink_servo_output_raw_message(
            int(t * 1e6) & 0xFFFFFFFF, 0, pwm, pwm, pwm, pwm, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )

    def _autopilot_version(self, t: float) -> mav.MAVLink_message:
        return mav.MAVLink_autopilot_version_message(
            px4.AUTOPILOT_CAPABILITIES,
            px4.FLIGHT_SW_VERSION,
            px4.FLIGHT_SW_VERSION,
            0,
            1,
            CUSTOM_VERSION,
            CUSTOM_VERSION,
            [0] * 8,
            0,
            0,
            UID_BASE + self.sysid,
            [0] * 18,
        )

    def _flight_information(self, t: float) -> mav.MAVLink_message:
        return mav.MAVLink_flight_information_message(int(t * 1e3), 0, 0, 0, 0)


INT16_MAX, UINT16_MAX = 2**15 - 1, 2**16 - 1


def _int16(x: float) -> int:
    """An int16 field saturated, as a sensor's reading is (a crash's deceleration exceeds the
    32 g of HIL_STATE_QUATERNION's mG fields; ``struct`` would refuse the packet)."""
    return max(-INT16_MAX - 1, min(INT16_MAX, round(x)))


def _uint16(x: float) -> int:
    """A uint16 field (a speed in cm/s) saturated."""
    return max(0, min(UINT16_MAX, round(x)))
