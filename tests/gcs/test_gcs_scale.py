"""Issue 12's flight at MAVLink's scale: 254 emulated vehicles over real UDP, one station.

A grid from ``python -m gcs mission new`` (everything in range of its neighbours, 952 edges),
the whole fleet behind one UDP port as behind a MAVLink router, the minimal stream set. The
emulator keeps real time at 254 vehicles on a 2-core machine shared with the station, but with
little margin (78-93 % of a core in flight, README "Ground station"), so it runs at half speed
and the station follows its clock; the station's own cost at this size is measured by
``python -m bench gcs``, not here.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from e2e_harness import ROOT, flight_budget, station_for

from gcs.core.mission import load_mission

N = 254
SPEED = 0.5


@pytest.mark.slow
@pytest.mark.asyncio
@pytest.mark.timeout(600)
async def test_254_vehicles_fly_a_grid_and_all_land(
    emulator: Callable[..., Any], tmp_path: Path
) -> None:
    path = tmp_path / "grid.toml"
    new = [sys.executable, "-m", "gcs", "mission", "new", "grid", "--n", str(N)]
    new += ["--target", "hover", "--duration", "20", "-o", str(path)]
    subprocess.run(new, check=True, cwd=ROOT, capture_output=True, timeout=120)
    mission = load_mission(path)
    emu = await emulator(
        mission, path, ["--no-gcs-link", "--truth-port", "0"], shared=True, speed=SPEED
    )
    station = station_for(mission, emu, tmp_path, "acceleration", streams="minimal")
    report = await asyncio.wait_for(station.run(), flight_budget(mission, SPEED))
    after = sorted(v["pos_rmse_after_10s_m"] or float("inf") for v in report["vehicles"])
    print(
        f"\n{N} vehicles: {report['outcome']}; RMSE after 10 s median {after[N // 2]:.3f} m, "
        f"max {after[-1]:.3f} m; tick jitter {report['tick_jitter_ms']}; "
        f"overruns {report['overruns']}; messages {report['messages_received']}"
    )
    assert report["outcome"] == "ok", (report["failure"], station.console.file.getvalue())
    assert report["landed_disarmed"] and report["released"] == []
    assert len(report["vehicles"]) == N and report["malformed_datagrams"] == 0
    assert after[-1] < 0.5, after[-10:]
