"""The vehicle clock: no single packet can move it (issue 10, finding 3)."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs import clock


def attitude(t_ms: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_one_packet_far_ahead_does_not_move_the_clock() -> None:
    """Under --clock vehicle one ATTITUDE with time_boot_ms = 0xFFFFFFFF jumped the clock from
    10 s to 4,294,967 s for good."""
    c = clock.VehicleClock()
    c.observe(attitude(10_000))
    c.observe(attitude(0xFFFFFFFF))
    assert c.now() < 11.0 and c.rejected == 1
    c.observe(attitude(10_020))
    assert c.t_vehicle == pytest.approx(10.02)


def test_a_jump_that_every_sample_confirms_is_followed() -> None:
    c = clock.VehicleClock()
    c.observe(attitude(10_000))
    for k in range(clock.CONFIRM_SAMPLES):
        c.observe(attitude(500_000 + 20 * k))
    assert c.t_vehicle == pytest.approx(500 + 0.02 * (clock.CONFIRM_SAMPLES - 1))
    assert c.rejected == clock.CONFIRM_SAMPLES - 1


def test_interleaved_genuine_samples_keep_a_forger_out() -> None:
    c = clock.VehicleClock()
    start = time.monotonic()
    c.observe(attitude(10_000))
    for k in range(100):
        c.observe(attitude(4_000_000_000))
        c.observe(attitude(10_000 + k))
    assert c.t_vehicle < 10.2 + (time.monotonic() - start)
    assert c.rejected == 100


def test_time_never_runs_backwards() -> None:
    c = clock.VehicleClock()
    c.observe(attitude(10_000))
    c.observe(attitude(0))  # a vehicle that rebooted
    assert c.t_vehicle == 10.0
