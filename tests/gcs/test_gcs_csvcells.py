"""gcs.csvcells: ticks.csv's numbers written compiled, digit for digit Python's %-format, and
the recorder's rows the same whichever writes them."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.csvcells import MAX_DECIMALS, cells
from gcs.fleet import Fleet
from gcs.report import Recorder
from gcs.sequence import Phase, Tick


def python(values: list[float], decimals: list[int]) -> str:
    """What gcs.report wrote before gcs.csvcells: %-format, NaN and infinities empty."""
    return ",".join(
        f"%.{d}f" % x if math.isfinite(x) else "" for x, d in zip(values, decimals, strict=True)
    )


# Halfway cases (k / 2**j: their decimal expansion ends in 5 at the rounding digit), values
# around the exact limit, every float.
halves = st.builds(lambda k, j: k / 2.0**j, st.integers(-(10**7), 10**7), st.integers(0, 30))
floats = st.one_of(halves, st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e15, 1e15))


@settings(max_examples=500, deadline=None)
@given(st.lists(st.tuples(floats, st.integers(0, MAX_DECIMALS)), max_size=60))
def test_cells_are_python_s_percent_format_or_refused_when_too_large(
    row: list[tuple[float, int]],
) -> None:
    values, decimals = [x for x, _ in row], [d for _, d in row]
    got = cells(np.array(values, dtype=np.float64), np.array(decimals, dtype=np.int64))
    if got is None:  # only for a value whose scaled integer reaches 2**62
        assert any(math.isfinite(x) and abs(x) * 10.0**d >= 2.0**62 for x, d in row)
    else:
        assert got == python(values, decimals)


def test_cells_round_half_to_even_on_the_exact_binary_value() -> None:
    values = [0.03125, -0.03125, 0.5, 1.5, 2.5, 0.00005, 0.00015, -1e-300, -0.0, 0.99995]
    assert cells(np.array(values), np.full(len(values), 4)) == python(values, [4] * len(values))
    assert cells(np.array([0.03125]), np.array([4])) == "0.0312"  # ...125 exactly: to even
    assert cells(np.array([-1e-300, 2.5]), np.array([4, 0])) == "-0.0000,2"


def test_the_recorder_writes_the_same_rows_for_values_too_large_to_format_compiled(
    tmp_path: Path,
) -> None:
    """A row with a value beyond the compiled formatter's exact range is written in Python:
    both rows read back as the numbers recorded, to the CSV's four decimals."""
    fleet = Fleet(2, [1, 2], np.zeros((2, 3)))
    recorder = Recorder(tmp_path, "tetrahedron", "acceleration", 50.0, fleet)
    rng = np.random.default_rng(5)
    ticks = []
    for k, huge in enumerate((1.0, 1e18)):
        p = rng.normal(0.0, 20.0, (3, 2))
        p[0, 1] = huge * p[0, 1]
        target, accel = rng.normal(0.0, 20.0, (3, 2)), np.array([[np.nan, 1.0]] * 3)
        active, sent = np.array([True, False]), np.array([1, 0])
        tick = Tick(0.02 * k, Phase.FORMATION, 0.02 * k, p, p, target, accel, active, sent)
        recorder.record(tick, 0.0)
        ticks.append(tick)
    recorder.close()
    with (tmp_path / "ticks.csv").open(newline="") as file:
        header, *rows = list(csv.reader(file))
    assert len(rows) == 2
    for tick, row in zip(ticks, rows, strict=True):
        cell = dict(zip(header, row, strict=True))
        for k in range(2):
            for name, value in zip("xyz", tick.p[:, k], strict=True):
                assert cell[f"{name}{k}"] == f"{value:.4f}"
            err = np.linalg.norm(tick.p[:, k] - tick.target[:, k])
            assert cell[f"err{k}"] == f"{err:.4f}"
            assert cell[f"ax{k}"] == ("" if k == 0 else "1.0000")
            assert (cell[f"active{k}"], cell[f"sent{k}"]) == (("1", "1") if k == 0 else ("0", "0"))
