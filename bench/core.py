"""Speed of the formation core, printed side by side in one run: ``python bench/core.py``.

1. wall time of the full six-run study (3 formations x 2 adjacency modes, 25 s at 1 ms, no figures);
2. one 25 s cube run at 1 ms: wall time and speed as a multiple of real time, compiled (numba)
   beside the same code interpreted as plain numpy (FORMATION_NO_JIT=1, a shorter run scaled);
3. per-step cost of law + attitude + dynamics for N = 8, 64, 512, 4096 on a dense graph.

Compilation happens once, before timing (numba caches it on disk).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs.core.formation import setup_from_mission  # noqa: E402
from gcs.core.mission import load_mission  # noqa: E402
from sim import study  # noqa: E402
from sim.model import inner  # noqa: E402
from sim.model.dynamics import airframe, initial_state  # noqa: E402
from sim.study import lockstep  # noqa: E402

MISSIONS = [ROOT / "missions" / f"{m}.toml" for m in ("tetrahedron", "octahedron", "cube")]


def cube_run(duration: float) -> float:
    """Wall seconds of one cube run of ``duration`` simulated seconds (after a warm-up)."""
    m = load_mission(MISSIONS[2])
    study.run(m.with_duration(0.01))
    t0 = time.perf_counter()
    study.run(m.with_duration(duration))
    return time.perf_counter() - t0


def six_runs() -> float:
    """Wall seconds of the paper's six runs."""
    runs = [load_mission(p).with_adjacency(a) for p in MISSIONS for a in ("constant", "weighted")]
    study.run(runs[0].with_duration(0.01))
    t0 = time.perf_counter()
    for m in runs:
        study.run(m)
    return time.perf_counter() - t0


def per_step_us(n: int, steps: int) -> float:
    """Microseconds per 1 ms step for ``n`` vehicles on a complete directed graph in range."""
    base = load_mission(MISSIONS[2])
    side = int(np.ceil(n ** (1 / 3)))
    grid = np.stack(np.unravel_index(np.arange(n), (side, side, side))).astype(float) * 4.0
    setup = setup_from_mission(base)._replace(
        links=np.ones((n, n)) - np.eye(n), offsets=np.ascontiguousarray(grid), range_m=1e6
    )
    rng = np.random.default_rng(0)
    x0 = initial_state(grid.T + rng.normal(size=(n, 3)), np.zeros((n, 3)))
    loop = inner.for_mission(base)
    af = airframe(base)
    trace = lockstep.new_trace(steps + 1, n)
    none = np.zeros((0, lockstep.DISTURBANCE_ROWS, n)), np.zeros((0, n, n))

    def steps_from_rest(count: int) -> None:
        state = lockstep.new_loop(x0.copy())
        lockstep.run_steps(setup, loop, af, state, 0, count, 1e-3, 1, none[0], trace, none[1])

    steps_from_rest(1)  # compiles
    t0 = time.perf_counter()
    steps_from_rest(steps)
    return (time.perf_counter() - t0) / steps * 1e6


def interpreted_cube_rt(duration: float) -> float:
    """Real-time factor of the cube run with the same code interpreted (no numba)."""
    code = (
        f"import sys; sys.path.insert(0, {str(ROOT)!r}); from bench.core import cube_run; "
        f"print(cube_run({duration}))"
    )
    env = dict(os.environ, FORMATION_NO_JIT="1")
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True, cwd=ROOT
    )
    return duration / float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps for the large N")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    figures: dict[str, float] = {}
    figures["six_run_study_s"] = six_runs()
    print(
        f"six-run study (3 formations x 2 adjacency, 25 s at 1 ms): "
        f"{figures['six_run_study_s']:.2f} s wall"
    )
    wall = cube_run(25.0)
    figures["cube_25s_wall_s"] = wall
    figures["cube_realtime_factor"] = 25.0 / wall
    figures["cube_realtime_factor_interpreted"] = interpreted_cube_rt(1.0)
    print(
        f"cube, 25 s at 1 ms: {wall:.3f} s wall = {25.0 / wall:.0f}x real time (compiled) | "
        f"{figures['cube_realtime_factor_interpreted']:.2f}x (same code interpreted, numpy)"
    )
    print("per-step cost, law + attitude + RK4, dense graph:")
    for n, steps in ((8, 5000), (64, 1000), (512, 50), (4096, 2 if args.quick else 5)):
        us = per_step_us(n, steps)
        figures[f"step_us_n{n}"] = us
        print(f"  N = {n:5d}: {us:10.1f} us/step  ({us / n:7.3f} us per vehicle)")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")


if __name__ == "__main__":
    main()
