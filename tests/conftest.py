"""Shared test setup: this folder is on sys.path, so test modules import ``udp_ports``."""

from __future__ import annotations

import pytest

# Tries after the first for a flight between processes (README, "Libraries we added"): a
# regression fails all three, a scheduling stall of the host one.
FLIGHT_RERUNS = 2


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A flight against the emulator process (the ``emulator`` fixture, or marked ``flight``)
    gets FLIGHT_RERUNS more tries. Its timing is the host's: two processes on 2 cores with
    wall-clock schedules, on virtual machines whose timer wake-ups are late by 5 ms at p99 and
    30 ms at worst while idle, which an emulator at twice real time doubles in its own time. One
    flight's RMSE moves by tens of percent from run to run and its bars sit inside that spread;
    the report of every try is kept in the output."""
    for item in items:
        if "emulator" in getattr(item, "fixturenames", ()) or item.get_closest_marker("flight"):
            item.add_marker(pytest.mark.flaky(reruns=FLIGHT_RERUNS))
