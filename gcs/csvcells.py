"""Numbers as CSV cells, compiled: what Python's ``"%.{d}f" % x`` writes, digit for digit.

ticks.csv has a row a control tick with 12 numbers a vehicle (gcs.report): at 254 vehicles
3,048 numbers, which one ``%``-format took 0.6-1.2 ms of every 20 ms tick (timeit; a tenth of
the station's time in a 254-vehicle flight, py-spy). :func:`cells` writes the same text from a
compiled loop.

Exactness: ``%.{d}f`` rounds the exact binary value of ``x`` to ``d`` decimals, half to even
(CPython's dtoa). A double is ``m * 2**e`` with ``m`` below 2**53, so ``x * 10**d`` is
``m * 5**d * 2**(e + d)``: with ``d <= 4``, ``m * 5**d`` is below 2**63 and the product is an
integer shifted right by ``-(e + d)`` bits, whose dropped bits decide the rounding exactly.
Values too large for that (``|x| * 10**d`` from 2**62 on, beyond 4e14 at 4 decimals) make
:func:`cells` return None, and the caller formats in Python. NaN and infinities are empty
cells, as gcs.report writes them; a negative value that rounds to zero keeps its sign
("-0.0000"), as Python's does.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.core.jit import jit

MAX_DECIMALS = 4
_FITS = float(2**62)  # |x| * 10**d below this: the integer arithmetic above is exact


def cells(values: np.ndarray, decimals: np.ndarray) -> str | None:
    """``values`` (k,) as ``",".join("%.{decimals[j]}f" % values[j])`` with NaN and infinities
    empty (``decimals`` at most :data:`MAX_DECIMALS`); None if a value is too large to format
    exactly here (see the module's text)."""
    if len(decimals) and not 0 <= int(np.min(decimals)) <= int(np.max(decimals)) <= MAX_DECIMALS:
        raise ValueError(f"decimals must be 0 to {MAX_DECIMALS}, got {sorted(set(decimals))}")
    out, exact = _cells(
        np.ascontiguousarray(values, dtype=np.float64),
        np.ascontiguousarray(decimals, dtype=np.int64),
    )
    return out.tobytes().decode("ascii") if exact else None


def warm_up() -> None:
    """Compile :func:`cells` (seconds on a cold cache) before a tick depends on it."""
    cells(np.zeros(0), np.zeros(0, dtype=np.int64))


@jit
def _cells(values: np.ndarray, decimals: np.ndarray) -> tuple[np.ndarray, bool]:
    # Each cell: a sign, up to 19 integer digits, a point, its decimals, a comma.
    out = np.empty(values.shape[0] * (23 + MAX_DECIMALS), dtype=np.uint8)
    digits = np.empty(20, dtype=np.uint8)
    at = 0
    for j in range(values.shape[0]):
        if j:
            out[at] = 44  # ","
            at += 1
        x = values[j]
        d = decimals[j]
        if not math.isfinite(x):
            continue
        if abs(x) * 10.0**d >= _FITS:
            return out[:0], False
        fraction, exponent = math.frexp(abs(x))  # |x| = fraction * 2**exponent, in [.5, 1)
        m = np.int64(fraction * 9007199254740992.0)  # * 2**53: exact, m < 2**53
        shift = 53 - exponent - d  # |x| * 10**d = m * 5**d / 2**shift
        big = m * np.int64(5**d)
        if shift <= 0:
            q = big << -shift
        elif shift >= 64:
            q = np.int64(0)  # m * 5**d < 2**63, at most half of 2**shift: rounds to zero
        else:
            q = big >> shift
            rest = big - (q << shift)
            half = np.int64(1) << (shift - 1)
            if rest > half or (rest == half and q & 1):
                q += 1
        if math.copysign(1.0, x) < 0:
            out[at] = 45  # "-"
            at += 1
        count = 0
        while True:  # the digits of q, lowest first, at least d + 1 of them
            digits[count] = 48 + q % 10
            q //= 10
            count += 1
            if q == 0 and count > d:
                break
        for k in range(count - 1, -1, -1):
            if k == d - 1:
                out[at] = 46  # "."
                at += 1
            out[at] = digits[k]
            at += 1
    return out[:at], True
