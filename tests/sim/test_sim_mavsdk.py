"""MAVSDK accepts the emulator: both flavours fly one vehicle through connect, health all OK,
arm, takeoff, offboard velocity, land and auto-disarm, like the ``mavsdk_connect`` captures did
on PX4 SITL:

* the in-process mavsdk 4.x asyncio API (``mavsdk``);
* the gRPC wrapper with its bundled ``mavsdk_server`` (``mavsdk-grpc``, imported as
  ``mavsdk_grpc`` so it installs beside mavsdk 4).

Real process, real UDP, real MAVSDK; emulator at ``--speed`` 2 (MAVSDK's own timeouts are wall
time, so not faster)."""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import pytest
from emulator_harness import Emulator
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode
from udp_ports import free_udp_ports

SPEED = 2.0


async def _poll(get, cond, timeout: float, what: str):
    """Await ``cond(await get())`` with a timeout (MAVSDK getters return the latest value)."""
    deadline = time.monotonic() + timeout
    while True:
        value = await get()
        if cond(value):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}; last {value}")
        await asyncio.sleep(0.05)  # polling MAVSDK's cached telemetry, not synchronising


def _health_all_ok(h: Any) -> bool:
    """MAVSDK's "health all OK" (both flavours have the same Health fields)."""
    return bool(
        h.is_gyrometer_calibration_ok
        and h.is_accelerometer_calibration_ok
        and h.is_magnetometer_calibration_ok
        and h.is_local_position_ok
        and h.is_global_position_ok
        and h.is_home_position_ok
        and h.is_armable
    )


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_mavsdk_flies_the_emulator() -> None:
    base = free_udp_ports(2)
    emu = Emulator.at(base, SPEED)
    await emu.start()
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    mavsdk = Mavsdk(config)
    try:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{base}")
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "MAVSDK saw no autopilot"
        telemetry, action, offboard = (
            TelemetryAsync(system),
            ActionAsync(system),
            OffboardAsync(system),
        )
        health = await _poll(
            telemetry.health,
            _health_all_ok,
            30.0,
            "health all OK",
        )
        assert health.is_armable
        assert await action.get_takeoff_altitude() == pytest.approx(2.5)
        await action.arm()
        await action.takeoff()
        await _poll(telemetry.position, lambda p: p.relative_altitude_m > 2.0, 30.0, "2 m up")
        await _poll(telemetry.flight_mode, lambda m: m == FlightMode.HOLD, 20.0, "HOLD")
        await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        await offboard.start()
        await _poll(telemetry.flight_mode, lambda m: m == FlightMode.OFFBOARD, 10.0, "OFFBOARD")
        await _poll(telemetry.velocity_ned, lambda v: v.north_m_s > 0.8, 20.0, "1 m/s north")
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.stop()
        await action.land()
        await _poll(telemetry.armed, lambda a: not a, 60.0, "disarmed after landing")
    finally:
        mavsdk.destroy()
        code, _out, err = await emu.stop()
    assert code == 0, err


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _first(stream, cond, timeout: float, what: str):
    """The first item of a mavsdk-grpc telemetry stream satisfying ``cond``, with a timeout."""

    async def scan():
        async for item in stream:
            if cond(item):
                return item
        raise AssertionError(f"{what}: stream ended")

    try:
        return await asyncio.wait_for(scan(), timeout)
    except TimeoutError:
        raise AssertionError(f"timed out waiting for {what}") from None


@pytest.mark.asyncio
@pytest.mark.timeout(150)
async def test_mavsdk_grpc_server_flies_the_emulator() -> None:
    grpc = pytest.importorskip("mavsdk_grpc")
    from mavsdk_grpc.offboard import VelocityNedYaw as GrpcVelocity
    from mavsdk_grpc.telemetry import FlightMode as GrpcFlightMode

    base = free_udp_ports(2)
    emu = Emulator.at(base, SPEED)
    await emu.start()
    drone = grpc.System(port=_free_tcp_port())
    try:
        await drone.connect(system_address=f"udpin://127.0.0.1:{base}")
        await _first(drone.core.connection_state(), lambda s: s.is_connected, 30, "connection")
        await _first(
            drone.telemetry.health(),
            _health_all_ok,
            30,
            "health all OK",
        )
        await drone.action.arm()
        await drone.action.takeoff()
        await _first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 2.0, 30, "2 m")
        await _first(drone.telemetry.flight_mode(), lambda m: m == GrpcFlightMode.HOLD, 20, "HOLD")
        await drone.offboard.set_velocity_ned(GrpcVelocity(1.0, 0.0, 0.0, 0.0))
        await drone.offboard.start()
        await _first(drone.telemetry.velocity_ned(), lambda v: v.north_m_s > 0.8, 20, "1 m/s N")
        await drone.offboard.set_velocity_ned(GrpcVelocity(0.0, 0.0, 0.0, 0.0))
        await drone.offboard.stop()
        await drone.action.land()
        await _first(drone.telemetry.armed(), lambda a: not a, 60, "disarmed after landing")
    finally:
        drone._stop_mavsdk_server()
        code, _out, err = await emu.stop()
    assert code == 0, err
