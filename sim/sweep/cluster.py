"""A sweep's runs on Dask distributed: an embedded LocalCluster of worker processes bound to
127.0.0.1 (no dashboard), or an existing cluster's scheduler. Runs go in batches, one task
each, so the scheduler's per-task cost is shared by the batch; every worker compiles the core
once before its first batch (:func:`sim.sweep.runs.warm_up`, a worker plugin: workers that
join later warm up too)."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from dask.distributed import Client, LocalCluster, Worker, WorkerPlugin, as_completed

from sim.sweep.runs import Base, run_batch, warm_up
from sim.sweep.spec import RunSpec

LOCAL_HOST = "127.0.0.1"
MAX_BATCH = 8  # runs per task at most: a killed sweep loses at most this many per worker
BATCHES_PER_WORKER = 4  # at least this many tasks per worker, to balance uneven runs


@contextmanager
def connect(scheduler: str | None, workers: int | None) -> Iterator[Client]:
    """A client of ``scheduler`` (tcp://HOST:8786), or of a LocalCluster of ``workers``
    single-threaded worker processes (default: one per core) on 127.0.0.1, closed on exit."""
    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    with (
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host=LOCAL_HOST,
            scheduler_port=0,
            dashboard_address=None,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


class WarmUp(WorkerPlugin):
    """Compiles the core on a worker as it joins (or at once, on those already there)."""

    name = "formation-sweep-warm-up"

    def __init__(self, base: Base) -> None:
        self.base = base

    def setup(self, worker: Worker) -> None:
        warm_up(self.base)


def warm(client: Client, base: Base) -> None:
    """Compile the core on every worker, now and on each that joins later."""
    client.register_plugin(WarmUp(base))


def batches(specs: list[RunSpec], workers: int, size: int | None = None) -> list[list[RunSpec]]:
    """``specs`` cut into batches of ``size`` (default: enough tasks per worker to balance,
    at most MAX_BATCH runs each)."""
    if size is None:
        size = max(1, min(MAX_BATCH, math.ceil(len(specs) / (workers * BATCHES_PER_WORKER))))
    return [specs[i : i + size] for i in range(0, len(specs), size)]


def run(
    client: Client,
    base: Base,
    work: list[list[RunSpec]],
    on_batch: Callable[[list[dict[str, Any]]], None],
) -> None:
    """Run every batch, hand each batch's rows to ``on_batch`` as it finishes (in the order
    they finish)."""
    shared = client.scatter(base, broadcast=True)
    futures = [client.submit(run_batch, shared, batch, pure=False) for batch in work]
    for future in as_completed(futures):
        on_batch(future.result())
        future.release()


def worker_count(client: Client) -> int:
    return max(1, len(client.scheduler_info()["workers"]))
