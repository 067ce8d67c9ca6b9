"""One emulated PX4 commander + navigator + offboard receiver, sans-I/O.

Inputs are method calls carrying the emulator time ``t`` (s since the vehicle booted); outputs
are return values (COMMAND_ACK results, STATUSTEXTs) and the state read back by the MAVLink face
(HEARTBEAT fields, landed state, setpoint echoes) and by the fleet (the :class:`Demand` that its
vectorised position control in :mod:`sim.emulator.control` turns into thrust and attitude). It has
no
clock of its own and does no I/O. What it mirrors, as measured on PX4 SITL 1.17
(docs/px4-conformance.md):

* arming refused (TEMPORARILY_REJECTED, "Arming denied: ...") while booting and in modes that
  cannot arm: OFFBOARD without a live setpoint stream, POSCTL without RC, AUTO.LAND;
* OFFBOARD entry accepted before any setpoint (the mode switches at once, unarmable until the
  first setpoint arrives); setpoints only steer the vehicle while in OFFBOARD;
* offboard loss: COM_OF_LOSS_T after the last setpoint, checked at the commander's 10 Hz, the
  failsafe falls back to POSCTL which (no RC) descends, lands and disarms; the intended mode
  stays OFFBOARD and is shown again once disarmed;
* AUTO.TAKEOFF to MIS_TAKEOFF_ALT then AUTO.LOITER, AUTO.LAND at MPC_LAND_SPEED (MPC_LAND_CRWL
  below MPC_LAND_ALT3), land detection after LAND_DETECT_HOLD_S of ground contact, auto-disarm
  COM_DISARM_LAND later, the mode before NAV_LAND restored on disarm;
* motor spool-up (MPC_SPOOLUP_TIME) after arming before any thrust; preflight auto-disarm after
  COM_DISARM_PRFLT on the ground;
* SET_POSITION_TARGET_LOCAL_NED decoded exactly as PX4's mavlink_receiver: NaN for ignored
  fields, LOCAL_NED and BODY_NED only (others, FORCE, and empty masks rejected with PX4's text).
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from gcs.mavlink import px4
from gcs.mavlink.px4 import (
    AckResult,
    BaseMode,
    LandedState,
    MainMode,
    Px4Mode,
    Severity,
    SystemStatus,
)
from sim.emulator.params import Params

FORCE_DISARM_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 that disarms in the air
TAKEOFF_REACHED_M = 0.2  # PX4's navigator accepts the takeoff waypoint this close


class Text(NamedTuple):
    """A STATUSTEXT to send: MAV_SEVERITY and text (PX4 wording)."""

    severity: int
    text: str


class DemandKind(IntEnum):
    """What the vehicle's controllers are asked to do this tick."""

    IDLE = 0  # motors off (disarmed) or at idle (spool-up, landed)
    TRAJECTORY = 1  # PX4 trajectory_setpoint: position / velocity / acceleration, NaN = free
    ATTITUDE = 2  # attitude quaternion + normalised thrust (SET_ATTITUDE_TARGET)


class Demand(NamedTuple):
    """Setpoint for one vehicle in its own local NED frame (PX4's trajectory_setpoint)."""

    kind: DemandKind
    pos: np.ndarray  # (3,) m, NaN where not controlled
    vel: np.ndarray  # (3,) m/s
    acc: np.ndarray  # (3,) m/s^2
    yaw: float  # rad, NED (from north, clockwise)
    yaw_rate: float  # rad/s, NaN = none
    q: np.ndarray  # (4,) attitude setpoint w, x, y, z (FRD in NED), ATTITUDE only
    thrust: float  # normalised collective thrust 0..1, ATTITUDE only


class Kinematics(NamedTuple):
    """What the autopilot knows of its vehicle (the estimate): local NED frame."""

    pos: np.ndarray  # (3,)
    vel: np.ndarray  # (3,)
    yaw: float
    ground_contact: bool


NAN3 = np.full(3, np.nan)
Q_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


class Trajectories(NamedTuple):
    """k SET_POSITION_TARGET_LOCAL_NED as trajectory setpoints (local NED, NaN = free), or why
    PX4 refuses one (``text``: its CRITICAL STATUSTEXT; None for a valid setpoint)."""

    pos: np.ndarray  # (k, 3)
    vel: np.ndarray  # (k, 3)
    acc: np.ndarray  # (k, 3)
    yaw: np.ndarray  # (k,) NaN = ignored
    yaw_rate: np.ndarray  # (k,)
    text: list[str | None]


def trajectory_setpoints(
    frame: np.ndarray,
    type_mask: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    acc: np.ndarray,
    yaw: np.ndarray,
    yaw_rate: np.ndarray,
    heading: np.ndarray,
) -> Trajectories:
    """k SET_POSITION_TARGET_LOCAL_NED (fields as arrays, one row each) as PX4's
    mavlink_receiver decodes them: an ignore bit makes its axis free (NaN); MAV_FRAME_BODY_NED
    turns velocity and acceleration by the vehicle's ``heading`` (PX4: velocity by yaw only,
    acceleration by the full attitude, here yaw: level to first order), drops position, and
    takes an axis triple only whole; other frames, a force setpoint and a setpoint with nothing
    set are refused."""
    mask = np.asarray(type_mask, dtype=np.int64)
    ignore = ((mask[:, None] >> np.arange(9)) & 1).astype(bool)
    p = np.where(ignore[:, 0:3], np.nan, pos)
    v = np.where(ignore[:, 3:6], np.nan, vel)
    a = np.where(ignore[:, 6:9], np.nan, acc)
    body: np.ndarray = np.asarray(frame) == px4.MAV_FRAME_BODY_NED
    if body.any():
        c, s = np.cos(heading), np.sin(heading)
        rot = np.zeros((len(mask), 3, 3))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
        v_free = np.any(ignore[:, 3:6], axis=1, keepdims=True)  # an axis triple only whole
        a_free = np.any(ignore[:, 6:9], axis=1, keepdims=True)
        with np.errstate(invalid="ignore"):  # a wire's inf times a zero of rot is NaN: no warning
            v_body = np.where(v_free, np.nan, (rot @ vel[..., None])[..., 0])
            a_body = np.where(a_free, np.nan, (rot @ acc[..., None])[..., 0])
        p = np.where(body[:, None], np.nan, p)
        v = np.where(body[:, None], v_body, v)
        a = np.where(body[:, None], a_body, a)
    has_acc = ~np.isnan(a).all(1)
    force = has_acc & (mask & px4.TYPEMASK_FORCE_SET != 0)
    empty = np.isnan(p).all(1) & np.isnan(v).all(1) & ~has_acc
    supported = body | (np.asarray(frame) == px4.MAV_FRAME_LOCAL_NED)
    text: list[str | None] = [None] * len(mask)
    for k in np.flatnonzero(~supported | force | empty).tolist():
        if not supported[k]:
            text[k] = px4.offboard_frame_unsupported_text(int(frame[k]))
        else:
            text[k] = px4.TEXT_OFFBOARD_FORCE if force[k] else px4.TEXT_OFFBOARD_INVALID
    y = np.where(mask & px4.TYPEMASK_YAW_IGNORE != 0, np.nan, yaw)
    yr = np.where(mask & px4.TYPEMASK_YAW_RATE_IGNORE != 0, np.nan, yaw_rate)
    return Trajectories(p, v, a, y, yr, text)


class Autopilot:
    """PX4's mode, arming, failsafe and setpoint logic for one vehicle."""

    def __init__(self, sysid: int, params: Params) -> None:
        self.sysid = sysid
        self.params = params
        self.armed = False
        self.mode = Px4Mode.AUTO_LOITER  # the user's intended mode (PX4 user_mode_intention)
        self.failsafe = False
        self.landed = LandedState.ON_GROUND
        self._mode_before_land = Px4Mode.AUTO_LOITER
        self._last_setpoint_t = -math.inf
        self._offboard_known = False  # an offboard control mode was ever received
        self._setpoint: Demand | None = None  # the last OFFBOARD setpoint
        self._hold: np.ndarray = np.zeros(3)  # position held by LOITER / LAND / failsafe
        self._takeoff_z = 0.0
        self._ramp_z = 0.0
        self._yaw_hold = 0.0
        self._armed_t = 0.0
        self._contact_since: float | None = None
        self._landed_t = 0.0
        self._next_check = 0.0
        self._last_update_t = 0.0
        self._kin = Kinematics(np.zeros(3), np.zeros(3), 0.0, True)
        self._demand = Demand(DemandKind.IDLE, NAN3, NAN3, NAN3, 0.0, math.nan, Q_LEVEL, 0.0)

    # ------------------------------------------------------------------ state read-outs
    def ready(self, t: float) -> bool:
        """Pre-flight checks pass (PX4: ~4.5 s after boot in SITL)."""
        return t >= px4.BOOT_UNTIL_READY_S

    def offboard_signal(self, t: float) -> bool:
        """A setpoint arrived within COM_OF_LOSS_T (PX4's offboard_control_signal)."""
        return t - self._last_setpoint_t <= self.params["COM_OF_LOSS_T"]

    def effective_mode(self) -> Px4Mode:
        """The mode flown and shown in HEARTBEAT (POSCTL while the offboard failsafe acts)."""
        return Px4Mode.POSCTL if self.failsafe else self.mode

    def armable(self, t: float) -> bool:
        """PX4's arming check for the current mode (SYS_STATUS PREARM bit)."""
        if not self.ready(t):
            return False
        if self.mode == Px4Mode.OFFBOARD:
            return self.offboard_signal(t)
        return self.mode in (Px4Mode.AUTO_LOITER, Px4Mode.AUTO_TAKEOFF)

    def heartbeat(self, t: float) -> tuple[int, int, int]:
        """(base_mode, custom_mode, system_status) exactly as the FACTS.md table."""
        mode = self.effective_mode()
        base = BaseMode.CUSTOM_MODE_ENABLED
        if mode in (Px4Mode.AUTO_LOITER, Px4Mode.AUTO_TAKEOFF, Px4Mode.AUTO_LAND):
            base |= BaseMode.AUTO_ENABLED | BaseMode.GUIDED_ENABLED | BaseMode.STABILIZE_ENABLED
        elif mode == Px4Mode.POSCTL:
            base |= BaseMode.STABILIZE_ENABLED | BaseMode.MANUAL_INPUT_ENABLED
        elif self._offboard_known:
            # PX4 sets STABILIZE from the control mode, known once a setpoint type was received.
            base |= BaseMode.STABILIZE_ENABLED
        if self.armed:
            base |= BaseMode.SAFETY_ARMED
            status = SystemStatus.CRITICAL if self.failsafe else SystemStatus.ACTIVE
        elif not self.ready(t):
            status = SystemStatus.UNINIT
        else:
            status = SystemStatus.STANDBY if self.armable(t) else SystemStatus.UNINIT
        return int(base), int(mode), int(status)

    def demand(self) -> Demand:
        """The setpoint for this tick (computed by :meth:`update`)."""
        return self._demand

    # ------------------------------------------------------------------ commands
    def arm(self, t: float, arm: bool, force: bool = False) -> tuple[AckResult, list[Text]]:
        """MAV_CMD_COMPONENT_ARM_DISARM (400)."""
        if arm:
            if self.armed:
                return AckResult.ACCEPTED, []
            if not self.armable(t):
                return AckResult.TEMPORARILY_REJECTED, [
                    Text(Severity.CRITICAL, px4.TEXT_ARMING_DENIED)
                ]
            self.armed = True
            self._armed_t = t
            self._hold = self._kin.pos.copy()
            self._yaw_hold = self._kin.yaw
            return AckResult.ACCEPTED, [Text(Severity.INFO, px4.TEXT_ARMED)]
        if not self.armed:
            return AckResult.ACCEPTED, []
        if self.landed != LandedState.ON_GROUND and not force:
            return AckResult.TEMPORARILY_REJECTED, [Text(Severity.CRITICAL, px4.TEXT_DISARM_DENIED)]
        return AckResult.ACCEPTED, self._disarm(px4.TEXT_DISARMED)

    def set_mode(self, t: float, main: int, sub: int) -> tuple[AckResult, list[Text]]:
        """MAV_CMD_DO_SET_MODE (176) with PX4 custom main/sub modes; unknown modes change nothing
        and are still ACCEPTED, as measured (main mode 99)."""
        targets: dict[tuple[int, int], Px4Mode] = {
            (MainMode.OFFBOARD, 0): Px4Mode.OFFBOARD,
            (MainMode.POSCTL, 0): Px4Mode.POSCTL,
            (MainMode.AUTO, px4.AutoSubMode.LOITER): Px4Mode.AUTO_LOITER,
            (MainMode.AUTO, px4.AutoSubMode.TAKEOFF): Px4Mode.AUTO_TAKEOFF,
            (MainMode.AUTO, px4.AutoSubMode.LAND): Px4Mode.AUTO_LAND,
        }
        target = targets.get((main, sub if main == MainMode.AUTO else 0))
        if target is None:
            return AckResult.ACCEPTED, []
        if target == Px4Mode.AUTO_TAKEOFF:
            return self.takeoff(t, math.nan)
        if target == Px4Mode.AUTO_LAND:
            return self.land(t)
        self._enter(target)
        return AckResult.ACCEPTED, []

    def takeoff(self, t: float, alt_amsl: float) -> tuple[AckResult, list[Text]]:
        """MAV_CMD_NAV_TAKEOFF (22): climb to MIS_TAKEOFF_ALT above the current position."""
        texts: list[Text] = []
        height = self.params["MIS_TAKEOFF_ALT"]
        if math.isnan(alt_amsl):
            texts.append(Text(Severity.INFO, px4.takeoff_altitude_text(height)))
        self._enter(Px4Mode.AUTO_TAKEOFF)
        self._takeoff_z = self._kin.pos[2] - height
        self._ramp_z = self._kin.pos[2]
        return AckResult.ACCEPTED, texts

    def land(self, t: float) -> tuple[AckResult, list[Text]]:
        """MAV_CMD_NAV_LAND (21): AUTO.LAND at the current position."""
        if self.mode != Px4Mode.AUTO_LAND:
            self._mode_before_land = self.mode
        self._enter(Px4Mode.AUTO_LAND)
        if self.landed != LandedState.ON_GROUND:
            self.landed = LandedState.LANDING
        return AckResult.ACCEPTED, [Text(Severity.INFO, px4.TEXT_LANDING)]

    def _enter(self, mode: Px4Mode) -> None:
        """Switch the intended mode; a user mode change ends a failsafe (user takeover)."""
        self.failsafe = False
        if mode != self.mode:
            self._setpoint = None
        self.mode = mode
        self._hold = self._kin.pos.copy()
        self._yaw_hold = self._kin.yaw
        if self.landed == LandedState.LANDING and mode != Px4Mode.AUTO_LAND:
            self.landed = LandedState.IN_AIR

    def _disarm(self, text: str) -> list[Text]:
        self.armed = False
        self.failsafe = False
        self.landed = LandedState.ON_GROUND
        self._contact_since = None
        if self.mode == Px4Mode.AUTO_LAND:
            self.mode = self._mode_before_land
        return [Text(Severity.INFO, text)]

    # ------------------------------------------------------------------ setpoints
    def position_target(
        self,
        t: float,
        frame: int,
        type_mask: int,
        pos: np.ndarray,
        vel: np.ndarray,
        acc: np.ndarray,
        yaw: float,
        yaw_rate: float,
    ) -> list[Text]:
        """SET_POSITION_TARGET_LOCAL_NED as PX4's mavlink_receiver decodes it."""
        one = trajectory_setpoints(
            np.array([frame]),
            np.array([type_mask]),
            np.asarray(pos, float)[None],
            np.asarray(vel, float)[None],
            np.asarray(acc, float)[None],
            np.array([yaw], float),
            np.array([yaw_rate], float),
            np.array([self.heading]),
        )
        if one.text[0] is not None:
            return [Text(Severity.CRITICAL, one.text[0])]
        yaw_sp, yaw_rate_sp = float(one.yaw[0]), float(one.yaw_rate[0])
        self.take_trajectory(t, one.pos[0], one.vel[0], one.acc[0], yaw_sp, yaw_rate_sp)
        return []

    @property
    def heading(self) -> float:
        """The estimated yaw (NED, rad) a body-frame setpoint is turned by."""
        return self._kin.yaw

    def take_trajectory(
        self, t: float, p: np.ndarray, v: np.ndarray, a: np.ndarray, yaw: float, yaw_rate: float
    ) -> None:
        """A valid trajectory setpoint (:func:`trajectory_setpoints`), flown in OFFBOARD."""
        self._offboard_signal_received(t)
        if self.mode == Px4Mode.OFFBOARD:
            self._setpoint = Demand(DemandKind.TRAJECTORY, p, v, a, yaw, yaw_rate, Q_LEVEL, 0.0)

    def attitude_target(self, t: float, type_mask: int, q: np.ndarray, thrust: float) -> list[Text]:
        """SET_ATTITUDE_TARGET: attitude quaternion (FRD in NED) + normalised thrust, PX4's
        ignore bits (px4.ATTITUDE_TARGET_IGNORE_*) keep the previous value. Non-finite values are
        dropped like PX4; body rates are not emulated (attitude only)."""
        if not (np.all(np.isfinite(q)) and math.isfinite(thrust)):
            return []
        self._offboard_signal_received(t)
        if self.mode == Px4Mode.OFFBOARD:
            prev = self._setpoint
            if prev is not None and prev.kind != DemandKind.ATTITUDE:
                prev = None
            qn = np.asarray(q, float) / max(float(np.linalg.norm(q)), 1e-9)
            if type_mask & px4.ATTITUDE_TARGET_IGNORE_ATTITUDE:
                qn = prev.q if prev is not None else Q_LEVEL
            if type_mask & px4.ATTITUDE_TARGET_IGNORE_THRUST:
                thrust = prev.thrust if prev is not None else 0.0
            nan = math.nan
            self._setpoint = Demand(DemandKind.ATTITUDE, NAN3, NAN3, NAN3, nan, nan, qn, thrust)
        return []

    def _offboard_signal_received(self, t: float) -> None:
        self._last_setpoint_t = t
        self._offboard_known = True
        if self.failsafe and self.mode == Px4Mode.OFFBOARD:
            # The loss condition cleared: PX4 returns to the intended mode.
            self.failsafe = False

    # ------------------------------------------------------------------ the tick
    def update(self, t: float, kin: Kinematics) -> list[Text]:
        """Advance the commander / navigator to ``t`` with the latest estimate ``kin``."""
        dt = max(t - self._last_update_t, 0.0)
        self._last_update_t = t
        self._kin = kin
        texts: list[Text] = []
        if t >= self._next_check:
            self._next_check = t + px4.OFFBOARD_LOSS_CHECK_PERIOD_S
            texts += self._check_offboard_loss(t)
        if self.armed:
            texts += self._detect_landing(t, kin)
        self._demand = self._navigate(t, dt, kin)
        return texts

    def _check_offboard_loss(self, t: float) -> list[Text]:
        lost = not self.offboard_signal(t)
        if self.armed and self.mode == Px4Mode.OFFBOARD and not self.failsafe and lost:
            self.failsafe = True
            self._hold = self._kin.pos.copy()
            return [Text(Severity.CRITICAL, px4.TEXT_FAILSAFE)]
        return []

    def _detect_landing(self, t: float, kin: Kinematics) -> list[Text]:
        """PX4's land detector reduced to ground contact: lift-off = "Takeoff detected",
        LAND_DETECT_HOLD_S of contact = "Landing detected", then disarm after COM_DISARM_LAND
        (or COM_DISARM_PRFLT when the vehicle never took off)."""
        spooled = t - self._armed_t >= self.params["MPC_SPOOLUP_TIME"]
        if self.landed in (LandedState.ON_GROUND, LandedState.TAKEOFF):
            if spooled and not kin.ground_contact:
                self.landed = LandedState.IN_AIR
                self._contact_since = None
                return [Text(Severity.INFO, px4.TEXT_TAKEOFF_DETECTED)]
            if self._landed_t <= self._armed_t:
                # Never airborne since arming: the preflight disarm timer runs from arming.
                if t - self._armed_t >= self.params["COM_DISARM_PRFLT"]:
                    return self._disarm(px4.TEXT_DISARMED_PREFLIGHT)
            elif t - self._landed_t >= self.params["COM_DISARM_LAND"]:
                return self._disarm(px4.TEXT_DISARMED_LANDING)
            return []
        if not kin.ground_contact:
            self._contact_since = None
            return []
        if self._contact_since is None:
            self._contact_since = t
        if t - self._contact_since >= px4.LAND_DETECT_HOLD_S:
            self.landed = LandedState.ON_GROUND
            self._landed_t = t
            return [Text(Severity.INFO, px4.TEXT_LANDING_DETECTED)]
        return []

    def _navigate(self, t: float, dt: float, kin: Kinematics) -> Demand:
        """The setpoint of the flown mode (PX4 navigator / flight tasks, simplified)."""
        if (
            not self.armed
            or t - self._armed_t < self.params["MPC_SPOOLUP_TIME"]
            or (self.landed == LandedState.ON_GROUND and not self._wants_takeoff())
        ):
            return Demand(DemandKind.IDLE, NAN3, NAN3, NAN3, self._yaw_hold, math.nan, Q_LEVEL, 0.0)
        mode = self.effective_mode()
        if mode == Px4Mode.OFFBOARD and self._setpoint is not None:
            return self._offboard_demand(dt)
        hold_xy = np.array([self._hold[0], self._hold[1], np.nan])
        if mode == Px4Mode.POSCTL:
            # Failsafe descend without RC: hold xy, sink at the failsafe rate.
            vel = np.array([np.nan, np.nan, px4.FAILSAFE_DESCENT_RATE_MPS])
            return self._track(hold_xy, vel)
        if mode == Px4Mode.AUTO_LAND:
            slow = -kin.pos[2] < self.params["MPC_LAND_ALT3"]
            speed = self.params["MPC_LAND_CRWL"] if slow else self.params["MPC_LAND_SPEED"]
            vel = np.array([np.nan, np.nan, speed])
            return self._track(hold_xy, vel)
        if mode == Px4Mode.AUTO_TAKEOFF:
            self._ramp_z = max(self._ramp_z - self.params["MPC_TKO_SPEED"] * dt, self._takeoff_z)
            pos = np.array([self._hold[0], self._hold[1], self._ramp_z])
            if self.landed == LandedState.ON_GROUND:
                self.landed = LandedState.TAKEOFF
            if abs(kin.pos[2] - self._takeoff_z) < TAKEOFF_REACHED_M:
                self.mode = Px4Mode.AUTO_LOITER
                self._hold = pos
            return self._track(pos)
        return self._track(self._hold)

    def _track(self, pos: np.ndarray, vel: np.ndarray = NAN3) -> Demand:
        return Demand(DemandKind.TRAJECTORY, pos, vel, NAN3, self._yaw_hold, math.nan, Q_LEVEL, 0.0)

    def _wants_takeoff(self) -> bool:
        """Takeoff intent on the ground: TAKEOFF mode, or an offboard setpoint asking to climb
        (PX4 takes a negative z velocity / acceleration or a thrust as intent)."""
        if self.effective_mode() == Px4Mode.AUTO_TAKEOFF:
            return True
        sp = self._setpoint
        if self.effective_mode() != Px4Mode.OFFBOARD or sp is None:
            return False
        if sp.kind == DemandKind.ATTITUDE:
            return sp.thrust > 0.0
        z = self._kin.pos[2]
        return bool(
            (not math.isnan(sp.pos[2]) and sp.pos[2] < z - 0.1)
            or (not math.isnan(sp.vel[2]) and sp.vel[2] < 0.0)
            or (not math.isnan(sp.acc[2]) and sp.acc[2] < 0.0)
        )

    def _offboard_demand(self, dt: float) -> Demand:
        sp = self._setpoint
        assert sp is not None
        if sp.kind == DemandKind.ATTITUDE:
            return sp
        if not math.isnan(sp.yaw):
            self._yaw_hold = sp.yaw
        elif not math.isnan(sp.yaw_rate):
            # PX4 integrates a yaw-rate-only setpoint into the yaw setpoint.
            yaw = self._yaw_hold + sp.yaw_rate * dt
            self._yaw_hold = math.atan2(math.sin(yaw), math.cos(yaw))
        return sp._replace(yaw=self._yaw_hold)

    def position_target_echo(self) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, float]:
        """POSITION_TARGET_LOCAL_NED content: (type_mask, pos, vel, acc, yaw), PX4 marks the
        unused position / velocity / acceleration axes (acceleration-only echoes 63)."""
        d = self._demand
        mask = 0
        for bit, value in enumerate(np.concatenate([d.pos, d.vel, d.acc])):
            if math.isnan(value):
                mask |= 1 << bit
        return mask, d.pos, d.vel, d.acc, d.yaw
