"""The flight sequence as a sans-I/O state machine, one :meth:`Sequence.tick` per control tick.

Every phase has its own small handler: ``_enter_PHASE`` (what is sent once, on entry) and
``_tick_PHASE`` (what one control tick does; it returns the :class:`Event` that ends the phase,
if one happened). Which event leads where is :data:`TRANSITIONS`, the one place that says so:

CONNECT        every vehicle's heartbeat, pre-arm health (SYS_STATUS PREARM_CHECK), position
               and attitude, hover thrust (attitude command), geodetic origin (or the
               mission's offsets)
STREAM         ground-idle setpoints (20 Hz) for at least ``stream_s`` (PX4 refuses to arm in
               OFFBOARD until setpoints arrive, FACTS.md); ``--no-arm`` ends here
OFFBOARD       DO_SET_MODE(1, 6) to all, until every heartbeat says OFFBOARD
ARM            ARM (400, p1 = 1), retried while PX4 answers TEMPORARILY_REJECTED, to the
               vehicles that fly to their initial positions (to all if all start on the ground)
GOTO           each airborne vehicle flies to its initial position (Tables 3-5) under PX4's
               own position controller: position setpoints in its local frame, moving from
               where it stood towards the goal at ``goto_speed_mps`` (PX4 would otherwise fly a
               step at MPC_XY_VEL_MAX). It has arrived once it stays within
               ``goto_tolerance_m`` for ``goto_dwell_s`` (an estimate wanders 0.2-0.3 m,
               FACTS.md: no all-at-once box; the formation law closes what is left); vehicles
               whose initial height is ~0 stay on the ground, disarmed, on the setpoint stream
ARM_ON_GROUND  only if some stayed on the ground: arm those now (PX4 disarms a vehicle armed on
               the ground for COM_DISARM_PRFLT without taking off); the others hold
FORMATION      the formation law at ``rate_hz`` for the mission's duration; the formation
               clock starts at 0 on the tick the phase is entered, which flies it
               (:data:`FLIES_ON_ENTRY`)
LAND           NAV_LAND to every vehicle still ours, until each is disarmed or lost
DONE / FAILED

Every step has a timeout; a failure names the vehicle and the step (:attr:`Sequence.failure`)
and lands whoever may be armed. :meth:`Sequence.abort` (Ctrl-C) lands everyone from any
airborne step. A vehicle whose link is lost is given up in every step, landing included: once
every vehicle is landed or lost the sequence ends, naming the lost ones. The safety layer is
:class:`gcs.setpoints.Guard`; every tick's setpoints are one batch for the fleet
(:class:`gcs.mavlink.packer.Batch`, queued in :attr:`Sequence.outbox`, taken by
:meth:`Sequence.drain`), and every row passes :func:`gcs.setpoints.refusals` last: a refused one
is replaced by :func:`gcs.setpoints.hold`, and a vehicle refused for ``refused_land_s`` on end
is landed. Everything else a vehicle is sent goes through its own outbox
(:meth:`gcs.vehicle.Vehicle.drain`).

:meth:`Sequence.verdict` says how the flight went: ``ok`` only when every vehicle stayed
commanded and inside the fence, no setpoint was refused, and all ended landed and disarmed;
``degraded`` when the formation flew to its end but not so; ``failed`` otherwise, each with the
reasons per vehicle.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs import inputs, placement, setpoints
from gcs.core import frames
from gcs.core.formation import Formation
from gcs.core.mission import Mission
from gcs.fleet import Fleet, FleetState
from gcs.mavlink import px4
from gcs.mavlink.packer import Batch
from gcs.setpoints import CommandKind, Guard, SafetyLimits
from gcs.vehicle import Vehicle


class Phase(enum.Enum):
    CONNECT = "connect"
    STREAM = "stream"
    OFFBOARD = "offboard"
    ARM = "arm"
    GOTO = "goto"
    ARM_ON_GROUND = "arm-on-ground"
    FORMATION = "formation"
    LAND = "land"
    DONE = "done"
    FAILED = "failed"


class Event(enum.Enum):
    READY = "every vehicle connected, the shared frame placed"
    STREAMED = "setpoints streamed for stream_s"
    CHECKED = "setpoints streamed, --no-arm"
    IN_OFFBOARD = "every vehicle in OFFBOARD"
    ARMED = "every vehicle to arm armed"
    ARRIVED = "every airborne vehicle at its initial position"
    ARRIVED_SOME_ON_GROUND = "arrived, and some wait on the ground to be armed"
    FLOWN = "the formation's duration flown"
    LANDED = "every vehicle disarmed or lost"
    FAIL = "a step failed (Sequence.failure says which)"
    ABORT = "Ctrl-C"


AIRBORNE = frozenset({Phase.OFFBOARD, Phase.ARM, Phase.GOTO, Phase.ARM_ON_GROUND, Phase.FORMATION})

# The state machine: (phase, event) -> next phase. A failure or Ctrl-C lands everyone from an
# airborne phase; before that a failure ends the flight, Ctrl-C ends it without a failure.
TRANSITIONS: dict[tuple[Phase, Event], Phase] = {
    (Phase.CONNECT, Event.READY): Phase.STREAM,
    (Phase.STREAM, Event.STREAMED): Phase.OFFBOARD,
    (Phase.STREAM, Event.CHECKED): Phase.DONE,
    (Phase.OFFBOARD, Event.IN_OFFBOARD): Phase.ARM,
    (Phase.ARM, Event.ARMED): Phase.GOTO,
    (Phase.GOTO, Event.ARRIVED): Phase.FORMATION,
    (Phase.GOTO, Event.ARRIVED_SOME_ON_GROUND): Phase.ARM_ON_GROUND,
    (Phase.ARM_ON_GROUND, Event.ARMED): Phase.FORMATION,
    (Phase.FORMATION, Event.FLOWN): Phase.LAND,
    (Phase.LAND, Event.LANDED): Phase.DONE,
    (Phase.LAND, Event.FAIL): Phase.FAILED,
    **{(p, Event.FAIL): Phase.LAND for p in AIRBORNE},
    **{(p, Event.ABORT): Phase.LAND for p in AIRBORNE},
    **{(p, Event.FAIL): Phase.FAILED for p in (Phase.CONNECT, Phase.STREAM)},
    **{(p, Event.ABORT): Phase.DONE for p in (Phase.CONNECT, Phase.STREAM)},
}
FINAL = frozenset({Phase.DONE, Phase.FAILED})
# Phases whose first tick runs on the tick that enters them (the formation clock starts at 0 on
# the tick the last vehicle arrived).
FLIES_ON_ENTRY = frozenset({Phase.FORMATION})

Outcome = Literal["ok", "degraded", "failed", "aborted"]

DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
# Initial heights below this stay on the ground during GOTO ("initial z ~ 0").
GROUND_HEIGHT_M = 0.2
ARM_RETRY_S = 0.5
# Setpoint rate on the ground before take-off (MAVSDK streams at 20 Hz).
IDLE_RATE_HZ = 20.0
# Seconds for every vehicle to connect (heartbeat, state, parameters); gcs fly --connect-timeout.
CONNECT_STEP_TIMEOUT_S = 30.0
# How long a vehicle whose state went stale is still sent a brake setpoint (state age, s).
BLIND_BRAKE_S = 1.0


@dataclass(frozen=True)
class Config:
    """Timeouts (s of the GCS clock) and choices of one flight."""

    command: CommandKind = "acceleration"
    arm: bool = True
    connect_timeout_s: float = CONNECT_STEP_TIMEOUT_S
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
    refused_land_s: float = 0.5
    idle_rate_hz: float = IDLE_RATE_HZ  # lower on a slow link


class Out(NamedTuple):
    """What one tick's phase sent: target positions, accelerations, who got a setpoint."""

    target: np.ndarray | None
    accel: np.ndarray | None
    sent: np.ndarray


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


Step = tuple[Event | None, Out]


@dataclass
class Sequence:
    """Drives a :class:`Fleet` from connection to landing with a :class:`Formation`."""

    fleet: Fleet
    formation: Formation
    guard: Guard
    duration_s: float
    config: Config = field(default_factory=Config)

    phase: Phase = Phase.CONNECT
    phase_since: float | None = None
    formation_t0: float | None = None
    failure: str | None = None
    aborted: bool = False
    completed: bool = False  # the formation phase ran its whole duration
    messages: list[str] = field(default_factory=list)
    outbox: list[Batch] = field(default_factory=list)  # setpoints to send (drain)
    refused: dict[int, dict[str, int]] = field(default_factory=dict)  # sysid -> kind -> count
    # CONNECT: when every vehicle was first ready (the origins get origin_wait_s more).
    _ready_at: float | None = None
    # STREAM: when the first setpoint went out; every phase on the ground: the next idle one.
    _stream_from: float | None = None
    _idle_due: float = -np.inf
    # ARM, ARM_ON_GROUND: who is being armed, and when each was last asked.
    _to_arm: set[int] = field(default_factory=set)
    _arm_tried: dict[int, float] = field(default_factory=dict)
    # GOTO: where each vehicle stood when it began, since when each is within the tolerance,
    # who has arrived.
    _goto_from: np.ndarray | None = None
    _goto_since: float | None = None
    _within_since: dict[int, float] = field(default_factory=dict)  # slot -> entered tolerance
    _arrived: set[int] = field(default_factory=set)
    # FORMATION: whether the active graph had a spanning tree; this tick's formation time and
    # the positions the law used, once it flew.
    _tree: bool = True
    _flown: tuple[float, np.ndarray] | None = None
    # LAND and the refusals: when each vehicle was told to land, since when each is refused.
    _land_sent: dict[int, float] = field(default_factory=dict)
    _refused_since: dict[int, float] = field(default_factory=dict)

    @classmethod
    def for_mission(cls, mission: Mission, fleet: Fleet, config: Config | None = None) -> Sequence:
        """The sequence of ``mission`` over ``fleet``: its law, limits, airframe and duration."""
        v = mission.vehicle
        guard = Guard(SafetyLimits.from_mission(mission.limits), v.mass_kg, v.gravity_mps2)
        return cls(fleet, Formation(mission), guard, mission.duration_s, config or Config())

    @property
    def g(self) -> float:
        return self.guard.g

    @property
    def finished(self) -> bool:
        return self.phase in FINAL

    def warm_up(self) -> None:
        """Run the law, the safety layer, the thrust inversion and the last check once on the
        initial positions, and the state table's burst writer on nothing, so numba compiles
        them (seconds on a cold cache) before any link opens: compiled in the first setpoint or
        formation tick they would stall the event loop past PX4's offboard-loss timeout."""
        n = self.fleet.n
        p = np.ascontiguousarray(self.fleet.initial_positions.T, dtype=float)
        zero = np.zeros_like(p)
        active = np.ones(n, dtype=np.bool_)
        cmd = self.formation.commands(0.0, p, zero, zero, active, np.zeros(n), 0.0)
        self.guard.apply(cmd.accel, p, zero, active, ~active, None, np.zeros(n))
        self.guard.close, self.guard.outside, self.guard.breached = False, set(), set()
        for kind in ("attitude", "acceleration"):  # the last check, of both messages
            setpoints.refusals(setpoints.hold(kind, list(range(1, n + 1)), 0, 0.5))
        self.formation.reset()
        self.fleet.states.warm_up()

    # ------------------------------------------------------------------ the machine
    def tick(self, now: float) -> Tick:
        """Advance the sequence to ``now`` and queue every vehicle's messages for this tick."""
        if self.fleet.command_budget is not None:
            self.fleet.command_budget.refill()  # the commands held back go first, in slot order
        self.fleet.poll(now)
        state = self.fleet.state(now)
        if self.phase_since is None:
            self.phase_since = now
        ran = self.phase  # the tick is reported under the phase that ran it
        event, out = self._step(now, state)
        if event is not None:
            self._transition(event, now)
            if self.phase in FLIES_ON_ENTRY:
                event, out = self._step(now, state)
                if event is not None:
                    self._transition(event, now)
        # A tick that flew the formation is a formation tick, even the one that ends it.
        flown, self._flown = self._flown, None
        phase = ran if flown is None else Phase.FORMATION
        formation_t, p = (None, state.p) if flown is None else flown
        active = state.fresh & self._commanded()
        return Tick(now, phase, formation_t, p, state.v, out.target, out.accel, active, out.sent)

    def _step(self, now: float, state: FleetState) -> Step:
        handler: Callable[[float, float, FleetState], Step] = getattr(
            self, f"_tick_{self.phase.name.lower()}"
        )
        assert self.phase_since is not None
        return handler(now, now - self.phase_since, state)

    def _transition(self, event: Event, now: float) -> None:
        """Leave the phase on ``event`` (TRANSITIONS) and enter the next one."""
        self.phase = TRANSITIONS[(self.phase, event)]
        self.phase_since = now
        self._say(f"step {self.phase.value}")
        enter = getattr(self, f"_enter_{self.phase.name.lower()}", None)
        if enter is not None:
            enter(now)

    def abort(self, now: float, reason: str = "interrupted") -> None:
        """Ctrl-C: land everyone from any airborne step; stop before arming otherwise."""
        if self.aborted or self.phase in (Phase.LAND, *FINAL):
            return
        self.aborted = True
        self._say(f"{reason}: landing all vehicles")
        self._transition(Event.ABORT, now)

    def _fail(self, text: str) -> Event:
        self.failure = text
        self._say(f"FAILED: {text}")
        return Event.FAIL

    def _say(self, text: str) -> None:
        self.messages.append(text)

    def _nothing(self) -> Out:
        return Out(None, None, np.zeros(self.fleet.n, dtype=bool))

    # ------------------------------------------------------------------ CONNECT
    def _tick_connect(self, now: float, elapsed: float, state: FleetState) -> Step:
        missing = [self._missing(v, k) for k, v in enumerate(self.fleet.slots)]
        blockers = [m for m in missing if m is not None]
        if blockers:
            if elapsed >= self.config.connect_timeout_s:
                after = self.config.connect_timeout_s
                return self._fail(f"connect: {'; '.join(blockers)} after {after:g} s"), (
                    self._nothing()
                )
            return None, self._nothing()
        if self._ready_at is None:
            self._ready_at = now
        have_origins = all(v.origin is not None for v in self.fleet.vehicles)
        if not have_origins and now - self._ready_at < self.config.origin_wait_s:
            return None, self._nothing()
        source = self.fleet.place(self.config.use_geodetic and have_origins)
        if source == "mission":
            self._say("shared frame from the mission's initial positions (no origins)")
        else:
            self._say("shared frame from the vehicles' geodetic origins")
        return Event.READY, self._nothing()

    def _missing(self, vehicle: Vehicle | None, slot: int) -> str | None:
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

    # ------------------------------------------------------------------ STREAM, OFFBOARD
    def _tick_stream(self, now: float, elapsed: float, state: FleetState) -> Step:
        out = self._idle_all(now, state)
        if self._stream_from is None and out.sent.any():
            self._stream_from = now
        if self._stream_from is None or now - self._stream_from < self.config.stream_s:
            return None, out
        if not self.config.arm:
            self._say("--no-arm: setpoint stream checked, not switching mode or arming")
            return Event.CHECKED, out
        return Event.STREAMED, out

    def _enter_offboard(self, now: float) -> None:
        for vehicle in self.fleet.vehicles:
            vehicle.set_mode(px4.Px4Mode.OFFBOARD, now)

    def _tick_offboard(self, now: float, elapsed: float, state: FleetState) -> Step:
        out = self._idle_all(now, state)
        event = self._await_all(
            elapsed,
            self.fleet.vehicles,
            lambda v: v.in_offboard,
            self.config.mode_timeout_s,
            "did not enter OFFBOARD",
            Event.IN_OFFBOARD,
        )
        return event, out

    # ------------------------------------------------------------------ ARM, ARM_ON_GROUND
    def _enter_arm(self, now: float) -> None:
        """Arm the vehicles that fly to their initial positions; those that start the formation
        on the ground are armed after GOTO (PX4 disarms a vehicle left armed on the ground for
        COM_DISARM_PRFLT, 10 s). With no one to fly there, arm everyone now."""
        on_ground = self.fleet.initial_positions[:, 2] < GROUND_HEIGHT_M
        first = [v for v in self.fleet.vehicles if not on_ground[v.slot]]
        self._arm_all(now, first or self.fleet.vehicles)

    def _tick_arm(self, now: float, elapsed: float, state: FleetState) -> Step:
        return self._arming(now, elapsed), self._idle_all(now, state)

    def _enter_arm_on_ground(self, now: float) -> None:
        self._arm_all(now, self._waiting_on_ground())

    def _tick_arm_on_ground(self, now: float, elapsed: float, state: FleetState) -> Step:
        out = self._goto(now, state)  # the airborne vehicles hold their initial positions
        return self._arming(now, elapsed), out

    def _arm_all(self, now: float, vehicles: list[Vehicle]) -> None:
        self._to_arm = {v.sysid for v in vehicles}
        for vehicle in vehicles:
            self._arm_tried[vehicle.sysid] = now
            vehicle.arm(now)

    def _arming(self, now: float, elapsed: float) -> Event | None:
        """Retry the arming PX4 refused for now (its health settles); ARMED once all are."""
        arming = [v for v in self.fleet.vehicles if v.sysid in self._to_arm]
        for vehicle in arming:
            rejected = vehicle.ack(ARM_DISARM) == px4.AckResult.TEMPORARILY_REJECTED
            due = now - self._arm_tried.get(vehicle.sysid, now) >= ARM_RETRY_S
            if rejected and due and not vehicle.armed:
                self._arm_tried[vehicle.sysid] = now
                vehicle.arm(now)
        return self._await_all(
            elapsed,
            arming,
            lambda v: v.armed,
            self.config.arm_timeout_s,
            "did not arm",
            Event.ARMED,
        )

    def _waiting_on_ground(self) -> list[Vehicle]:
        """Vehicles in OFFBOARD, not yet armed, that were left on the ground for later."""
        return [
            v for v in self.fleet.vehicles if not v.armed and not v.released and not v.commanded
        ]

    def _await_all(
        self,
        elapsed: float,
        vehicles: list[Vehicle],
        done: Callable[[Vehicle], bool],
        timeout: float,
        what: str,
        then: Event,
    ) -> Event | None:
        late = [v for v in vehicles if not done(v)]
        if not late:
            return then
        refused = [v for v in late if _refused(v)]
        if refused or elapsed >= timeout:
            v = (refused or late)[0]
            return self._fail(
                f"{self.phase.value}: vehicle {v.sysid} (slot {v.slot}) {what} within "
                f"{timeout:g} s ({v.mode}{_ack_detail(v)})"
            )
        return None

    # ------------------------------------------------------------------ GOTO
    def _enter_goto(self, now: float) -> None:
        for vehicle in self.fleet.vehicles:
            vehicle.commanded = vehicle.sysid in self._to_arm

    def _tick_goto(self, now: float, elapsed: float, state: FleetState) -> Step:
        event = self._goto_arrived(elapsed, state, now)
        if event in (None, Event.ARRIVED_SOME_ON_GROUND):  # the airborne ones hold meanwhile
            return event, self._goto(now, state)
        return event, self._nothing()

    def _goto_arrived(self, elapsed: float, state: FleetState, now: float) -> Event | None:
        """ARRIVED (or ARRIVED_SOME_ON_GROUND) once every commanded airborne vehicle has
        arrived: within the tolerance of its initial position for the dwell time. Arrival is
        per vehicle and kept (a vehicle that wanders out again is not waited for twice) unless
        it strays beyond twice the tolerance."""
        goal = self.fleet.initial_positions.T
        dist = np.linalg.norm(goal - state.p, axis=0)
        tol = self.config.goto_tolerance_m
        for k in range(self.fleet.n):
            if state.fresh[k] and dist[k] < tol:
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
        flying = self._commanded()
        if not flying.any():
            return self._fail("goto: no vehicle left under GCS control")
        if np.all(arrived | ~flying):
            return Event.ARRIVED_SOME_ON_GROUND if self._waiting_on_ground() else Event.ARRIVED
        if elapsed >= self.config.goto_timeout_s:
            k = int(np.argmax(np.where(flying & ~arrived, dist, -1.0)))
            vehicle = self.fleet.slots[k]
            assert vehicle is not None
            return self._fail(
                f"goto: vehicle {vehicle.sysid} (slot {k}) still {dist[k]:.2f} m from its "
                f"initial position after {elapsed:.0f} s"
            )
        return None

    def _goto(self, now: float, state: FleetState) -> Out:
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
        yaw = frames.euler_enu_ned(yaw_enu)[0, 2]
        fly = [k for k, vehicle in enumerate(self.fleet.slots) if vehicle is not None and flying[k]]
        if fly:
            to = [self.fleet.slots[k] for k in fly]
            local = placement.to_local(carrot[:, fly], self.fleet.offsets[:, fly])
            batch = setpoints.position_setpoints(
                [v.sysid for v in to if v is not None],
                _stamp(now),
                local.T,
                frames.enu_ned(velocity[:, fly].T),
                np.full(len(fly), yaw),
            )
            self._queue(batch, now)
            sent[fly] = True
        return Out(goal, None, sent)

    # ------------------------------------------------------------------ FORMATION
    def _enter_formation(self, now: float) -> None:
        """Everyone armed and in place: the formation clock starts at 0 on this very tick."""
        for vehicle in self.fleet.vehicles:
            if vehicle.armed and not vehicle.released:
                vehicle.commanded = True
        self.formation_t0 = now

    def _tick_formation(self, now: float, elapsed: float, state: FleetState) -> Step:
        t = now - (now if self.formation_t0 is None else self.formation_t0)
        active = self._commandable(state)
        if not active.any():
            return self._fail("formation: no vehicle left under GCS control"), self._nothing()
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
        # A commanded vehicle whose state just went stale is out of the graph but not dropped at
        # once: for BLIND_BRAKE_S it brakes on its last known velocity, which rides out a short
        # telemetry gap. Then it gets nothing, and PX4's own offboard-loss failsafe takes it
        # COM_OF_LOSS_T later: flying it blind any longer is worse.
        commanded = self._commanded()
        blind = commanded & ~state.fresh & np.isfinite(state.v).all(axis=0)
        for k in np.flatnonzero(blind).tolist():
            vehicle = self.fleet.slots[k]
            blind[k] = vehicle is not None and vehicle.state_age(now) <= BLIND_BRAKE_S
        # The vehicles' own limits: never command more tilt than any of them would fly.
        table = self.fleet.param_table()
        flying = commanded if commanded.any() else self._present()
        tilt = np.radians(table["MPC_TILTMAX_AIR"][flying].min())
        margin = table["MPC_THR_XY_MARG"][flying].max()
        guarded = self.guard.apply(
            cmd.accel,
            p,
            v,
            active,
            blind,
            (cmd.attitude, cmd.thrust_n),
            cmd.attitude[2],
            float(tilt),
            margin,
        )
        for alarm in guarded.alarms:
            self._say(alarm)
        sent = self._send(now, guarded.accel, v, guarded.attitude, guarded.thrust_n, guarded.mask)
        self.formation.sent(guarded.accel)
        # The report measures what the law measured: the states brought to this tick's time.
        self._flown = (t, np.where(active, cmd.position, state.p))
        out = Out(cmd.desired_position, guarded.accel, sent)
        if t >= self.duration_s:
            self.completed = True
            self._say(f"formation phase complete after {t:.1f} s")
            return Event.FLOWN, out
        return None, out

    # ------------------------------------------------------------------ LAND
    def _enter_land(self, now: float) -> None:
        """NAV_LAND to every vehicle still ours, armed or not (PX4 accepts it disarmed too):
        an ARM may have been accepted before its heartbeat says so."""
        for vehicle in self.fleet.vehicles:
            if not vehicle.released:
                vehicle.land(now)
                self._land_sent[vehicle.sysid] = now

    def _tick_land(self, now: float, elapsed: float, state: FleetState) -> Step:
        landing = [
            v
            for v in self.fleet.vehicles
            if not v.released
            and not v.lost
            and v.sysid in self._land_sent
            # Disarmed only counts from a heartbeat newer than our NAV_LAND.
            and (v.armed or (v.heartbeat_at or -1.0) <= self._land_sent[v.sysid])
        ]
        if not landing:
            # Lost while landing: nobody knows whether it is down. (One lost earlier was released
            # and never told to land: the others' flight goes on, the outcome says degraded.)
            lost = [v.sysid for v in self.fleet.vehicles if v.lost and v.sysid in self._land_sent]
            if lost and not self.failure:
                plural = "s" if len(lost) > 1 else ""
                self._fail(f"link lost: vehicle{plural} " + ", ".join(map(str, lost)))
            return (Event.FAIL if self.failure else Event.LANDED), self._nothing()
        if elapsed >= self.config.land_timeout_s:
            v = landing[0]
            landed = v.landed_state.name if v.landed_state else "?"
            return self._fail(
                f"land: vehicle {v.sysid} (slot {v.slot}) still armed after {elapsed:.0f} s "
                f"({v.mode}, landed state {landed})"
            ), self._nothing()
        return None, self._nothing()

    def _tick_done(self, now: float, elapsed: float, state: FleetState) -> Step:
        return None, self._nothing()

    _tick_failed = _tick_done

    # ------------------------------------------------------------------ the outcome
    def verdict(self) -> tuple[Outcome, dict[int, list[str]]]:
        """(outcome, reasons per system id) of the flight so far (module docstring)."""
        reasons: dict[int, list[str]] = {}
        for vehicle in self.fleet.vehicles:
            why = []
            if vehicle.lost:
                why.append("link lost")
            elif vehicle.released:
                why.append("left OFFBOARD: no longer commanded")
            if vehicle.slot in self.guard.breached:
                why.append("outside the geofence")
            for kind, count in self.refused.get(vehicle.sysid, {}).items():
                why.append(f"{count} setpoints refused ({kind})")
            if (
                vehicle.armed
                and not vehicle.lost
                and self.config.arm
                and self.phase != Phase.CONNECT
            ):
                why.append(f"still armed ({vehicle.mode})")
            if why:
                reasons[vehicle.sysid] = why
        if self.aborted:
            return "aborted", reasons
        if self.failure or not self.finished:
            return "failed", reasons
        if reasons or (self.config.arm and not self.completed):
            return ("degraded" if self.completed else "failed"), reasons
        return "ok", reasons

    # ------------------------------------------------------------------ sending
    def _present(self) -> np.ndarray:
        """Slots with a vehicle (all but discovery's still empty ones)."""
        return self.fleet.slot_sysids > 0

    def _commanded(self) -> np.ndarray:
        """Slots under the GCS's setpoints (an empty slot's row is never set)."""
        return self.fleet.states.commanded.copy()

    def _commandable(self, state: FleetState) -> np.ndarray:
        """Commanded vehicles with a fresh state: the ones in the graph this tick."""
        return self._commanded() & state.fresh

    def _idle_all(self, now: float, state: FleetState) -> Out:
        """Ground-idle setpoints to every vehicle at ``idle_rate_hz`` (on the ground nothing
        needs 50 Hz; PX4 only wants the stream above 2 Hz to allow and keep OFFBOARD)."""
        n = self.fleet.n
        if now < self._idle_due:
            return self._nothing()
        # Due times on a fixed grid (never earlier than one period from now minus a tick).
        self._idle_due = max(self._idle_due + 1.0 / self.config.idle_rate_hz, now)
        accel = np.tile(setpoints.ground_idle_accel(self.g)[:, None], (1, n))
        eta = np.where(np.isfinite(state.eta), state.eta, 0.0)
        sent = self._send(now, accel, np.zeros((3, n)), eta, None, np.ones(n, dtype=bool))
        return Out(None, None, sent)

    def _send(
        self,
        now: float,
        accel: np.ndarray,
        velocity: np.ndarray,
        attitude: np.ndarray,
        thrust: np.ndarray | None,
        mask: np.ndarray,
    ) -> np.ndarray:
        """Encode and queue one setpoint per vehicle in ``mask``; returns who got one.
        Without ``thrust``, ``attitude`` only gives the yaw and the acceleration is inverted."""
        if thrust is None:
            attitude, thrust = setpoints.accel_to_attitude(
                accel, attitude[2], self.guard.mass, self.g
            )
        sent = self._present() & mask
        params = setpoints.VehicleParams.of_table(self.fleet.param_table(), sent)
        batch = setpoints.encode(
            self.config.command,
            self.fleet.slot_sysids[sent].tolist(),
            _stamp(now),
            accel[:, sent],
            velocity[:, sent],
            attitude[:, sent],
            np.asarray(thrust)[sent],
            self.guard.mass,
            self.g,
            params.hover,  # MPC_THR_HOVER as read (Vehicle.hover_thrust), PX4's default until then
            params,
        )
        self._queue(batch, now)
        return sent

    def _queue(self, batch: Batch, now: float) -> None:
        """Queue ``batch`` for sending but its rows :func:`setpoints.refusals` refuses: those
        vehicles hold instead, and one refused for ``refused_land_s`` on end is landed."""
        if not len(batch):
            return
        codes = setpoints.refusals(batch)
        targets = batch.rows["target_system"]
        if self._refused_since:
            for sysid in set(targets[codes == 0].tolist()) & self._refused_since.keys():
                del self._refused_since[sysid]
        if not codes.any():
            self.outbox.append(batch)
            return
        self.outbox.append(batch.take(codes == 0))
        hovers = self.fleet.param_table()["MPC_THR_HOVER"]
        held, hover = [], []
        for sysid, code in zip(
            targets[codes != 0].tolist(), codes[codes != 0].tolist(), strict=True
        ):
            vehicle = self.fleet.by_sysid[sysid]
            kind = setpoints.REFUSALS[code]
            assert kind is not None
            counts = self.refused.setdefault(sysid, {})
            counts[kind] = counts.get(kind, 0) + 1
            if counts[kind] == 1:
                self._say(f"vehicle {sysid}: setpoint refused ({kind}); holding it")
            since = self._refused_since.setdefault(sysid, now)
            h = float(hovers[vehicle.slot])
            held.append(sysid)
            hover.append(_DEFAULT_HOVER if inputs.hover_thrust(h) is not None else h)
            if vehicle.commanded and now - since >= self.config.refused_land_s:
                self._say(f"vehicle {sysid}: setpoints refused for {now - since:.1f} s; landing it")
                vehicle.land(now)
                self._land_sent[sysid] = now
        self.outbox.append(setpoints.hold(self.config.command, held, _stamp(now), np.array(hover)))

    def drain(self) -> list[Batch]:
        """The setpoints queued since the last drain, for the station to send."""
        out, self.outbox = self.outbox, []
        return out


_DEFAULT_HOVER = px4.PARAM_DEFAULTS["MPC_THR_HOVER"][1]


def _stamp(now: float) -> int:
    """A setpoint's time_boot_ms: the GCS clock in ms, wrapped as the field is."""
    return int(now * 1000) & 0xFFFFFFFF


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
    texts = [t for _, sev, t in list(vehicle.statustexts)[-3:] if sev <= 4]
    if texts:
        parts.append(f"says {texts[-1]!r}")
    return "".join(f", {p}" for p in parts) if parts else ""
