"""Awaiting a condition instead of sleeping (a test that sleeps to synchronise is a race): the
tests' one way to wait, imported like ``udp_ports`` (this folder is on sys.path)."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

# How often a polled condition is checked: cheap for a flight in the same event loop.
POLL_S = 0.005


async def until(cond: Callable[[], Any], timeout: float = 10.0, what: str = "") -> Any:
    """Await ``cond()`` truthy, checked every :data:`POLL_S` of the event loop; its value, or
    AssertionError naming ``what`` after ``timeout`` s."""
    return await _within(_polled(cond), timeout, what or repr(cond))


async def until_changed(
    cond: Callable[[], Any], changed: asyncio.Event, timeout: float, what: str = ""
) -> Any:
    """Await ``cond()`` truthy, re-checked each time ``changed`` is set (by whoever changes what
    it reads); its value, or AssertionError naming ``what`` after ``timeout`` s."""

    async def wait() -> Any:
        while not (value := cond()):
            changed.clear()
            await changed.wait()
        return value

    return await _within(wait(), timeout, what or repr(cond))


async def _polled(cond: Callable[[], Any]) -> Any:
    while not (value := cond()):
        await asyncio.sleep(POLL_S)
    return value


async def _within(waiting: Awaitable[Any], timeout: float, what: str) -> Any:
    try:
        async with asyncio.timeout(timeout):
            return await waiting
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}") from None
