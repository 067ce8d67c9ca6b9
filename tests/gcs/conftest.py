"""Fixtures of the ground-station tests."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest_asyncio
from e2e_harness import Emulator

from gcs.core.mission import Mission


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
