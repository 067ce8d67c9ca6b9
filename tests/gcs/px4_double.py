"""A minimal PX4 test double for the sans-I/O sequence tests (the emulator is the real one).

Just enough PX4 behaviour (FACTS.md) to drive :class:`gcs.sequence.Sequence`: 1 Hz HEARTBEAT with
PX4's base_mode / custom_mode / system_status, SYS_STATUS with PREARM_CHECK, COMMAND_ACK for
DO_SET_MODE / ARM / NAV_LAND / SET_MESSAGE_INTERVAL / REQUEST_MESSAGE, HOME_POSITION and
PARAM_VALUE on request, arming refused in OFFBOARD without setpoints, offboard loss to POSCTL
after COM_OF_LOSS_T, and a point-mass plant that flies acceleration setpoints exactly and
position setpoints with PX4's default position and velocity P gains. Every message goes through
real MAVLink 2 bytes both ways.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import frames
from gcs.mavlink import packer, px4
from gcs.sequence import Sequence

HOME = (47.397742, 8.545594, 488.0)


def outgoing(seq: Sequence) -> dict[int, list[mavlink.MAVLink_message]]:
    """What a tick of ``seq`` sends each system id, as the station would send it: the queued
    setpoint batches as messages, then each vehicle's own outbox."""
    out: dict[int, list[mavlink.MAVLink_message]] = {}
    for batch in seq.drain():
        for msg in packer.messages(batch):
            out.setdefault(msg.target_system, []).append(msg)
    for vehicle in seq.fleet.vehicles:
        out.setdefault(vehicle.sysid, []).extend(vehicle.drain()[0])
    return out


class Px4Double:
    def __init__(self, sysid: int, east_m: float = 0.0, north_m: float = 0.0) -> None:
        self.sysid = sysid
        self.mav = mavlink.MAVLink(None, sysid, 1)
        lat, lon, alt = frames.ned_to_geodetic(np.array([north_m, east_m, 0.0]), HOME)
        self.home = (float(lat), float(lon), float(alt))
        self.mode = px4.Px4Mode.AUTO_LOITER
        self.armed = False
        self.p = np.zeros(3)  # NED, own origin at home
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.position_sp: tuple[np.ndarray, np.ndarray] | None = None
        self.last_setpoint = -math.inf
        self.next_beat = 0.0
        self.alive = True  # False: silent both ways (killed)
        self.deny_arm = False
        self.hover_param = 0.5  # what it answers for MPC_THR_HOVER
        self.silent_streams = False
        self.commands: list[int] = []
        self.armed_at = math.inf
        self.took_off = False

    # -- bytes both ways
    def _out(self, msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
        return self.mav.decode(bytearray(msg.pack(self.mav)))

    @staticmethod
    def decode(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
        gcs = mavlink.MAVLink(None, 255, 190)
        return gcs.decode(bytearray(msg.pack(gcs)))

    def heartbeat(self, t: float) -> mavlink.MAVLink_message:
        offboard = self.mode == px4.Px4Mode.OFFBOARD
        base = 0x01 if offboard else 0x1D
        if offboard and t - self.last_setpoint < 1.0:
            base |= 0x10
        if self.armed:
            base |= 0x80
        if self.mode == px4.Px4Mode.POSCTL:
            base |= 0x50
        status = 4 if self.armed else 3
        if self.mode == px4.Px4Mode.POSCTL and self.armed:
            status = 5
        return mavlink.MAVLink_heartbeat_message(2, 12, base, int(self.mode), status, 3)

    def receive(self, msg: mavlink.MAVLink_message, t: float) -> list[mavlink.MAVLink_message]:
        if not self.alive:
            return []
        msg = self.decode(msg)
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.last_setpoint = t
            self.a = np.array([msg.afx, msg.afy, msg.afz])
            self.position_sp = None
            if not msg.type_mask & px4.TYPEMASK_POSITION:
                self.position_sp = (
                    np.array([msg.x, msg.y, msg.z]),
                    np.array([msg.vx, msg.vy, msg.vz]),
                )
            return []
        if kind == "SET_ATTITUDE_TARGET":
            # Thrust along the body's down axis (FRD in NED), PX4 hovering at MPC_THR_HOVER.
            self.last_setpoint, self.position_sp = t, None
            w, x, y, z = msg.q
            down = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
            thrust = msg.thrust / px4.PARAM_DEFAULTS["MPC_THR_HOVER"][1] * 9.81
            self.a = -thrust * down + np.array([0.0, 0.0, 9.81])
            return []
        if kind == "PARAM_REQUEST_READ":
            return [
                self._out(
                    mavlink.MAVLink_param_value_message(
                        msg.param_id.encode(), self.hover_param, 9, 1, 0
                    )
                )
            ]
        if kind != "COMMAND_LONG" or msg.target_system != self.sysid:
            return []
        result, extra = 0, []
        self.commands.append(msg.command)
        if msg.command == 400:
            if self.deny_arm:
                result = px4.AckResult.DENIED
            elif self.mode == px4.Px4Mode.OFFBOARD and t - self.last_setpoint > 0.5:
                result = px4.AckResult.TEMPORARILY_REJECTED
            else:
                self.armed = msg.param1 == 1.0
                self.armed_at, self.took_off = t, False
        elif msg.command == 176:
            self.mode = px4.encode_custom_mode(int(msg.param2), int(msg.param3))
        elif msg.command == 21:
            self.mode = px4.Px4Mode.AUTO_LAND
        elif msg.command == 512 and msg.param1 == 242:
            lat, lon, alt = self.home
            extra = [
                self._out(
                    mavlink.MAVLink_home_position_message(
                        int(lat * 1e7),
                        int(lon * 1e7),
                        int(alt * 1e3),
                        0,
                        0,
                        0,
                        [1, 0, 0, 0],
                        0,
                        0,
                        0,
                    )
                )
            ]
        elif msg.command == 512:
            result = px4.AckResult.DENIED
        return [
            *extra,
            self._out(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, 255, 190)),
        ]

    def step(self, t: float, dt: float) -> list[mavlink.MAVLink_message]:
        if not self.alive:
            return []
        out = []
        if self.mode == px4.Px4Mode.OFFBOARD and self.armed and t - self.last_setpoint > 1.0:
            self.mode = px4.Px4Mode.POSCTL  # COM_OF_LOSS_T failsafe
        if self.armed and self.mode == px4.Px4Mode.OFFBOARD and self.position_sp is not None:
            p_sp, v_ff = self.position_sp  # MPC_XY_P, MPC_XY_VEL_P_ACC
            a = px4.PARAM_DEFAULTS["MPC_XY_VEL_P_ACC"][1] * (
                v_ff + px4.PARAM_DEFAULTS["MPC_XY_P"][1] * (p_sp - self.p) - self.v
            )
        elif self.armed and self.mode == px4.Px4Mode.OFFBOARD:
            a = self.a
        elif self.armed:  # LAND / POSCTL failsafe: descend at 1 m/s
            a = 4.0 * (np.array([0.0, 0.0, 1.0]) - self.v)
        else:
            a = np.zeros(3)
        self.v = self.v + a * dt
        self.p = self.p + self.v * dt
        self.took_off |= self.p[2] < -0.1
        if self.armed and not self.took_off and t - self.armed_at > 10.0:
            self.armed = False  # COM_DISARM_PRFLT: armed on the ground without taking off
        if self.p[2] >= 0.0:  # ground
            self.p[2], self.v = 0.0, np.zeros(3)
            if self.armed and self.mode in (px4.Px4Mode.AUTO_LAND, px4.Px4Mode.POSCTL) and t > 1:
                self.armed = False
        if t >= self.next_beat:
            self.next_beat = t + 1.0
            out.append(self.heartbeat(t))
            health = px4.SYS_STATUS_SENSORS_HEALTH
            out.append(
                mavlink.MAVLink_sys_status_message(0, 0, health, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            )
            landed = 1 if self.p[2] >= 0 and not self.armed else 2
            out.append(mavlink.MAVLink_extended_sys_state_message(0, landed))
        if not self.silent_streams:
            out.append(mavlink.MAVLink_local_position_ned_message(0, *self.p, *self.v))
            out.append(mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0, 0, 0))
        return [self._out(m) for m in out]
