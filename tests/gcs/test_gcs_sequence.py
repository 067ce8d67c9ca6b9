"""The flight sequence, sans-I/O, against PX4 test doubles (real MAVLink bytes, no sockets)."""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from px4_double import Px4Double, outgoing
from pymavlink.dialects.v20 import common as mavlink

from gcs import fleet as fleet_module
from gcs import sequence as sequence_module
from gcs import setpoints
from gcs.core import jit
from gcs.core.mission import Mission, load_mission
from gcs.fleet import Fleet
from gcs.mavlink import px4
from gcs.sequence import TRANSITIONS, Config, Event, Phase, Sequence, Tick
from gcs.vehicle import Vehicle

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
RATE = 50.0


def tetrahedron(duration: float = 12.0) -> Mission:
    return load_mission(MISSIONS / "tetrahedron.toml").with_law("improved").with_duration(duration)


class Flight:
    """A mission flown tick by tick against doubles standing at their initial (x, y)."""

    def __init__(self, mission: Mission, config: Config | None = None) -> None:
        self.mission = mission
        xy = mission.initial_positions
        self.doubles = [
            Px4Double(k + 1, east_m=xy[k, 0], north_m=xy[k, 1]) for k in range(mission.n)
        ]
        self.fleet = Fleet(mission.n, mission.sysids(), mission.initial_positions)
        self.seq = Sequence.for_mission(mission, self.fleet, config)
        self.ticks: list[Tick] = []
        self.sent_after: dict[int, int] = {}
        self.outgoing: list[mavlink.MAVLink_message] = []

    def run(
        self, hook: Callable[[float, Flight], None] | None = None, t_max: float = 120.0
    ) -> None:
        dt, t = 1.0 / RATE, 0.0
        while not self.seq.finished and t < t_max:
            for d in self.doubles:
                for msg in d.step(t, dt):
                    self.fleet.by_sysid[d.sysid].handle(msg, t)
            self.ticks.append(self.seq.tick(t))
            sent = outgoing(self.seq)
            for vehicle, d in zip(self.fleet.slots, self.doubles, strict=True):
                assert vehicle is not None
                out = sent[vehicle.sysid]
                self.outgoing += out
                for msg in out:
                    for reply in d.receive(msg, t):
                        vehicle.handle(reply, t)
            if hook is not None:
                hook(t, self)
            t += dt
        assert self.seq.finished, f"still in {self.seq.phase} at {t_max} s"

    def formation_errors(self) -> np.ndarray:
        last = [k for k in self.ticks if k.phase == Phase.FORMATION][-1]
        return np.linalg.norm(last.p - last.target, axis=0)


def test_full_flight_reaches_formation_and_lands() -> None:
    flight = Flight(tetrahedron())
    flight.run()
    seq = flight.seq
    assert seq.phase == Phase.DONE and seq.failure is None, seq.messages
    assert flight.fleet.placement == "geodetic"
    assert all(not d.armed for d in flight.doubles)
    steps = [m for m in seq.messages if m.startswith("step ")]
    assert steps == [
        f"step {p.value}"
        for p in (
            Phase.STREAM,
            Phase.OFFBOARD,
            Phase.ARM,
            Phase.GOTO,
            Phase.FORMATION,
            Phase.LAND,
            Phase.DONE,
        )
    ]
    formation = [k for k in flight.ticks if k.phase == Phase.FORMATION]
    assert formation[0].formation_t == 0.0
    assert formation[-1].formation_t == pytest.approx(12.0, abs=1.5 / RATE)
    # At the start of the formation phase every vehicle hovers at its initial position (Table 3).
    np.testing.assert_allclose(formation[0].p.T, flight.mission.initial_positions, atol=0.35)
    assert np.all(flight.formation_errors() < 0.10)
    # Setpoints were streamed before OFFBOARD was requested.
    first_mode = next(k for k, t in enumerate(flight.ticks) if t.phase == Phase.OFFBOARD)
    streamed = [t.now for t in flight.ticks[:first_mode] if t.sent.all()]
    assert streamed and streamed[-1] - streamed[0] >= 1.0 - 1.5 / RATE
    # ... at 20 Hz on the ground, every tick (50 Hz) once flying.
    assert np.mean(np.diff(streamed)) == pytest.approx(0.05, abs=0.005)
    assert all(t.sent.all() for t in formation)


def test_connect_timeout_names_the_silent_vehicle() -> None:
    flight = Flight(tetrahedron(), Config(connect_timeout_s=3.0))
    flight.doubles[2].alive = False
    flight.run()
    assert flight.seq.phase == Phase.FAILED
    assert flight.seq.failure is not None
    assert flight.seq.failure == "connect: vehicle 3 (slot 2): no HEARTBEAT after 3 s"


def test_denied_arming_fails_naming_vehicle_and_step_and_lands_the_rest() -> None:
    flight = Flight(tetrahedron())
    flight.doubles[1].deny_arm = True
    flight.run()
    assert flight.seq.phase == Phase.FAILED
    assert flight.seq.failure is not None
    assert flight.seq.failure.startswith("arm: vehicle 2 (slot 1) did not arm")
    assert "ARM DENIED" in flight.seq.failure
    assert all(not d.armed for d in flight.doubles)


def test_pilot_takeover_is_never_fought() -> None:
    """A vehicle switched to POSCTL mid-formation is released; the others fly on and land."""
    flight = Flight(tetrahedron())

    def takeover(t: float, f: Flight) -> None:
        ft = f.ticks[-1].formation_t
        if ft is not None and ft > 3.0 and f.doubles[0].mode == px4.Px4Mode.OFFBOARD:
            f.doubles[0].mode = px4.Px4Mode.POSCTL
            f.sent_after[0] = len(f.ticks)

    flight.run(takeover)
    vehicle = flight.fleet.slots[0]
    assert vehicle is not None and vehicle.released
    after_release = [
        t for t in flight.ticks if t.now > vehicle.last_heard - 100 and not t.active[0]
    ]
    assert after_release
    # Nothing was sent to it once its heartbeat said POSCTL (the heartbeat comes within 1 s).
    released_at = next(
        k
        for k, t in enumerate(flight.ticks)
        if t.phase == Phase.FORMATION and not t.active[0] and k > flight.sent_after[0]
    )
    assert not any(t.sent[0] for t in flight.ticks[released_at:])
    assert flight.seq.phase == Phase.DONE
    assert np.all(flight.formation_errors()[1:] < 0.10)
    assert 21 not in flight.doubles[0].commands  # the pilot has it: no NAV_LAND from us
    assert all(21 in d.commands for d in flight.doubles[1:])


def test_abort_lands_everyone() -> None:
    flight = Flight(tetrahedron())

    def ctrl_c(t: float, f: Flight) -> None:
        ft = f.ticks[-1].formation_t
        if ft is not None and ft > 2.0:
            f.seq.abort(t, "Ctrl-C")

    flight.run(ctrl_c)
    assert flight.seq.aborted and flight.seq.phase == Phase.DONE
    assert "Ctrl-C: landing all vehicles" in flight.seq.messages
    assert all(not d.armed for d in flight.doubles)


def test_stale_vehicle_leaves_the_graph_and_fails_safe() -> None:
    flight = Flight(tetrahedron())

    def silence(t: float, f: Flight) -> None:
        ft = f.ticks[-1].formation_t
        if ft is not None and ft > 3.0:
            f.doubles[3].silent_streams = True

    flight.run(silence)
    vehicle = flight.fleet.slots[3]
    assert vehicle is not None and vehicle.stale and vehicle.stale_events == 1
    # Blind, it brakes on its last velocity for a moment (state age <= 1 s: 0.5 s past stale),
    # then gets nothing: PX4's offboard-loss failsafe takes it (POSCTL).
    blind = [
        t.now for t in flight.ticks if t.phase == Phase.FORMATION and t.sent[3] and not t.active[3]
    ]
    assert blind and 0.4 <= blind[-1] - blind[0] <= 0.55
    assert vehicle.released and flight.doubles[3].mode == px4.Px4Mode.POSCTL
    assert flight.seq.phase == Phase.DONE
    assert np.all(flight.formation_errors()[:3] < 0.10)


def test_discovery_gives_slots_in_the_order_autopilots_are_heard() -> None:
    fleet = Fleet(2, None, np.zeros((2, 3)))
    here = ("link", ("127.0.0.1", 14580))
    assert fleet.admit(0, True, here) == fleet_module.UNKNOWN_SYSID  # broadcast, no vehicle
    # Telemetry alone takes no slot.
    assert fleet.admit(7, False, here) == fleet_module.UNKNOWN_SYSID
    first = fleet.admit(7, True, here)
    second = fleet.admit(3, True, ("link", ("127.0.0.1", 14581)))
    assert isinstance(first, Vehicle) and isinstance(second, Vehicle)
    assert (first.sysid, first.slot, second.sysid, second.slot) == (7, 0, 3, 1)
    assert fleet.admit(9, True, here) == fleet_module.UNKNOWN_SYSID  # all slots taken
    assert fleet.admit(7, False, here) is first
    assert fleet.slots == [first, second]


def test_vehicles_starting_on_the_ground_are_armed_after_goto() -> None:
    """square-pyramid: vehicle 4 starts the formation on the ground. Armed with the others it
    would sit through GOTO and PX4 would disarm it (COM_DISARM_PRFLT); it is armed after."""
    mission = load_mission(MISSIONS / "square-pyramid.toml").with_law("improved")
    flight = Flight(mission.with_duration(10.0))
    flight.run()
    assert flight.seq.phase == Phase.DONE, flight.seq.messages
    assert not any(v.released for v in flight.fleet.vehicles)
    steps = [m for m in flight.seq.messages if m.startswith("step ")]
    assert steps[3:7] == ["step goto", "step arm-on-ground", "step formation", "step land"]
    assert flight.doubles[3].commands.count(400) == 1
    assert all(d.commands.count(400) == 1 for d in flight.doubles)  # no re-arming needed
    assert np.all(flight.formation_errors() < 0.10)


@pytest.mark.skipif(not jit.ENABLED, reason="FORMATION_NO_JIT=1: nothing is compiled")
def test_warm_up_compiles_every_kernel_of_a_formation_tick() -> None:
    """In a fresh process no kernel has a compiled signature until warm_up runs them: the
    station calls it before opening links, so the first formation tick does not compile (a
    multi-second stall of the event loop, past PX4's offboard-loss timeout)."""
    code = f"""
from gcs import setpoints
from gcs.core import formation, topology
from gcs.fleet import Fleet
from gcs.core.mission import load_mission
from gcs.sequence import Sequence
m = load_mission({str(MISSIONS / "cube.toml")!r})
kernels = (formation.formation_step, setpoints._make_safe, setpoints._attitude_and_thrust)
kernels += (setpoints._attitude_refusals,)
kernels += (setpoints._position_refusals, formation.sample_steps)
assert not any(k.signatures for k in kernels), "compiled before warm_up"
Sequence.for_mission(m, Fleet(m.n, m.sysids(), m.initial_positions)).warm_up()
kernels += (topology._root_index,)  # also run by the mission's own checks, on loading
assert all(k.signatures for k in kernels), [k.signatures for k in kernels]
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr


@pytest.mark.skipif(not jit.ENABLED, reason="FORMATION_NO_JIT=1: nothing is compiled")
def test_nothing_compiles_after_warm_up_in_a_whole_flight() -> None:
    """After warm_up, a whole flight with each kind of setpoint (every phase, the formation's
    law, safety layer and last check) gives no compiled kernel of gcs a new signature: one
    would be compiled mid-flight (a type warm_up did not give, a read-only array where it
    gave a writable one), stalling the event loop on a cold cache."""
    code = f"""
import sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
import numba
from test_gcs_sequence import Flight, tetrahedron
from gcs.sequence import Config

def kernels():
    for name, module in list(sys.modules.items()):
        if name == "gcs" or name.startswith("gcs."):
            for attr, value in vars(module).items():
                if isinstance(value, numba.core.registry.CPUDispatcher):
                    yield f"{{name}}.{{attr}}", value

for kind in ("attitude", "acceleration", "velocity"):
    flight = Flight(tetrahedron(3.0), Config(command=kind))
    flight.seq.warm_up()
    before = {{key: len(k.signatures) for key, k in kernels()}}
    flight.run()
    grew = [key for key, k in kernels() if len(k.signatures) > before.get(key, 0)]
    assert not grew, (kind, grew)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr


# --- Issue 10: what the wire may not do to a flight.


def test_nan_hover_thrust_never_reaches_a_setpoint() -> None:
    """Finding 1: one PARAM_VALUE claiming MPC_THR_HOVER = NaN made every SET_ATTITUDE_TARGET
    carry NaN thrust. It falls back to PX4's default with one warning; the flight is ok."""
    flight = Flight(tetrahedron(10.0), Config(command="attitude"))
    for double in flight.doubles:
        double.hover_param = math.nan
    flight.run()
    thrusts = [m.thrust for m in flight.outgoing if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert thrusts and all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in thrusts)
    assert all(v.hover_thrust == 0.5 for v in flight.fleet.vehicles)
    assert flight.seq.verdict() == ("ok", {}), flight.seq.messages
    assert np.all(flight.formation_errors() < 0.10)


def test_a_setpoint_that_fails_the_last_check_is_never_sent() -> None:
    """Whatever made it (a hover thrust set behind the vehicle's back here), a non-finite
    setpoint is refused: the vehicle gets a hold instead, is landed, and the outcome says so."""
    flight = Flight(tetrahedron(10.0), Config(command="attitude"))

    def poison(t: float, f: Flight) -> None:
        ft = f.ticks[-1].formation_t
        vehicle = f.fleet.slots[1]
        if ft is not None and ft > 2.0 and vehicle is not None:
            vehicle.params["MPC_THR_HOVER"] = math.nan
            vehicle.states.params_read[vehicle.row] += 1  # the fleet's table is built again

    flight.run(poison)
    for msg in flight.outgoing:
        assert setpoints.refusal(msg) is None, msg
    outcome, reasons = flight.seq.verdict()
    assert outcome == "degraded" and "setpoints refused" in reasons[2][0], reasons
    assert any("setpoint refused (non-finite attitude setpoint)" in m for m in flight.seq.messages)
    assert 21 in flight.doubles[1].commands and not flight.doubles[1].armed  # landed
    assert np.all(flight.formation_errors()[[0, 2, 3]] < 0.10)


def test_link_lost_during_landing_ends_the_flight_at_once() -> None:
    """Finding 4: a dead link while landing went unnoticed until the 120 s land timeout."""
    flight = Flight(tetrahedron(6.0))
    killed_at: list[float] = []

    def kill(t: float, f: Flight) -> None:
        if f.seq.phase == Phase.LAND and not killed_at:
            killed_at.append(t)
            for double in f.doubles:
                double.alive = False

    flight.run(kill)
    assert flight.seq.phase == Phase.FAILED
    assert flight.seq.failure == "link lost: vehicles 1, 2, 3, 4"
    assert flight.ticks[-1].now - killed_at[0] < 3.0 + 0.5
    outcome, reasons = flight.seq.verdict()
    assert outcome == "failed" and all(reasons[k][0] == "link lost" for k in (1, 2, 3, 4))


def test_a_vehicle_is_pinned_to_the_path_of_its_first_heartbeat() -> None:
    """Finding 2: states for system ids 1-4 from another socket re-routed the replies and drove
    the vehicles. Now the first autopilot heartbeat pins a vehicle's path."""
    fleet = Fleet(2, [1, 2], np.zeros((2, 3)))
    real, rogue, router = (("link", ("127.0.0.1", p)) for p in (14580, 40000, 5760))
    assert fleet.admit(1, False, real) == fleet_module.BEFORE_HEARTBEAT
    vehicle = fleet.admit(1, True, real)
    assert isinstance(vehicle, Vehicle)
    assert fleet.admit(1, False, rogue) == fleet_module.SPOOFED
    assert fleet.admit(1, True, rogue) == fleet_module.SPOOFED  # a heartbeat does not re-pin
    assert fleet.admit(1, False, real) is vehicle
    assert fleet.dropped[(("127.0.0.1", 40000), fleet_module.SPOOFED)] == 2
    fleet.second_paths.add(("127.0.0.1", 5760))
    assert fleet.admit(1, False, router) is vehicle  # a declared second path
    vehicle.lost = True  # silent past lost_after_s: a heartbeat from elsewhere takes it over
    assert fleet.admit(1, True, rogue) is vehicle and fleet.paths[1] == rogue
    assert fleet.repinned and "127.0.0.1:40000" in fleet.repinned[0]


def test_drop_counters_stay_bounded_whatever_arrives() -> None:
    fleet = Fleet(1, [1], np.zeros((1, 3)))
    for port in range(5000):
        fleet.admit(7, True, ("link", ("127.0.0.1", port)))
    assert len(fleet.dropped) <= fleet_module.MAX_DROP_KEYS + 1
    assert fleet.dropped_by_kind(fleet_module.UNKNOWN_SYSID) == 5000


def test_the_transition_table_covers_every_phase() -> None:
    """Issue 11: the sequence is a table. Every phase has its tick handler, every phase before
    landing can fail and be aborted, and every phase is reachable from CONNECT."""
    for phase in Phase:
        assert callable(getattr(Sequence, f"_tick_{phase.name.lower()}")), phase
    for phase in set(Phase) - sequence_module.FINAL - {Phase.LAND}:
        assert (phase, Event.FAIL) in TRANSITIONS and (phase, Event.ABORT) in TRANSITIONS
    reached, frontier = {Phase.CONNECT}, [Phase.CONNECT]
    while frontier:
        here = frontier.pop()
        for (src, _), dst in TRANSITIONS.items():
            if src == here and dst not in reached:
                reached.add(dst)
                frontier.append(dst)
    assert reached == set(Phase)
