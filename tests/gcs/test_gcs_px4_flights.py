"""Closed-loop conformance: each captured flight against PX4 SITL flown again against the emulator.

``../shared/px4/flights`` holds seven flights of the ground station at commit 0380234 against
PX4 SITL x4 (SIH). Each is flown again here, over real UDP, against the (PX4-like by default)
emulator with the same mission, law and command, the law configured as it was then
(tests/fixtures/px4/flights/missions). The figures are computed from both sides' ticks.csv by
the same code (sim.study.fit.flight_metrics) and compared as fleet means (the mean over the four
vehicles): the mean and RMS of the commanded acceleration's norm within 25 % of PX4's, the
RMSE after 10 s within 25 % above and 35 % below (RMSE_BOUNDS says why). Final errors are one
sample each of a process that wanders by as much as it is large (docs/px4-conformance.md,
"Flights"): they are compared in the table, not asserted.

The paper law's RMSE is the exception the docs explain: its only position feedback is the
switching term k2 sgn(e_hat), 2 m/s^2, against SIH's drag of 2 m/s^2 at the helix's 2 m/s, so
it sits on the edge between holding and losing the formation and its error grows with any
small disturbance the two sides do not share (PX4: 3.2 m and 1.9 m, the emulator 1.3-1.6 m and
0.6 m). For those the emulator must still be no easier than a third of PX4 and no harsher.

``python -m pytest tests/gcs/test_gcs_px4_flights.py -s`` prints the table of
docs/px4-conformance.md.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_harness import ROOT, flight_budget, station_for

from gcs.core.mission import load_mission
from sim.study import fit

pytestmark = pytest.mark.slow

MISSIONS = ROOT / "tests" / "fixtures" / "px4" / "flights" / "missions"
# folder -> (mission file, law, command), as ../shared/px4/flights/README.md lists them.
FLIGHTS = {
    "tetra-paper-accel": ("tetrahedron", "paper", "acceleration"),
    "tetra-improved-accel": ("tetrahedron", "improved", "acceleration"),
    "tetra-improved-attitude": ("tetrahedron", "improved", "attitude"),
    "tetra-improved-velocity": ("tetrahedron", "improved", "velocity"),
    "tetra-paper-velocity": ("tetrahedron", "paper", "velocity"),
    "hover-improved-accel": ("tetra-hover", "improved", "acceleration"),
    "line-improved-accel": ("tetra-line", "improved", "acceleration"),
}
FIGURES = ("rmse_after_10s_m", "final_err_m", "acc_norm_mean", "acc_norm_rms")
ASSERTED = ("rmse_after_10s_m", "acc_norm_mean", "acc_norm_rms")
# Bounds of ours / PX4's RMSE after 10 s. The improved law's: 25 % above, 35 % below, because
# one flight's RMSE moves by +-15 % from run to run and today's station brings each state to
# the tick's time, which the captured one did not (docs/px4-conformance.md, "Flights"); the
# paper law's: on the edge of the drag (above).
RMSE_BOUNDS = {"tetra-paper-accel": (0.3, 1.25), "tetra-paper-velocity": (0.3, 1.25)}
IMPROVED_RMSE_BOUNDS = (0.65, 1.25)


def fleet_means(metrics: list[fit.VehicleMetrics]) -> dict[str, float]:
    return {k: float(np.mean([getattr(m, k) for m in metrics])) for k in FIGURES}


@pytest.mark.asyncio
@pytest.mark.timeout(300)
@pytest.mark.parametrize("folder", list(FLIGHTS))
async def test_captured_flight_flown_again_matches_px4(
    emulator: Callable[..., Any], tmp_path: Path, folder: str
) -> None:
    name, law, command = FLIGHTS[folder]
    path = MISSIONS / f"{name}.toml"
    mission = load_mission(path).with_law(law)
    emu = await emulator(mission, path)
    station = station_for(mission, emu, tmp_path, command)
    report = await asyncio.wait_for(station.run(), flight_budget(mission))
    # The line flight's target ends on its fence (x = 60 m at 20 s), so its leading vehicles
    # touch the fence at the end, as in the captured flight: degraded, for that reason only.
    fence_only = folder == "line-improved-accel" and all(
        why == ["outside the geofence"] for why in report["reasons"].values()
    )
    assert report["outcome"] == "ok" or (report["outcome"] == "degraded" and fence_only), (
        report["failure"],
        report["reasons"],
        station.console.file.getvalue()[-3000:],  # type: ignore[attr-defined]
    )
    ours = fleet_means(fit.flight_metrics(fit.read_ticks(tmp_path / "ticks.csv")))
    ticks = fit.load_flight(folder).ticks
    assert ticks is not None
    theirs = fleet_means(fit.flight_metrics(ticks))
    print(
        f"\n| `{folder}` | "
        + " | ".join(f"{theirs[k]:.2f} / {ours[k]:.2f}" for k in FIGURES)
        + " |"
    )
    for key in ASSERTED:
        if key == "rmse_after_10s_m":
            lo, hi = RMSE_BOUNDS.get(folder, IMPROVED_RMSE_BOUNDS)
            assert lo <= ours[key] / theirs[key] <= hi, (key, ours, theirs)
        else:
            assert ours[key] == pytest.approx(theirs[key], rel=0.25), (key, ours, theirs)
