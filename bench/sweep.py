"""Speed of a robustness sweep on Dask (issue 13): ``python -m bench sweep``.

1. the runs one by one in this process (the cost of a run itself);
2. the same runs on a LocalCluster of 1 and of 2 worker processes: runs/s once the workers are
   up and warm (cluster start and warm-up timed apart);
3. the overheads, per run: of a worker process (the runs timed inside one task on the
   1-worker cluster, minus in this process), of the scheduler (the 1-worker sweep's wall time
   minus that); and the round trip of an empty task.

The runs: ``sweeps/bench.toml`` (tetrahedron, 10 s at 2 ms, both laws, both conditions).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs.bundled import missions_dir  # noqa: E402
from sim.sweep import cli, cluster, runs  # noqa: E402
from sim.sweep.spec import expand, load_sweep  # noqa: E402

SWEEP = ROOT / "sweeps" / "bench.toml"
EMPTY_TASKS = 200


def _nothing(k: int) -> int:
    return k


def _timed(base: runs.Base, specs: list[runs.RunSpec]) -> float:
    """Wall seconds of a batch run where this is called (in a worker: no scheduler between)."""
    t0 = time.perf_counter()
    runs.run_batch(base, specs)
    return time.perf_counter() - t0


def main() -> int:
    sweep = load_sweep(SWEEP)
    base = cli.base_of(sweep, SWEEP, missions_dir())
    specs = expand(sweep)
    runs.warm_up(base)
    t0 = time.perf_counter()
    for spec in specs:
        runs.execute(base, spec)
    alone = (time.perf_counter() - t0) / len(specs)
    print(f"{len(specs)} runs ({SWEEP.relative_to(ROOT)}), in this process: {alone:.3f} s/run")
    per_run: dict[int, float] = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        with cluster.connect(None, workers) as client:
            up = time.perf_counter() - t0
            t0 = time.perf_counter()
            cluster.warm(client, base)
            warm = time.perf_counter() - t0
            t0 = time.perf_counter()
            cluster.run(client, base, cluster.batches(specs, workers), lambda rows: None)
            wall = time.perf_counter() - t0
            per_run[workers] = wall / len(specs)
            print(
                f"{workers} worker(s): {len(specs) / wall:.2f} runs/s "
                f"(cluster up in {up:.1f} s, warm-up {warm:.1f} s, runs {wall:.1f} s)"
            )
            if workers == 1:
                inside = client.submit(_timed, base, specs, pure=False).result() / len(specs)
                t0 = time.perf_counter()
                client.gather(client.map(_nothing, range(EMPTY_TASKS), pure=False))
                task = (time.perf_counter() - t0) / EMPTY_TASKS
    scheduler = per_run[1] - inside
    print(
        f"per run at 1 worker: {inside:.3f} s inside a worker process "
        f"({(inside - alone) * 1e3:+.1f} ms beside this process), scheduler overhead "
        f"{scheduler * 1e3:.1f} ms ({scheduler / inside:.1%} of a run); "
        f"an empty task's round trip {task * 1e3:.2f} ms"
    )
    print(f"speed-up 2 workers / 1: {per_run[1] / per_run[2]:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
