"""gcs.core.shapes: each shape's geometry, graphs with a spanning tree for any N, starts that keep
the vehicles apart, and the range that keeps every edge in range on the way."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.core import shapes, topology

EDGE = 4.0


def _links(edges: np.ndarray, n: int) -> np.ndarray:
    links = np.zeros((n, n))
    links[edges[:, 1], edges[:, 0]] = 1.0  # [from, to]: links[to, from]
    return links


def _lengths(points: np.ndarray) -> list[float]:
    return [float(np.linalg.norm(a - b)) for a, b in itertools.combinations(points, 2)]


def _points(shape: str, n: int, edge: float) -> np.ndarray:
    """The shape at about ``n`` vehicles (its own count for the solids)."""
    solids = {"tetrahedron": shapes.tetrahedron, "octahedron": shapes.octahedron}
    if shape in shapes.FIXED_N:
        return solids.get(shape, shapes.cube)(edge)
    if shape == "grid":
        return shapes.grid(n, edge, math.ceil(math.sqrt(n)))
    if shape == "prism":
        return shapes.prism(max(3, n // 2), 2, edge)
    many = {"ring": shapes.ring, "line": shapes.line, "sphere": shapes.sphere}
    return many[shape](max(n, 3), edge)


def test_the_regular_solids() -> None:
    assert _lengths(shapes.tetrahedron(EDGE)) == pytest.approx([EDGE] * 6)
    octahedron = sorted(_lengths(shapes.octahedron(EDGE)))
    assert octahedron == pytest.approx([EDGE] * 12 + [EDGE * math.sqrt(2)] * 3)
    cube = sorted(_lengths(shapes.cube(EDGE)))
    assert cube[:12] == pytest.approx([EDGE] * 12)
    assert cube[12:24] == pytest.approx([EDGE * math.sqrt(2)] * 12)
    assert cube[24:] == pytest.approx([EDGE * math.sqrt(3)] * 4)


def test_ring_line_grid_prism() -> None:
    ring = shapes.ring(12, EDGE)
    assert np.hypot(ring[:, 0], ring[:, 1]) == pytest.approx(
        [EDGE / (2 * math.sin(math.pi / 12))] * 12
    )
    assert np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1) == pytest.approx([EDGE] * 12)
    assert np.diff(shapes.line(5, EDGE)[:, 0]) == pytest.approx([EDGE] * 4)
    grid = shapes.grid(7, EDGE, 3)
    assert grid[:, :2].tolist() == [[x * EDGE, y * EDGE] for y in range(3) for x in range(3)][:7]
    prism = shapes.prism(5, 3, EDGE)
    assert len(prism) == 15 and sorted(set(prism[:, 2])) == pytest.approx([0, EDGE, 2 * EDGE])
    assert shapes.min_distance(prism)[0] == pytest.approx(EDGE)


@pytest.mark.parametrize("shape", shapes.SHAPES)
def test_edge_is_the_shortest_distance_and_place_sets_the_base(shape: str) -> None:
    points = shapes.place(_points(shape, 12, EDGE))
    assert shapes.min_distance(points)[0] == pytest.approx(EDGE)
    lo, hi = points.min(axis=0), points.max(axis=0)
    assert lo[2] == pytest.approx(0.0)
    assert (lo[:2] + hi[:2]) == pytest.approx([0.0, 0.0], abs=1e-9)


@pytest.mark.parametrize("shape", [*shapes.FIXED_N, "ring", "line", "grid", "prism"])
def test_nearest_edges_are_the_shapes_own_edges(shape: str) -> None:
    """Below sqrt(2) x the edge: the square's diagonals are not neighbours."""
    points = _points(shape, 9, EDGE)
    edges = shapes.nearest_edges(points)
    assert shapes.edge_lengths(edges, points) == pytest.approx([EDGE] * len(edges))
    pairs = {tuple(e) for e in edges.tolist()}
    assert all((b, a) in pairs for a, b in pairs)  # both ways


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(shapes.SHAPES),
    st.integers(2, 120),
    st.floats(0.5, 20.0),
    st.sampled_from(shapes.GRAPHS),
    st.integers(0, 7),
)
def test_every_graph_has_a_spanning_tree(
    shape: str, n: int, edge: float, graph: str, chords: int
) -> None:
    points = _points(shape, n, edge)
    count = len(points)
    edges = (
        shapes.nearest_edges(points)
        if graph == "nearest"
        else shapes.ring_edges(count, chords % count)
    )
    assert edges.min() >= 0 and edges.max() < count
    assert np.all(edges[:, 0] != edges[:, 1])
    assert len({tuple(e) for e in edges.tolist()}) == len(edges)  # no edge twice
    roots = topology.spanning_tree_roots(_links(edges, count))
    # both-way neighbours and a directed ring: every vehicle reaches every other
    assert roots.tolist() == list(range(count))


def test_spanning_tree_roots() -> None:
    chain = _links(np.array([[0, 1], [1, 2]]), 3)
    assert topology.spanning_tree_roots(chain).tolist() == [0]
    cycle_then_tail = _links(np.array([[0, 1], [1, 0], [1, 2], [3, 2]]), 4)
    assert topology.spanning_tree_roots(cycle_then_tail).size == 0
    two_roots = _links(np.array([[0, 1], [1, 0], [1, 2], [2, 3]]), 4)
    assert topology.spanning_tree_roots(two_roots).tolist() == [0, 1]


def test_ring_edges() -> None:
    ring = shapes.ring_edges(6, 0).tolist()
    assert ring == [[k, (k + 1) % 6] for k in range(6)]
    assert shapes.ring_edges(6, 2).tolist()[6:] == [[k, (k + 2) % 6] for k in range(6)]
    assert len(shapes.ring_edges(6, 1)) == 6  # a step of 1 is the ring itself


def test_ground_grid_spans_the_footprint() -> None:
    line = shapes.line(20, EDGE)[:, :2]
    spots = shapes.ground_grid(20, 2.0, line)
    assert np.all(spots[:, 2] == 0.0)
    assert spots[:, :2] == pytest.approx(line)  # a line starts as the same line
    square = shapes.ground_grid(9, 2.0, np.array([[5.0, 5.0], [5.5, 5.5]]))
    assert shapes.min_distance(square)[0] == pytest.approx(2.0)
    assert square[:, :2].mean(axis=0) == pytest.approx([5.25, 5.25])


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 60), st.integers(0, 2**32 - 1))
def test_assigned_starts_keep_apart_flown_in_step(n: int, seed: int) -> None:
    """No pair would gain by swapping; flown in step, no two vehicles come closer than the
    shorter of their start and slot gaps over sqrt(2), and no edge is longer than R."""
    rng = np.random.default_rng(seed)
    goals = shapes.sphere(n, 3.0) + rng.normal(0.0, 0.3, (n, 3)) + [0.0, 20.0, 4.0]
    spots = shapes.ground_grid(n, 2.0, goals[:, :2])
    starts = shapes.assign(rng.permutation(spots), goals)
    assert sorted(map(tuple, starts.tolist())) == sorted(map(tuple, spots.tolist()))
    ds = starts[:, None, :] - starts[None, :, :]
    dg = goals[:, None, :] - goals[None, :, :]
    assert np.einsum("ijk,ijk->ij", ds, dg).min() >= -1e-6
    bound = min(shapes.min_distance(starts)[0], shapes.min_distance(goals)[0]) / math.sqrt(2)
    edges = shapes.nearest_edges(goals)
    reach = shapes.range_for(edges, starts, goals)
    for t in np.linspace(0.0, 1.0, 21):
        p = (1.0 - t) * starts + t * goals
        assert shapes.min_distance(p)[0] >= bound - 1e-9
        assert shapes.edge_lengths(edges, p).max() <= reach + 1e-9
