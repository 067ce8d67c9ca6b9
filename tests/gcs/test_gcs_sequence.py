"""The flight sequence, sans-I/O, against PX4 test doubles (real MAVLink bytes, no sockets)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from px4_double import Px4Double

from gcs import jit, px4
from gcs.fleet import Fleet
from gcs.mission import Mission, load_mission
from gcs.sequence import Config, Phase, Sequence, Tick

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

    def run(
        self, hook: Callable[[float, Flight], None] | None = None, t_max: float = 120.0
    ) -> None:
        dt, t = 1.0 / RATE, 0.0
        while not self.seq.finished and t < t_max:
            for d in self.doubles:
                for msg in d.step(t, dt):
                    self.fleet.by_sysid[d.sysid].handle(msg, t)
            self.ticks.append(self.seq.tick(t))
            for vehicle, d in zip(self.fleet.slots, self.doubles, strict=True):
                assert vehicle is not None
                out, _ = vehicle.drain()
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
    assert fleet.vehicle_for(7, is_autopilot_heartbeat=False) is None  # telemetry alone: no slot
    first = fleet.vehicle_for(7, is_autopilot_heartbeat=True)
    second = fleet.vehicle_for(3, is_autopilot_heartbeat=True)
    assert first is not None and second is not None
    assert (first.sysid, first.slot, second.sysid, second.slot) == (7, 0, 3, 1)
    assert fleet.vehicle_for(9, is_autopilot_heartbeat=True) is None  # all slots taken
    assert fleet.vehicle_for(7, is_autopilot_heartbeat=False) is first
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
    assert steps[3:7] == ["step goto", "step arm", "step formation", "step land"]
    assert flight.doubles[3].commands.count(400) == 1
    assert all(d.commands.count(400) == 1 for d in flight.doubles)  # no re-arming needed
    assert np.all(flight.formation_errors() < 0.10)


@pytest.mark.skipif(not jit.ENABLED, reason="FORMATION_NO_JIT=1: nothing is compiled")
def test_warm_up_compiles_every_kernel_of_a_formation_tick() -> None:
    """In a fresh process no kernel has a compiled signature until warm_up runs them: the
    station calls it before opening links, so the first formation tick does not compile (a
    multi-second stall of the event loop, past PX4's offboard-loss timeout)."""
    code = f"""
from gcs import formation, law, topology
from gcs.fleet import Fleet
from gcs.mission import load_mission
from gcs.sequence import Sequence
m = load_mission({str(MISSIONS / "cube.toml")!r})
kernels = (formation.formation_step, law.limit_thrust_vectors)
assert not any(k.signatures for k in kernels), "compiled before warm_up"
Sequence.for_mission(m, Fleet(m.n, m.sysids(), m.initial_positions)).warm_up()
kernels += (topology._root_index,)  # also run by the mission's own checks, on loading
assert all(k.signatures for k in kernels), [k.signatures for k in kernels]
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
