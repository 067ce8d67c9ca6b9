"""The one switch between compiled and interpreted numerics.

The formation core is written in the subset of numpy that numba compiles, so the same functions
run interpreted (set ``FORMATION_NO_JIT=1``, or when numba is missing) and compiled (default).

Compiled code is cached on disk. numba keys its cache on the decorated function's own file only,
so a cached caller would keep running an edited callee; the cache directory is therefore keyed on
a hash of every source file that holds compiled code, and any edit starts a fresh cache.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

_ROOT = Path(__file__).resolve().parents[2]
_PACKAGES = (_ROOT / "gcs", _ROOT / "sim")


def _source_hash() -> str:
    """Every compiled module in both packages, at any depth (the layers are subpackages)."""
    digest = hashlib.sha256()
    for package in _PACKAGES:
        for path in sorted(package.rglob("*.py")):
            text = path.read_bytes()
            if b"@jit" in text:
                digest.update(str(path.relative_to(_ROOT)).encode() + text)
    return digest.hexdigest()[:16]


ENABLED = os.environ.get("FORMATION_NO_JIT", "") == ""
if ENABLED:
    os.environ.setdefault(
        "NUMBA_CACHE_DIR", str(Path.home() / ".cache" / "formation-gcs" / f"numba-{_source_hash()}")
    )
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a declared dependency
        ENABLED = False


def jit(func: F) -> F:
    """Compile ``func`` with numba (nopython, cached on disk) unless JIT is disabled."""
    if not ENABLED:
        return func
    # numba types the result as Dispatcher[F]; it is called exactly as ``func`` is.
    return cast(F, numba.njit(cache=True)(func))
