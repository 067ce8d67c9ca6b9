"""Fixtures of the ground-station tests."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio
from e2e_harness import Emulator

from gcs.core.mission import Mission


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A flight against the emulator process gets a second try. Its timing is the machine's
    (two processes on 2 cores, wall-clock schedules), so one flight's RMSE moves by +-15 % from
    run to run and the bars sit near that spread (a settled error under 0.10 m measured at
    0.02-0.08 m, say); a regression fails both tries, the report of the first is kept."""
    for item in items:
        if "emulator" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.flaky(reruns=1))


@pytest_asyncio.fixture
async def emulator() -> AsyncIterator[Callable[..., Any]]:
    started: list[Emulator] = []

    async def start(
        mission: Mission,
        path: Path,
        extra: list[str] | None = None,
        shared: bool = False,
        speed: float | None = None,
    ) -> Emulator:
        emu = Emulator(mission, path, extra or [], shared, speed)
        started.append(emu)
        await emu.start()
        return emu

    yield start
    for emu in started:
        await emu.stop()
