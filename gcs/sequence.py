"""The flight sequence as a sans-I/O state machine, one :meth:`Sequence.tick` per control tick.

CONNECT   every vehicle's heartbeat, pre-arm health (SYS_STATUS PREARM_CHECK), position and
          attitude, hover thrust (attitude command), geodetic origin (or the mission's offsets)
STREAM    ground-idle setpoints (20 Hz) for at least ``stream_s`` (PX4 refuses to arm in
          OFFBOARD until setpoints arrive, FACTS.md)
OFFBOARD  DO_SET_MODE(1, 6) to all, until every heartbeat says OFFBOARD
ARM       ARM (400, p1 = 1), retried while PX4 answers TEMPORARILY_REJECTED, to the vehicles
          that fly to their initial positions (to all if every one starts on the ground)
GOTO      each airborne vehicle flies to its initial position (Tables 3-5) under PX4's own
          position controller: position setpoints in its local frame, moving from where it
          stood towards the goal at ``goto_speed_mps`` (PX4 would otherwise fly a step at
          MPC_XY_VEL_MAX). It has arrived once it stays within ``goto_tolerance_m`` for
          ``goto_dwell_s`` (an estimate wanders 0.2-0.3 m, FACTS.md: no all-at-once box; the
          formation law closes what is left);
          vehicles whose initial height is ~0 stay on the ground, disarmed, on the setpoint
          stream
ARM       (again, only if some stayed on the ground) arm those now: PX4 disarms a vehicle
          armed on the ground for COM_DISARM_PRFLT without taking off; the others hold
FORMATION the formation law at ``rate_hz`` for the mission's duration; the formation clock
          starts at 0 here
LAND      NAV_LAND to every vehicle still commanded, until all of them are disarmed
DONE / FAILED

Every step has a timeout; a failure names the vehicle and the step, and lands whoever is armed.
:meth:`Sequence.abort` (Ctrl-C) lands everyone from any airborne step.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs import frames, placement, px4, setpoints
from gcs.fleet import Fleet, FleetState
from gcs.formation import Commands, Formation
from gcs.mission import Mission
from gcs.setpoints import CommandKind, SafetyLimits
from gcs.vehicle import Vehicle

DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


class Phase(enum.Enum):
    CONNECT = "connect"
    STREAM = "stream"
    OFFBOARD = "offboard"
    ARM = "arm"
    GOTO = "goto"
    FORMATION = "formation"
    LAND = "land"
    DONE = "done"
    FAILED = "failed"


AIRBORNE = (Phase.OFFBOARD, Phase.ARM, Phase.GOTO, Phase.FORMATION)
# Initial heights below this stay on the ground during GOTO ("initial z ~ 0").
GROUND_HEIGHT_M = 0.2
ARM_RETRY_S = 0.5
# Setpoint rate on the ground before take-off (MAVSDK streams at 20 Hz).
IDLE_RATE_HZ = 20.0
# How long a vehicle whose state went stale is still sent a brake setpoint (state age, s).
BLIND_BRAKE_S = 1.0


@dataclass(frozen=True)
class Config:
    """Timeouts (s of the GCS clock) and choices of one flight."""

    command: CommandKind = "acceleration"
    arm: bool = True
    connect_timeout_s: float = 30.0
    origin_wait_s: float = 3.0
    stream_s: float = 1.0
    mode_timeout_s: float = 5.0
    arm_timeout_s: float = 8.0
    goto_timeout_s: float = 60.0
    # PX4's hold on its own estimate wanders 0.25 m RMS (the captured hover), 1 m under 1.5 m/s^2
    # gusts: arrival within 1 m, held 1 s. The law closes the rest: it starts from the paper's
    # initial states, metres off, anyway.
    goto_tolerance_m: float = 1.0
    goto_dwell_s: float = 1.0
    goto_speed_mps: float = 2.0
    land_timeout_s: float = 120.0
    use_geodetic: bool = True


# (target positions, accelerations sent, who got a setpoint) of one tick's step.
_Out = tuple[np.ndarray | None, np.ndarray | None, np.ndarray]


class Tick(NamedTuple):
    """What one tick saw and sent, for the report (shared ENU frame, slot order)."""

    now: float
    phase: Phase
    formation_t: float | None
    p: np.ndarray
    v: np.ndarray
    target: np.ndarray | None  # desired (formation) or goto positions
    accel: np.ndarray | None  # acceleration sent (after safety)
    active: np.ndarray
    sent: np.ndarray


@dataclass
class Sequence:
    """Drives a :class:`Fleet` from connection to landing with a :class:`Formation`."""

    fleet: Fleet
    formation: Formation
    limits: SafetyLimits
    mass: float
    g: float
    duration_s: float
    config: Config = field(default_factory=Config)

    phase: Phase = Phase.CONNECT
    phase_since: float | None = None
    formation_t0: float | None = None
    failure: str | None = None
    aborted: bool = False
    messages: list[str] = field(default_factory=list)
    _ready_at: float | None = None
    _tree: bool = True
    _close: bool = False
    _arm_tried: dict[int, float] = field(default_factory=dict)
    _land_sent: dict[int, float] = field(default_factory=dict)
    _outside: set[int] = field(default_factory=set)
    _idle_due: float = -np.inf
    _stream_from: float | None = None
    _to_arm: set[int] = field(default_factory=set)
    _late: bool = False
    _goto_from: np.ndarray | None = None  # (3, N) where each vehicle stood when GOTO began
    _goto_since: float | None = None
    _within_since: dict[int, float] = field(default_factory=dict)  # slot -> entered tolerance
    _arrived: set[int] = field(default_factory=set)
    _p_used: np.ndarray | None = None  # the formation tick's positions, as the law used them

    @classmethod
    def for_mission(cls, mission: Mission, fleet: Fleet, config: Config | None = None) -> Sequence:
        """The sequence of ``mission`` over ``fleet``: its law, limits, airframe and duration."""
        v = mission.vehicle
        return cls(
            fleet,
            Formation(mission),
            SafetyLimits.from_mission(mission.limits),
            v.mass_kg,
            v.gravity_mps2,
            mission.duration_s,
            config or Config(),
        )

    def warm_up(self) -> None:
        """Run the law and the safety layer once on the initial positions, so numba compiles
        them (seconds on a cold cache) before any link opens: compiled in the first formation
        tick they would stall the event loop past PX4's offboard-loss timeout."""
        p = np.ascontiguousarray(self.fleet.initial_positions.T, dtype=float)
        zero = np.zeros_like(p)
        active = np.ones(self.fleet.n, dtype=np.bool_)
        cmd = self.formation.commands(0.0, p, zero, zero, active)
        setpoints.make_safe(cmd.accel, p, zero, active, self.g, self.limits)
        self.formation.reset()

    # ------------------------------------------------------------------ control
    def abort(self, now: float, reason: str = "interrupted") -> None:
        """Ctrl-C: land everyone from any airborne step; stop before arming otherwise."""
        if self.aborted or self.phase in (Phase.LAND, Phase.DONE, Phase.FAILED):
            return
        self.aborted = True
        self._say(f"{reason}: landing all vehicles")
        if self.phase in AIRBORNE:
            self._land(now)
        else:
            self._enter(Phase.DONE, now)

    @property
    def finished(self) -> bool:
        return self.phase in (Phase.DONE, Phase.FAILED)

    def _say(self, text: str) -> None:
        self.messages.append(text)

    def _enter(self, phase: Phase, now: float) -> None:
        self.phase, self.phase_since = phase, now
        self._say(f"step {phase.value}")

    def _fail(self, now: float, text: str) -> None:
        self.failure = text
        self._say(f"FAILED: {text}")
        if self.phase in AIRBORNE:
            self._land(now)
        else:
            self._enter(Phase.FAILED, now)

    def _land(self, now: float) -> None:
        """NAV_LAND to every vehicle still ours, armed or not (PX4 accepts it disarmed too):
        an ARM may have been accepted before its heartbeat says so."""
        for vehicle in self.fleet.vehicles:
            if not vehicle.released:
                vehicle.land(now)
                self._land_sent[vehicle.sysid] = now
        self._enter(Phase.LAND, now)

    def _elapsed(self, now: float) -> float:
        if self.phase_since is None:
            self.phase_since = now
        return now - self.phase_since

    # ------------------------------------------------------------------ the tick
    def tick(self, now: float) -> Tick:
        """Advance the sequence to ``now`` and queue every vehicle's messages for this tick."""
        for vehicle in self.fleet.vehicles:
            vehicle.poll(now)
        state = self.fleet.state(now)
        n = self.fleet.n
        target: np.ndarray | None = None
        accel: np.ndarray | None = None
        formation_t: float | None = None
        sent = np.zeros(n, dtype=bool)
        elapsed = self._elapsed(now)
        phase = self.phase

        if phase == Phase.CONNECT:
            self._connect(now, elapsed)
        elif phase == Phase.STREAM:
            sent = self._idle_all(now, state)
            if self._stream_from is None and sent.any():
                self._stream_from = now
            if self._stream_from is not None and now - self._stream_from >= self.config.stream_s:
                if not self.config.arm:
                    self._say("--no-arm: setpoint stream checked, not switching mode or arming")
                    self._enter(Phase.DONE, now)
                else:
                    for vehicle in self.fleet.vehicles:
                        vehicle.set_mode(px4.Px4Mode.OFFBOARD, now)
                    self._enter(Phase.OFFBOARD, now)
        elif phase == Phase.OFFBOARD:
            sent = self._idle_all(now, state)
            self._await_all(
                now,
                elapsed,
                self.fleet.vehicles,
                lambda v: v.in_offboard,
                self.config.mode_timeout_s,
                "did not enter OFFBOARD",
                self._start_arming,
            )
        elif phase == Phase.ARM:
            if self._late:  # the airborne vehicles hold their initial positions meanwhile
                target, accel, sent = self._goto(now, state)
            else:
                sent = self._idle_all(now, state)
            arming = [v for v in self.fleet.vehicles if v.sysid in self._to_arm]
            for vehicle in arming:
                rejected = vehicle.ack(ARM_DISARM) == px4.AckResult.TEMPORARILY_REJECTED
                due = now - self._arm_tried.get(vehicle.sysid, now) >= ARM_RETRY_S
                if rejected and due and not vehicle.armed:
                    self._arm_tried[vehicle.sysid] = now
                    vehicle.arm(now)  # PX4 refuses until its health settles; retry
            self._await_all(
                now,
                elapsed,
                arming,
                lambda v: v.armed,
                self.config.arm_timeout_s,
                "did not arm",
                self._start_formation if self._late else self._start_goto,
            )
        elif phase == Phase.GOTO:
            if self._goto_arrived(now, elapsed, state):
                waiting = self._waiting_on_ground()
                if waiting:
                    target, accel, sent = self._goto(now, state)
                    self._arm(now, waiting, late=True)
                else:
                    self._start_formation(now)
                    phase = Phase.FORMATION
            elif self.phase == Phase.GOTO:
                target, accel, sent = self._goto(now, state)
        if phase == Phase.FORMATION:
            formation_t = now - (now if self.formation_t0 is None else self.formation_t0)
            target, accel, sent = self._fly_formation(now, formation_t, state)
        elif phase == Phase.LAND:
            self._landing(now, elapsed)

        active = state.fresh & np.array([v is not None and v.commanded for v in self.fleet.slots])
        p = self._p_used if phase == Phase.FORMATION and self._p_used is not None else state.p
        self._p_used = None
        return Tick(now, phase, formation_t, p, state.v, target, accel, active, sent)

    # ------------------------------------------------------------------ steps
    def _missing(self, vehicle: Vehicle | None, slot: int, now: float) -> str | None:
        if vehicle is None:
            return f"slot {slot}: no autopilot heartbeat (discovery)"
        name = f"vehicle {vehicle.sysid} (slot {slot})"
        if vehicle.heartbeat_at is None:
            return f"{name}: no HEARTBEAT"
        if not vehicle.prearm_ok:
            return f"{name}: pre-arm checks not passing (SYS_STATUS PREARM_CHECK clear)"
        if not vehicle.has_state() or vehicle.stale:
            return f"{name}: no LOCAL_POSITION_NED / ATTITUDE stream"
        if self.config.command == "attitude" and vehicle.hover_thrust is None:
            return f"{name}: MPC_THR_HOVER not read (PARAM_VALUE)"
        if vehicle.armed:
            return f"{name}: already armed ({vehicle.mode}); land and disarm it first"
        return None

    def _connect(self, now: float, elapsed: float) -> None:
        missing = [self._missing(v, k, now) for k, v in enumerate(self.fleet.slots)]
        blockers = [m for m in missing if m is not None]
        if not blockers:
            if self._ready_at is None:
                self._ready_at = now
            have_origins = all(v.origin is not None for v in self.fleet.vehicles)
            if have_origins or now - self._ready_at >= self.config.origin_wait_s:
                source = self.fleet.place(self.config.use_geodetic and have_origins)
                if source == "mission":
                    self._say("shared frame from the mission's initial positions (no origins)")
                else:
                    self._say("shared frame from the vehicles' geodetic origins")
                self._enter(Phase.STREAM, now)
            return
        if elapsed >= self.config.connect_timeout_s:
            self._fail(now, f"connect: {'; '.join(blockers)} after {elapsed:.0f} s")

    def _await_all(
        self,
        now: float,
        elapsed: float,
        vehicles: list[Vehicle],
        done: Callable[[Vehicle], bool],
        timeout: float,
        what: str,
        then: Callable[[float], None],
    ) -> None:
        late = [v for v in vehicles if not done(v)]
        if not late:
            then(now)
            return
        refused = [v for v in late if _refused(v)]
        if refused or elapsed >= timeout:
            v = (refused or late)[0]
            detail = _ack_detail(v)
            self._fail(
                now,
                f"{self.phase.value}: vehicle {v.sysid} (slot {v.slot}) {what} within "
                f"{timeout:g} s ({v.mode}{detail})",
            )

    def _start_arming(self, now: float) -> None:
        """Arm the vehicles that fly to their initial positions; those that start the formation
        on the ground are armed after GOTO (PX4 disarms a vehicle left armed on the ground for
        COM_DISARM_PRFLT, 10 s). With no one to fly there, arm everyone now."""
        on_ground = self.fleet.initial_positions[:, 2] < GROUND_HEIGHT_M
        first = [v for v in self.fleet.vehicles if not on_ground[v.slot]]
        self._arm(now, first if first else self.fleet.vehicles, late=False)

    def _arm(self, now: float, vehicles: list[Vehicle], late: bool) -> None:
        self._to_arm = {v.sysid for v in vehicles}
        self._late = late
        for vehicle in vehicles:
            self._arm_tried[vehicle.sysid] = now
            vehicle.arm(now)
        self._enter(Phase.ARM, now)

    def _waiting_on_ground(self) -> list[Vehicle]:
        """Vehicles in OFFBOARD, not yet armed, that were left on the ground for later."""
        return [
            v for v in self.fleet.vehicles if not v.armed and not v.released and not v.commanded
        ]

    def _start_goto(self, now: float) -> None:
        for vehicle in self.fleet.vehicles:
            vehicle.commanded = vehicle.sysid in self._to_arm
        self._enter(Phase.GOTO, now)

    def _start_formation(self, now: float) -> None:
        """Everyone armed and in place: the formation clock starts at 0 on this very tick."""
        for vehicle in self.fleet.vehicles:
            if vehicle.armed and not vehicle.released:
                vehicle.commanded = True
        self.formation_t0 = now
        self._enter(Phase.FORMATION, now)

    def _idle_all(self, now: float, state: FleetState) -> np.ndarray:
        """Ground-idle setpoints to every vehicle at IDLE_RATE_HZ (on the ground nothing needs
        50 Hz; PX4 only wants the stream above 2 Hz to allow and keep OFFBOARD)."""
        n = self.fleet.n
        if now < self._idle_due:
            return np.zeros(n, dtype=bool)
        # Due times on a fixed grid (never earlier than one period from now minus a tick).
        self._idle_due = max(self._idle_due + 1.0 / IDLE_RATE_HZ, now)
        accel = np.tile(setpoints.ground_idle_accel(self.g)[:, None], (1, n))
        eta = np.where(np.isfinite(state.eta), state.eta, 0.0)
        return self._send(now, accel, np.zeros((3, n)), eta, None, np.ones(n, dtype=bool))

    def _goto_arrived(self, now: float, elapsed: float, state: FleetState) -> bool:
        """True once every commanded airborne vehicle has arrived: within the tolerance of its
        initial position for the dwell time. Arrival is per vehicle and kept (a vehicle that
        wanders out again is not waited for twice) unless it strays beyond twice the
        tolerance."""
        goal = self.fleet.initial_positions.T
        dist = np.linalg.norm(goal - state.p, axis=0)
        tol = self.config.goto_tolerance_m
        for k in range(self.fleet.n):
            near = bool(state.fresh[k] and dist[k] < tol)
            if near:
                self._within_since.setdefault(k, now)
                if now - self._within_since[k] >= self.config.goto_dwell_s:
                    self._arrived.add(k)
            else:
                self._within_since.pop(k, None)
                if not dist[k] < 2.0 * tol:
                    self._arrived.discard(k)
        arrived = (goal[2] < GROUND_HEIGHT_M) | np.isin(
            np.arange(self.fleet.n), list(self._arrived)
        )
        flying = np.array([v is not None and v.commanded for v in self.fleet.slots])
        if not flying.any():
            self._fail(now, "goto: no vehicle left under GCS control")
        elif np.all(arrived | ~flying):
            return True
        elif elapsed >= self.config.goto_timeout_s:
            k = int(np.argmax(np.where(flying & ~arrived, dist, -1.0)))
            vehicle = self.fleet.slots[k]
            assert vehicle is not None
            self._fail(
                now,
                f"goto: vehicle {vehicle.sysid} (slot {k}) still {dist[k]:.2f} m from its "
                f"initial position after {elapsed:.0f} s",
            )
        return False

    def _goto(self, now: float, state: FleetState) -> _Out:
        """Position setpoints on a ramp to the initial positions, flown by PX4's own position
        controller; vehicles starting on the ground idle there (acceleration setpoints)."""
        goal = self.fleet.initial_positions.T
        if self._goto_from is None or self._goto_since is None:
            self._goto_from = np.where(np.isfinite(state.p), state.p, goal)
            self._goto_since = now
        carrot, velocity = setpoints.ramp(
            self._goto_from, goal, now - self._goto_since, self.config.goto_speed_mps
        )
        on_ground = goal[2] < GROUND_HEIGHT_M
        # Those left on the ground for later keep the setpoint stream PX4 needs to arm them.
        waiting = np.zeros(self.fleet.n, dtype=bool)
        waiting[[v.slot for v in self._waiting_on_ground()]] = True
        idle = (on_ground & self._commandable(state)) | (waiting & state.fresh)
        flying = self._commandable(state) & ~on_ground
        accel = np.tile(setpoints.ground_idle_accel(self.g)[:, None], (1, self.fleet.n))
        eta = np.where(np.isfinite(state.eta), state.eta, 0.0)
        sent = self._send(now, accel, np.zeros_like(accel), eta, None, idle)
        yaw_enu = np.array([[0.0, 0.0, self.formation.setup.law.psi_d]])
        yaw = np.full(self.fleet.n, frames.euler_enu_ned(yaw_enu)[0, 2])
        for k, vehicle in enumerate(self.fleet.slots):
            if vehicle is not None and flying[k]:
                local = placement.to_local(carrot[:, k : k + 1], self.fleet.offsets[:, k : k + 1])
                vel = frames.enu_ned(velocity[:, k : k + 1].T)[0]
                vehicle.send(
                    setpoints.position_setpoint(
                        vehicle.sysid, int(now * 1000) & 0xFFFFFFFF, local[:, 0], vel, yaw[k]
                    )
                )
                sent[k] = True
        return goal, None, sent

    def _fly_formation(self, now: float, t: float, state: FleetState) -> _Out:
        active = self._commandable(state)
        if not active.any():
            self._fail(now, "formation: no vehicle left under GCS control")
            return None, None, np.zeros(self.fleet.n, dtype=bool)
        p = np.where(np.isfinite(state.p), state.p, 0.0)
        v = np.where(np.isfinite(state.v), state.v, 0.0)
        eta = np.where(np.isfinite(state.eta), state.eta, 0.0)
        cmd = self.formation.commands(t, p, v, eta, active, state.sampled_at, now)
        if cmd.spanning_tree != self._tree:
            self._tree = cmd.spanning_tree
            self._say(
                "graph of the active vehicles has a spanning tree again"
                if cmd.spanning_tree
                else "WARNING: graph of the active vehicles has no directed spanning tree"
            )
        accel, sent = self._safe_send(now, cmd.accel, state, active, cmd)
        self.formation.sent(accel)
        # The report measures what the law measured: the states brought to this tick's time.
        self._p_used = np.where(active, cmd.position, state.p)
        if t >= self.duration_s:
            self._say(f"formation phase complete after {t:.1f} s")
            self._land(now)
        return cmd.desired_position, accel, sent

    def _landing(self, now: float, elapsed: float) -> None:
        landing = [
            v
            for v in self.fleet.vehicles
            if not v.released
            and v.sysid in self._land_sent
            # Disarmed only counts from a heartbeat newer than our NAV_LAND.
            and (v.armed or (v.heartbeat_at or -1.0) <= self._land_sent[v.sysid])
        ]
        if not landing:
            self._enter(Phase.FAILED if self.failure else Phase.DONE, now)
        elif elapsed >= self.config.land_timeout_s:
            v = landing[0]
            self.failure = (
                f"land: vehicle {v.sysid} (slot {v.slot}) still armed after {elapsed:.0f} s "
                f"({v.mode}, landed state {v.landed_state.name if v.landed_state else '?'})"
            )
            self._say(f"FAILED: {self.failure}")
            self._enter(Phase.FAILED, now)

    # ------------------------------------------------------------------ sending
    @staticmethod
    def _state_age(vehicle: Vehicle | None, now: float) -> float:
        if vehicle is None or vehicle.position_at is None or vehicle.attitude_at is None:
            return np.inf
        return now - min(vehicle.position_at, vehicle.attitude_at)

    def _commanded(self) -> np.ndarray:
        return np.array([v is not None and v.commanded for v in self.fleet.slots])

    def _commandable(self, state: FleetState) -> np.ndarray:
        """Commanded vehicles with a fresh state: the ones in the graph this tick."""
        return self._commanded() & state.fresh

    def _safe_send(
        self,
        now: float,
        accel: np.ndarray,
        state: FleetState,
        active: np.ndarray,
        cmd: Commands | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        p = np.where(np.isfinite(state.p), state.p, 0.0)
        v = np.where(np.isfinite(state.v), state.v, 0.0)
        safe = setpoints.make_safe(accel, p, v, active, self.g, self.limits)
        close = bool((safe.too_close & active).any())
        if close != self._close:
            self._close = close
            self._say(
                f"SEPARATION ALARM: {safe.min_distance_m:.2f} m < "
                f"{self.limits.min_separation_m:g} m"
                + (" (holding)" if self.limits.hold_on_separation else "")
                if close
                else "separation restored"
            )
        outside = set(np.flatnonzero(safe.outside_fence & active).tolist())
        for k in sorted(outside - self._outside):
            self._say(f"GEOFENCE: slot {k} outside the box, pulling it back")
        for k in sorted(self._outside - outside):
            self._say(f"GEOFENCE: slot {k} back inside the box")
        self._outside = outside
        # A commanded vehicle whose state just went stale is out of the graph but not dropped at
        # once: for BLIND_BRAKE_S it brakes on its last known velocity (a = -k_d v), which rides
        # out a short telemetry gap. Then it gets nothing, and PX4's own offboard-loss failsafe
        # takes it COM_OF_LOSS_T later: flying it blind any longer is worse.
        blind = self._commanded() & ~state.fresh & np.isfinite(state.v).all(axis=0)
        blind &= np.array([self._state_age(v, now) <= BLIND_BRAKE_S for v in self.fleet.slots])
        limited = safe.accel.copy()
        limited[:, blind] = setpoints.limit_thrust_vector(
            -setpoints.BRAKE_KD * v[:, blind], self.g, self.limits
        )
        active = active | blind
        if cmd is not None:
            use_law = ~safe.changed
            attitude = np.where(use_law, cmd.attitude, np.nan)
            thrust = np.where(use_law, cmd.thrust_n, np.nan)
            psi = cmd.attitude[2]
        else:
            attitude, thrust = None, None
            psi = np.where(np.isfinite(state.eta[2]), state.eta[2], 0.0)
        if attitude is not None and thrust is not None:
            attitude[:, blind], thrust[blind] = np.nan, np.nan
        inv_att, inv_thrust = setpoints.accel_to_attitude(limited, psi, self.mass, self.g)
        if attitude is not None and thrust is not None:
            inv_att = np.where(np.isfinite(attitude), attitude, inv_att)
            inv_thrust = np.where(np.isfinite(thrust), thrust, inv_thrust)
        sent = self._send(now, limited, v, inv_att, inv_thrust, active)
        return limited, sent

    def _send(
        self,
        now: float,
        accel: np.ndarray,
        velocity: np.ndarray,
        attitude: np.ndarray,
        thrust: np.ndarray | None,
        mask: np.ndarray,
    ) -> np.ndarray:
        """Encode and queue one setpoint per vehicle in ``mask``; returns who got one."""
        if thrust is None:
            attitude, thrust = setpoints.accel_to_attitude(accel, attitude[2], self.mass, self.g)
        sent = np.array([v is not None for v in self.fleet.slots]) & mask
        chosen = [v for v, m in zip(self.fleet.slots, sent, strict=True) if v is not None and m]
        default_hover = px4.PARAM_DEFAULTS["MPC_THR_HOVER"][1]
        hover = np.array([v.hover_thrust or default_hover for v in chosen])
        messages = setpoints.encode(
            self.config.command,
            [v.sysid for v in chosen],
            int(now * 1000) & 0xFFFFFFFF,
            accel[:, sent],
            velocity[:, sent],
            attitude[:, sent],
            np.asarray(thrust)[sent],
            self.mass,
            self.g,
            hover,
        )
        for vehicle, msg in zip(chosen, messages, strict=True):
            vehicle.send(msg)
        return sent


def _refused(vehicle: Vehicle) -> bool:
    """A final refusal (DENIED, UNSUPPORTED, FAILED) of mode change or arming."""
    for command in (DO_SET_MODE, ARM_DISARM):
        result = vehicle.ack(command)
        if result is not None and result not in (
            px4.AckResult.ACCEPTED,
            px4.AckResult.TEMPORARILY_REJECTED,
            px4.AckResult.IN_PROGRESS,
        ):
            return True
    return False


def _ack_detail(vehicle: Vehicle) -> str:
    parts = []
    for command, label in ((DO_SET_MODE, "DO_SET_MODE"), (ARM_DISARM, "ARM")):
        result = vehicle.ack(command)
        if result is not None:
            parts.append(f"{label} {result.name}")
    texts = [t for _, sev, t in vehicle.statustexts[-3:] if sev <= 4]
    if texts:
        parts.append(f"says {texts[-1]!r}")
    return "".join(f", {p}" for p in parts) if parts else ""
