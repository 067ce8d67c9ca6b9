"""Robustness sweeps (issue 13): a sweep on a real LocalCluster of 2 worker processes gives the
same metrics as its runs done one by one in-process; a sweep killed (SIGKILL) mid-way and
resumed ends with each run exactly once; a bad sweep file gets one clear line."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("dask.distributed")
pytest.importorskip("pyarrow")

from gcs.bundled import missions_dir
from gcs.core.mission import load_mission
from sim.__main__ import main
from sim.study import lockstep, runner
from sim.sweep import cli, cluster, report, runs, store
from sim.sweep.spec import expand, load_sweep, parse_sweep

ROOT = Path(__file__).resolve().parents[2]
CI_SWEEP = ROOT / "sweeps" / "ci.toml"


def same(a: Any, b: Any) -> bool:
    """Equal, NaN equal to NaN, lists element by element."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


@pytest.fixture(scope="module")
def client() -> Iterator[Any]:
    with cluster.connect(None, 2) as c:
        yield c


@pytest.mark.timeout(120)
def test_a_sweep_on_two_workers_gives_the_runs_in_process(client: Any, tmp_path: Path) -> None:
    sweep = load_sweep(CI_SWEEP)
    base = cli.base_of(sweep, CI_SWEEP, missions_dir())
    specs = expand(sweep)
    assert len(specs) == 24 and len({s.run_id for s in specs}) == 24
    assert cluster.worker_count(client) == 2
    written: list[list[dict[str, Any]]] = []

    def on_batch(rows: list[dict[str, Any]]) -> None:
        store.write_batch(tmp_path, rows)
        written.append(rows)

    cluster.warm(client, base)
    cluster.run(client, base, cluster.batches(specs, 2, 3), on_batch)
    assert len(written) == 8
    alone = {s.run_id: runs.execute(base, s) for s in specs}
    rows = store.read(tmp_path).to_pylist()
    assert sorted(r["run_id"] for r in rows) == sorted(alone)
    for row in rows:
        expected = alone[row["run_id"]]
        assert set(row) == set(expected)
        wrong = [k for k in row if not same(row[k], expected[k])]
        assert not wrong, (row["run_id"], wrong)
    # the axes the sweep varies reach the runs, and the switching drops edges
    assert {r["law"] for r in rows} == {"paper", "improved"}
    uptimes: dict[float, list[float]] = {}
    for r in rows:
        uptimes.setdefault(r["edge_drop_per_s"], []).append(r["spanning_tree_uptime"])
    assert min(uptimes[0.0]) == 1.0 and min(uptimes[0.5]) < 1.0, uptimes
    assert {r["edge_loss"] for r in rows} == {0.0, 0.3}
    # and the report reads them: a table per law, the figures beside them
    assert main(["sweep-report", str(tmp_path), "--by", "law"]) == 0
    assert (tmp_path / "heatmap-conditions-law.png").is_file()
    assert main(["sweep-report", str(tmp_path), "--x", "gains"]) == 2
    assert main(["sweep-report", str(tmp_path), "--only", "law=paper", "--no-figures"]) == 0
    assert main(["sweep-report", str(tmp_path), "--only", "law=fast"]) == 2


KILL_SWEEP = """
name = "kill"
mission = "tetrahedron"
duration_s = 5.0
step_s = 0.002
seeds = 6
[grid]
law = ["paper", "improved"]
conditions = ["paper", "px4"]
"""


def await_condition(check: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


@pytest.mark.timeout(180)
def test_a_killed_sweep_resumes_with_each_run_once(tmp_path: Path) -> None:
    path = tmp_path / "kill.toml"
    path.write_text(KILL_SWEEP)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "sim", "sweep", str(path), "--workers", "2", "--batch", "1"]
    command += ["--out", str(out)]
    proc = subprocess.Popen(
        command,
        cwd=ROOT,
        start_new_session=True,  # its own process group: the workers die with it
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        await_condition(
            lambda: store.has_results(out) or proc.poll() is not None, 120, "a first batch"
        )
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        assert proc.stderr is not None
        err = proc.stderr.read().decode()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL, err
    ids = [s.run_id for s in expand(load_sweep(path))]
    before = store.done_ids(out)
    assert 0 < len(before) < len(ids)
    resumed = subprocess.run(
        [*command, "--resume"], cwd=ROOT, capture_output=True, text=True, timeout=150
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"{len(before)} already in" in resumed.stdout
    got = store.read(out)["run_id"].to_pylist()
    assert sorted(got) == sorted(ids)  # every run exactly once


@pytest.mark.timeout(60)
def test_a_sweep_will_not_write_over_results(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store.write_batch(tmp_path, [runs.execute(*_first_run())])
    assert main(["sweep", str(CI_SWEEP), "--out", str(tmp_path)]) == 2
    assert "--resume" in capsys.readouterr().err


def _first_run() -> tuple[runs.Base, Any]:
    sweep = load_sweep(CI_SWEEP)
    return cli.base_of(sweep, CI_SWEEP, missions_dir()), expand(sweep)[0]


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("text", "key", "expected"),
    [
        ('name = "x"\nmission = "tetrahedron"\n[grid]\nlaw = ["fast"]\n', "grid.law[0]", "'paper'"),
        ('name = "x"\nmission = "tetrahedron"\n[grid]\nwind = [1.0]\n', "grid.wind", "unknown"),
        (
            'name = "x"\nmission = "tetrahedron"\n[random]\nsamples = 2\n'
            "eta = { min = 3.0, max = 1.0 }\n",
            "random.eta.max",
            "expected a value >= min",
        ),
        ('name = "x"\nmission = "no-such-shape"\n', "mission", "expected a mission"),
        (
            'name = "x"\nmission = "tetrahedron"\n[random]\nsamples = 2\nrange_m = [-1.0]\n',
            "random.range_m[0]",
            "greater than 0",
        ),
        ('name = "x"\nmission = "tetrahedron"\nseeds = 0\n', "seeds", "greater than or equal"),
        (  # a value inside the sweep's bounds but outside the mission's
            'name = "x"\nmission = "tetrahedron"\n[grid]\neta = [5.0, 500.0]\n',
            "the run with eta = 500.0: graph.eta",
            "less than or equal to 100",
        ),
        ('name = "x"\nmission = [\n', "not valid TOML", ""),
        ('name = "x"\nmission = "cube"\n[grid]\nn = [6]\n', "grid.n", "an axis shape beside"),
        (
            'name = "x"\nmission = "cube"\n[grid]\nshape = ["ring", "tetrahedron"]\nn = [5]\n',
            "the run with shape = tetrahedron, n = 5: n: a tetrahedron has 4 vehicles",
            "got 5",
        ),
        (
            'name = "x"\nmission = "cube"\n[random]\nsamples = 2\nedge_down_s = [1.0]\n',
            "random.edge_down_s",
            "an axis edge_period_s beside",
        ),
    ],
)
def test_a_bad_sweep_file_gets_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str, expected: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"{path}: {key}") and expected in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


def test_expansion_is_fixed_by_the_file_and_ids_by_the_runs() -> None:
    data = {
        "name": "x",
        "mission": "tetrahedron",
        "seeds": [3, 4],
        "grid": {"law": ["paper", "improved"]},
        "random": {"samples": 5, "seed": 1, "k1_scale": {"min": 0.5, "max": 2.0}},
    }
    a, b = expand(parse_sweep(data, "a")), expand(parse_sweep(data, "b"))
    assert [s.run_id for s in a] == [s.run_id for s in b] and len(a) == 20
    assert {s.seed for s in a} == {3, 4}
    assert all(0.5 <= float(s.axes["k1_scale"] or 0) <= 2.0 for s in a)
    longer = expand(parse_sweep({**data, "duration_s": 5.0}, "c"))
    assert not {s.run_id for s in a} & {s.run_id for s in longer}


def test_the_switching_schedule_is_a_seeded_markov_chain() -> None:
    links = np.ones((4, 4)) - np.eye(4)
    draw = [runs.markov_schedule(links, 0.5, 1.0, 200, 1.0, np.random.default_rng(9)) for _ in "ab"]
    assert np.array_equal(draw[0], draw[1])
    assert draw[0][0].sum() == links.sum() and not draw[0][:, np.eye(4, dtype=bool)].any()
    live = draw[0][1:].sum() / (199 * links.sum())  # stationary: return / (drop + return)
    p_drop, p_return = 1 - math.exp(-0.5), 1 - math.exp(-1.0)
    assert abs(live - p_return / (p_drop + p_return)) < 0.05


def test_the_report_bins_a_random_axis() -> None:
    n = 60
    rows: dict[str, list[Any]] = {a: [None] * n for a in runs.AXIS_NAMES}
    rows.update(
        run_id=[str(k) for k in range(n)],
        seed=[0] * n,
        law=["paper", "improved"] * (n // 2),
        k1_scale=list(np.linspace(0.5, 2.0, n)),
        success=[k % 2 == 1 for k in range(n)],
        worst_rmse_m=[1.0] * n,
        worst_rmse_after_10s_m=[0.1] * n,
    )
    assert report.columns(rows) == ["law", "k1_scale"]
    levels = report.levels(rows)
    assert [lv.success_rate for lv in levels if lv.axis == "law"] == [1.0, 0.0]
    assert len([lv for lv in levels if lv.axis == "k1_scale"]) == report.BINS
    xs, _, cells = report.grid(rows, "law", "k1_scale")
    assert cells.shape == (2, report.BINS, 2) and xs == ["improved", "paper"]


def test_the_report_sets_settling_against_the_formation_size() -> None:
    rows: dict[str, list[Any]] = {
        "law": ["paper", "paper", "improved", "improved", "improved"],
        "rmse_m": [[1.0] * 4, [1.0] * 8, [1.0] * 4, [1.0] * 4, [1.0] * 8],
        "worst_settling_s": [math.nan, 20.0, 3.0, 5.0, 4.0],
    }
    by_n = report.settling_by_n(rows)
    sizes, stats = by_n["improved"]
    assert sizes == [4, 8] and stats[0].tolist() == [4.0, 4.0] and stats[2].tolist() == [1, 1]
    sizes, stats = by_n["paper"]
    assert math.isnan(stats[0, 0]) and stats[2].tolist() == [0.0, 1.0]


def test_axis_values_reach_the_mission_and_the_run() -> None:
    sweep = load_sweep(CI_SWEEP)
    base = cli.base_of(sweep, CI_SWEEP, missions_dir())
    axes: dict[str, Any] = {a: None for a in runs.AXIS_NAMES}
    axes.update(conditions="px4", delay_s=0.06, k2_scale=0.5, eta=2.0, estimator_scale=0.0)
    p = runs.prepare(base, runs.RunSpec("x", 0, axes))
    assert p.delay_samples == 3  # 60 ms at the 50 Hz of px4 conditions
    assert p.state_delay_samples == 0
    later = runs.prepare(base, runs.RunSpec("x", 0, {**axes, "state_delay_s": 0.1}))
    assert later.state_delay_samples == 5 and later.delay_samples == 3
    assert p.mission.control.k2 == [1.0, 1.0, 1.0] and p.mission.graph.eta == 2.0
    assert p.mission.run.duration_s == 3.0 and p.link_schedule is None
    # the estimate's errors scaled to nothing, or left as the mission has them
    quiet = runs.execute(base, runs.RunSpec("x", 0, axes))
    noisy = runs.execute(base, runs.RunSpec("x", 0, {**axes, "estimator_scale": None}))
    assert quiet["rmse_m"] != noisy["rmse_m"]


def test_a_generated_shape_and_a_random_graph_reach_the_run() -> None:
    """``shape`` and ``n`` fly `mission new`'s mission; ``graph_p`` replaces its edges by a
    seeded random directed graph, held for the whole run, the same for the same seed."""
    sweep = load_sweep(CI_SWEEP)
    base = cli.base_of(sweep, CI_SWEEP, missions_dir())
    axes: dict[str, Any] = {a: None for a in runs.AXIS_NAMES}
    axes.update(shape="ring", n=6, graph_p=0.4)
    p = [runs.prepare(base, runs.RunSpec("x", seed, axes)) for seed in (1, 1, 2)]
    assert p[0].mission.n == 6 and p[0].mission.run.duration_s == 3.0
    schedule = p[0].link_schedule
    assert schedule is not None and schedule.shape[1:] == (6, 6)
    assert (schedule == schedule[0]).all() and not np.diag(schedule[0]).any()
    assert 0 < schedule[0].sum() < 30
    assert p[1].link_schedule is not None and np.array_equal(schedule, p[1].link_schedule)
    assert p[2].link_schedule is not None and not np.array_equal(schedule, p[2].link_schedule)
    row = runs.execute(base, runs.RunSpec("x", 1, axes))
    assert len(row["rmse_m"]) == 6 and 0.0 <= row["spanning_tree_uptime"] <= 1.0


def test_the_periodic_schedule_takes_each_edge_down_its_share_of_every_period() -> None:
    links = np.ones((5, 5)) - np.eye(5)
    rngs = [np.random.default_rng(3) for _ in "ab"]
    draw = [runs.periodic_schedule(links, 4.0, 1.0, 400, 1.0, rng) for rng in rngs]
    assert np.array_equal(draw[0], draw[1]) and not draw[0][:, np.eye(5, dtype=bool)].any()
    down = 1.0 - draw[0].sum(axis=0)[links > 0] / 400  # per edge: 1 chunk of every 4
    assert np.allclose(down, 0.25)
    assert len({tuple(draw[0][:4, i, j]) for i, j in zip(*np.nonzero(links), strict=True)}) > 1


def test_per_edge_loss_takes_edges_out_of_the_law_samples_it_hits() -> None:
    """No loss flies as the run without it; some loss changes the run, the same way for the
    same seed; the edges of a lost sample are out of the graph, so with every edge lost the
    vehicles fly on their own tracking terms."""
    mission = load_mission(ROOT / "missions" / "tetrahedron.toml")
    mission = mission.model_copy(update={"run": mission.run.model_copy(update={"duration_s": 2.0})})
    plain = runner.run(mission, seed=4).trace.p
    assert np.array_equal(runner.run(mission, seed=4, edge_loss=0.0).trace.p, plain)
    lossy = [runner.run(mission, seed=4, edge_loss=0.5).trace.p for _ in "ab"]
    assert np.array_equal(lossy[0], lossy[1]) and not np.array_equal(lossy[0], plain)
    alone = runner.run(mission, seed=4, edge_loss=0.999999).trace.p
    unlinked = mission.model_copy(update={"graph": mission.graph.model_copy(update={"edges": []})})
    assert np.allclose(alone, runner.run(unlinked, seed=4).trace.p, atol=1e-9)


def test_a_delay_line_gives_what_went_in_its_depth_pushes_ago() -> None:
    pipe = np.zeros((3, 1))
    out = [lockstep._through(pipe, np.array([v]), v == 1.0)[0] for v in (1.0, 2.0, 3.0, 4.0)]
    assert out == [1.0, 1.0, 1.0, 2.0]  # at rest on the first value, then two pushes late


def test_a_state_delay_is_felt_and_grows_the_error() -> None:
    """The law seeing states late: the same as no delay at 0, worse the later."""
    mission = load_mission(ROOT / "missions" / "tetrahedron.toml")
    mission = mission.model_copy(update={"run": mission.run.model_copy(update={"duration_s": 6.0})})
    runs_at = {
        d: runner.run(mission, conditions="px4", seed=2, state_delay_samples=d) for d in (0, 5)
    }
    plain = runner.run(mission, conditions="px4", seed=2)
    assert np.array_equal(runs_at[0].trace.p, plain.trace.p)
    rmse = {d: float(np.sqrt(np.mean(r.seen_err[-1000:] ** 2))) for d, r in runs_at.items()}
    assert rmse[5] > 1.2 * rmse[0], rmse
