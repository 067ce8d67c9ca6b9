"""A sweep's results on disk: one Parquet file per finished batch in the output directory,
written to a temporary name and renamed, so a killed sweep leaves only whole files and loses
only the batches in flight; the runs already there are what ``--resume`` skips."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from sim.sweep.runs import PER_UAV, SCALARS
from sim.sweep.spec import AXES

PART_GLOB = "part-*.parquet"

# One row per run: its id and seed, every axis (null where the sweep leaves the mission's
# value), every metric.
SCHEMA = pa.schema(
    [pa.field("run_id", pa.string()), pa.field("seed", pa.int64())]
    + [pa.field(a.name, pa.float64() if a.numeric else pa.string()) for a in AXES]
    + [pa.field(name, pa.list_(pa.float64())) for name in PER_UAV]
    + [pa.field(name, pa.float64()) for name in SCALARS]
    + [pa.field("success", pa.bool_())]
)


def has_results(directory: Path) -> bool:
    return any(directory.glob(PART_GLOB))


def write_batch(directory: Path, rows: list[dict[str, Any]]) -> Path:
    """Write one finished batch's rows as a Parquet file named after its first run."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"part-{rows[0]['run_id']}.parquet"
    tmp = path.with_suffix(".tmp")
    pq.write_table(pa.Table.from_pylist(rows, schema=SCHEMA), tmp)
    os.replace(tmp, path)
    return path


def read(directory: Path) -> pa.Table:
    """Every run in ``directory`` (an empty table when there is none)."""
    parts = sorted(directory.glob(PART_GLOB))
    if not parts:
        return SCHEMA.empty_table()
    return pa.concat_tables([pq.read_table(p, schema=SCHEMA) for p in parts])


def done_ids(directory: Path) -> set[str]:
    """The run ids already in ``directory``."""
    parts = sorted(directory.glob(PART_GLOB))
    return {i for p in parts for i in pq.read_table(p, columns=["run_id"])["run_id"].to_pylist()}
