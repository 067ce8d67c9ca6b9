"""The worked examples of docs/missions.md: a square pyramid of 5 and a ring of 12 load with the
geometry they claim and, flown offline, every vehicle reaches its slot."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from gcs.core import topology
from gcs.core.mission import Mission, load_mission
from sim.study import runner as study

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
EXAMPLES = ("square-pyramid", "ring-12")


def _load(name: str) -> Mission:
    return load_mission(MISSIONS / f"{name}.toml")


def _edge_lengths(mission: Mission) -> np.ndarray:
    off = mission.offsets()
    index = {vid: k for k, vid in enumerate(mission.vehicle_ids)}
    return np.array([np.linalg.norm(off[index[a]] - off[index[b]]) for a, b in mission.graph.edges])


def test_square_pyramid_geometry() -> None:
    m = _load("square-pyramid")
    assert m.n == 5
    assert m.graph.range_m == 8.0
    off = m.offsets()
    base, apex = off[:4], off[4]
    assert np.all(base[:, 2] == 0.0)
    sides = [np.linalg.norm(base[k] - base[(k + 1) % 4]) for k in range(4)]
    assert sides == pytest.approx([4.0] * 4)
    diagonals = [np.linalg.norm(base[0] - base[2]), np.linalg.norm(base[1] - base[3])]
    assert diagonals == pytest.approx([4.0 * math.sqrt(2)] * 2)
    assert apex[:2] == pytest.approx(base[:, :2].mean(axis=0))
    assert apex[2] == pytest.approx(4.0 / math.sqrt(2), abs=1e-9)
    # So the slanted edges are 4 m too: all 8 edges of the pyramid are b.
    assert [np.linalg.norm(apex - b) for b in base] == pytest.approx([4.0] * 4)
    assert _edge_lengths(m) == pytest.approx([4.0] * len(m.graph.edges))
    # The paper's helix, and starts spread near (0, 20, 0..3).
    assert m.target.type == "helix"
    assert m.target.pack() == pytest.approx([0.0, 0.0, 20.0, 0.1, 0.0, 4.0, 0.2])
    start = m.initial_positions
    assert np.all(np.abs(start[:, 0]) <= 5.0)
    assert np.all(np.abs(start[:, 1] - 20.0) <= 5.0)
    assert np.all((start[:, 2] >= 0.0) & (start[:, 2] <= 3.0))


def test_ring_12_geometry() -> None:
    m = _load("ring-12")
    assert m.n == 12
    off = m.offsets()
    assert np.all(off[:, 2] == 0.0)
    assert np.hypot(off[:, 0], off[:, 1]) == pytest.approx([6.0] * 12)
    angles = np.degrees(np.arctan2(off[:, 1], off[:, 0])) % 360.0
    assert angles == pytest.approx([30.0 * k for k in range(12)], abs=1e-6)
    ring = [[k, k % 12 + 1] for k in range(1, 13)]
    assert all(edge in m.graph.edges for edge in ring)
    assert len(m.graph.edges) > len(ring)  # plus chords
    ring_edge = 2 * 6.0 * math.sin(math.radians(15.0))
    lengths = _edge_lengths(m)
    assert lengths[: len(ring)] == pytest.approx([ring_edge] * len(ring))
    assert np.all(lengths <= m.graph.range_m)
    # No two vehicles start closer than the separation alarm.
    start = m.initial_positions
    gaps = [np.linalg.norm(start[i] - start[j]) for i, j in itertools.combinations(range(12), 2)]
    assert min(gaps) > m.limits.min_separation_m


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_graph_has_a_spanning_tree_in_range(name: str) -> None:
    m = _load(name)
    a = topology.adjacency(m.offsets().T, m.links(), m.graph.range_m, 0, 1.0, np.ones(m.n, bool))
    assert topology.has_spanning_tree(a)
    ev = topology.laplacian_eigenvalues(a)
    assert abs(ev[0]) < 1e-9
    assert np.all(ev[1:].real > 1e-9)


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_flies_into_formation(name: str) -> None:
    mission = _load(name)
    assert mission.control.law == "improved"
    result = study.run(mission.with_duration(15))
    assert result.diverged_at_s is None
    uavs = result.summary()["uavs"]
    assert [u["id"] for u in uavs] == mission.vehicle_ids
    for u in uavs:
        assert u["final_pos_err_m"] < 0.05, u
