"""The one switch between compiled and interpreted numerics.

The formation core is written in the subset of numpy that numba compiles, so the same functions
run interpreted (set ``FORMATION_NO_JIT=1``, or when numba is missing) and compiled (default).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

ENABLED = os.environ.get("FORMATION_NO_JIT", "") == ""
if ENABLED:
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a declared dependency
        ENABLED = False


def jit(func: F) -> F:
    """Compile ``func`` with numba (nopython, cached on disk) unless JIT is disabled."""
    if not ENABLED:
        return func
    return numba.njit(cache=True, fastmath=False)(func)  # type: ignore[no-any-return]
