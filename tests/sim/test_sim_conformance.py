"""Conformance: the ground-station side of real PX4 SITL captures replayed against the emulator.

Each fixture (tests/fixtures/px4, see its README) holds every message the capture's GCS sent, in
PX4 boot time, and what PX4 answered. The replay sends each message when the emulator's own clock
(ATTITUDE.time_boot_ms) reaches the same boot time, over real UDP to a real ``python -m sim
serve`` process at ``--speed`` 3, so all timing is compared in emulator time. It must give the
same COMMAND_ACK results in the same order, PX4's HEARTBEAT states in the same order (the
emulator may show extra short-lived states between PX4's 1 Hz samples, and its mode sequence must
be PX4's exactly), the same landed-state sequence, PX4's STATUSTEXTs in order, and the offboard
loss within 0.2 s of PX4's 1.09 s.

``offboard_attitude`` is the one capture whose GCS closed a loop on PX4's telemetry (thrust from
altitude): replaying PX4's thrust numbers open loop on another airframe would fly a different
flight, so the replay keeps the capture's messages and timing and computes the thrust with the
same kind of altitude loop on the emulator's own telemetry.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from emulator_harness import (
    Emulator,
    dedup,
    heartbeat_states,
    is_subsequence,
    message,
    open_gcs,
)
from udp_ports import free_udp_ports

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "px4"
SPEED = 3.0
SETPOINTS = ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET")
SETTLE_S = 12.0  # emulator seconds after the capture's end for the last landing to finish


def _load(name: str) -> dict:
    return json.loads((FIXTURES / f"{name}.json").read_text())


async def _replay(name: str) -> tuple[dict, object, float | None]:
    data = _load(name)
    base = free_udp_ports(2)
    gcs = await open_gcs(base, base + 1)
    emu = Emulator.at(base, SPEED)
    await emu.start()
    last_setpoint = None
    integral = 0.0
    try:
        for t, kind, _sys, _comp, fields in data["gcs"]:
            await gcs.until_time(t, SPEED)
            if kind == "SET_ATTITUDE_TARGET" and fields["thrust"] > 0.0:
                fields = dict(fields, thrust=_altitude_loop(gcs, integral))
                integral = fields["thrust"] - 0.5
            gcs.send(message(kind, fields))
            if kind in SETPOINTS:
                last_setpoint = gcs.clock
        await gcs.until_time(data["end"] + SETTLE_S, SPEED)
    finally:
        code, _out, err = await emu.stop()
        gcs.transport.close()
    assert code == 0, err
    return data, gcs, last_setpoint


def _altitude_loop(gcs, _previous: float) -> float:
    """Hover thrust 0.5 (MPC_THR_HOVER) plus PD on z towards 3 m up, like the capture's GCS."""
    lpn = gcs.of_type("LOCAL_POSITION_NED")[-1].msg
    return min(max(0.5 + 0.12 * (lpn.z + 3.0) + 0.15 * lpn.vz, 0.2), 0.8)


@pytest.mark.flight
@pytest.mark.asyncio
@pytest.mark.timeout(90)
@pytest.mark.parametrize(
    "name", ["commands", "offboard_position", "offboard_attitude", "offboard_loss"]
)
async def test_replay_matches_px4(name: str) -> None:
    data, gcs, last_setpoint = await _replay(name)
    px4 = data["px4"]
    acks = [[r.msg.command, r.msg.result] for r in gcs.of_type("COMMAND_ACK")]
    assert acks == px4["acks"]
    ours = heartbeat_states(gcs)
    theirs = [tuple(s) for s in px4["heartbeat_states"]]
    assert is_subsequence(theirs, ours), f"PX4 {theirs}\nemulator {ours}"
    assert dedup([s[1] for s in ours]) == dedup([s[1] for s in theirs])
    landed = dedup([r.msg.landed_state for r in gcs.of_type("EXTENDED_SYS_STATE")])
    assert landed == px4["landed_states"]
    texts = [r.msg.text for r in gcs.of_type("STATUSTEXT")]
    assert is_subsequence([t for _, _, t in px4["statustexts"]], texts), texts
    if px4["failsafe_after_last_setpoint_s"] is not None:
        failsafe = next(r.t for r in gcs.of_type("STATUSTEXT") if r.msg.text.startswith("Failsafe"))
        delay = failsafe - last_setpoint
        assert abs(delay - 1.09) <= 0.2
        assert abs(delay - px4["failsafe_after_last_setpoint_s"]) <= 0.2
