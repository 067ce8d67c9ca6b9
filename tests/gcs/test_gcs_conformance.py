"""GCS-side conformance: the vehicle side of real PX4 SITL captures through our state machine.

The fixtures (tests/fixtures/gcs, see its README) are PX4's own packets; the expected values are
the capture tool's notes. Every mode, arming state, system status, landed state and ACK result the
notes record must come out of :class:`gcs.vehicle.Vehicle` the same, in the same order.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from gcs import placement
from gcs.mavlink import px4
from gcs.vehicle import Vehicle

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "gcs"
# every capture slice extract.py wrote (one .tlog beside its .expected.json)
SCENARIOS = tuple(sorted(p.stem for p in FIXTURES.glob("*.tlog")))


def replay(name: str) -> tuple[dict[int, Vehicle], dict[int, list], dict[int, list], list]:
    """Feed a fixture; returns vehicles, their heartbeat and landed transitions, and the ACKs."""
    log = mavutil.mavlink_connection(str(FIXTURES / f"{name}.tlog"), dialect="common")
    vehicles: dict[int, Vehicle] = {}
    beats: dict[int, list] = {}
    landed: dict[int, list] = {}
    acks: list[tuple[int, int]] = []
    while (msg := log.recv_match()) is not None:
        now = msg._timestamp
        sysid = msg.get_srcSystem()
        if msg.get_type() == "COMMAND_LONG" and sysid >= 200:
            target = vehicles.get(msg.target_system)
            if target is not None:  # the GCS's command: track it as our own
                target.command(msg.command, now, "capture", msg.param1)
            continue
        vehicle = vehicles.setdefault(sysid, Vehicle(sysid, sysid - 1))
        before = (vehicle.custom_mode, vehicle.base_mode, vehicle.system_status)
        before_landed = vehicle.landed_state
        known_acks = dict(vehicle.acks)
        vehicle.handle(msg, now)
        after = (vehicle.custom_mode, vehicle.base_mode, vehicle.system_status)
        if msg.get_type() == "HEARTBEAT" and after != before:
            beats.setdefault(sysid, []).append((vehicle.mode, vehicle.armed, *after))
        if vehicle.landed_state != before_landed:
            landed.setdefault(sysid, []).append(vehicle.landed_state)
        acks += [(c, int(r)) for c, r in vehicle.acks.items() if known_acks.get(c) != r]
    return vehicles, beats, landed, acks


def expected(name: str) -> list[dict]:
    return json.loads((FIXTURES / f"{name}.expected.json").read_text())


@pytest.mark.parametrize("name", SCENARIOS)
def test_heartbeats_decode_as_px4_meant(name: str) -> None:
    _, beats, _, _ = replay(name)
    notes = [n for n in expected(name) if n["text"] == "heartbeat change"]
    assert notes, "fixture without heartbeat notes"
    for vehicle_index in {n["vehicle"] for n in notes}:
        want = [
            (n["mode"], n["armed"], n["custom_mode"], n["base_mode"], n["system_status"])
            for n in notes
            if n["vehicle"] == vehicle_index
        ]
        assert beats[vehicle_index + 1] == want


@pytest.mark.parametrize("name", SCENARIOS)
def test_landed_state_transitions(name: str) -> None:
    _, _, landed, _ = replay(name)
    notes = [n for n in expected(name) if n["text"] == "landed_state change"]
    for vehicle_index in {n["vehicle"] for n in notes}:
        want = [px4.LandedState(n["landed_state"]) for n in notes if n["vehicle"] == vehicle_index]
        assert [s.name for s in want] == [n["name"] for n in notes if n["vehicle"] == vehicle_index]
        assert landed[vehicle_index + 1] == want


@pytest.mark.parametrize("name", SCENARIOS)
def test_acks_match_the_capture(name: str) -> None:
    _, _, _, acks = replay(name)
    want = [(n["command"], n["result"]) for n in expected(name) if n["text"] == "ack"]
    assert sorted(acks) == sorted(want)


def test_commands_capture_refusals_and_prearm() -> None:
    vehicles, beats, _, acks = replay("commands")
    v = vehicles[1]
    assert (400, px4.AckResult.TEMPORARILY_REJECTED) in acks  # ARM at boot
    assert (31000, px4.AckResult.UNSUPPORTED) in acks
    assert (512, px4.AckResult.DENIED) in acks  # REQUEST_MESSAGE 9999
    assert v.prearm_ok is True
    assert any("Arming denied" in text for _, _, text in v.statustexts)
    # Boot: AUTO.LOITER with system_status UNINIT before STANDBY.
    assert beats[1][0][0] == "AUTO.LOITER" and beats[1][0][4] == px4.SystemStatus.UNINIT


def test_offboard_loss_releases_the_vehicle() -> None:
    """PX4's failsafe to POSCTL (CRITICAL) must end GCS control: never fight the failsafe."""
    log = mavutil.mavlink_connection(str(FIXTURES / "offboard_loss.tlog"), dialect="common")
    v = Vehicle(1, 0)
    notices = []
    while (msg := log.recv_match()) is not None:
        if msg.get_srcSystem() != 1:
            continue
        v.handle(msg, msg._timestamp)
        if v.in_offboard and v.armed and not v.released:
            v.commanded = True
        notices += v.drain()[1]
    assert v.released and not v.commanded
    left = [n for n in notices if "left OFFBOARD" in n.text]
    assert len(left) == 1 and "POSCTL" in left[0].text and left[0].level == "error"
    assert any("Failsafe activated" in n.text for n in notices)


def test_hover_thrust_read_from_param_value() -> None:
    vehicles, *_ = replay("offboard_attitude")
    assert vehicles[1].hover_thrust == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("name", "east_m"), [("two_vehicles", [0, 4.9]), ("four_vehicles", [0, 4.90, 10.00, 15.03])]
)
def test_origins_place_the_instances(name: str, east_m: list[float]) -> None:
    """Homes 4.9 m apart, all reporting x = y = 0: origins put them apart in the shared frame."""
    vehicles, *_ = replay(name)
    ordered = [vehicles[k + 1] for k in range(len(east_m))]
    assert all(v.origin is not None for v in ordered)
    initial = np.zeros((len(east_m), 3))
    offsets, source = placement.origin_offsets([v.origin for v in ordered], initial)
    assert source == "geodetic"
    # Local origins lie within 0.5 m of the homes (FACTS.md); the homes are east_m apart.
    np.testing.assert_allclose(offsets[0], east_m, atol=0.5)
    np.testing.assert_allclose(offsets[1], 0.0, atol=0.5)
    assert np.all(offsets[2] == 0.0)
