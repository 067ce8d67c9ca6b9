"""Graph: Eq. 37 weights, range gating, Laplacian (Eq. 3), spanning tree, eigenvalues."""

import numpy as np
import pytest

from gcs.core import topology
from gcs.core.mission import load_mission

ALL = np.ones(3, dtype=np.bool_)
# 0 hears 1 and 2; 1 hears 2; vehicle 2 is the root
LINKS = np.array([[0, 1, 1], [0, 0, 1], [0, 0, 0]], dtype=float)
P = np.array([[0.0, 3.0, 0.0], [0.0, 0.0, 4.0], [0.0, 0.0, 0.0]])  # |01| = 3, |02| = 4, |12| = 5


def test_constant_adjacency_is_gated_by_range():
    a = topology.adjacency(P, LINKS, 4.5, topology.CONSTANT, 5.0, ALL)
    # the 1-2 edge is 5 m long, beyond R = 4.5 m
    assert a.tolist() == [[0, 1, 1], [0, 0, 0], [0, 0, 0]]


def test_weighted_adjacency_is_eq_37():
    a = topology.adjacency(P, LINKS, 6.0, topology.WEIGHTED, 5.0, ALL)
    assert a[0, 1] == pytest.approx(np.exp(-5.0 * 3.0 / 6.0))
    assert a[0, 2] == pytest.approx(np.exp(-5.0 * 4.0 / 6.0))
    assert a[1, 2] == pytest.approx(np.exp(-5.0 * 5.0 / 6.0))
    assert a[2].sum() == 0.0


def test_inactive_vehicles_leave_the_graph():
    a = topology.adjacency(P, LINKS, 10.0, topology.CONSTANT, 5.0, np.array([1, 0, 1], np.bool_))
    assert a.tolist() == [[0, 0, 1], [0, 0, 0], [0, 0, 0]]


def test_laplacian_rows_sum_to_zero_and_degree_is_eq_2():
    a = topology.adjacency(P, LINKS, 6.0, topology.WEIGHTED, 5.0, ALL)
    lap = topology.laplacian(a)
    np.testing.assert_allclose(lap.sum(axis=1), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.diag(lap), a.sum(axis=1))


def test_spanning_tree_root_and_its_absence():
    assert topology.spanning_tree_root(LINKS) == 2
    two_roots = np.array([[0, 1, 1], [0, 0, 0], [0, 0, 0]], dtype=float)  # 1 and 2 both roots
    assert not topology.has_spanning_tree(two_roots)
    # a directed ring has every vehicle as a root
    ring = np.roll(np.eye(5), 1, axis=1)
    assert topology.has_spanning_tree(ring)
    assert topology.spanning_tree_root(np.zeros((0, 0))) is None
    assert topology.spanning_tree_root(np.zeros((1, 1))) == 0
    # Of the vehicles ``among``, an index into the whole matrix; none of no vehicles.
    assert topology.spanning_tree_root(LINKS, np.zeros(3, dtype=bool)) is None
    assert topology.spanning_tree_root(LINKS, np.array([True, True, False])) == 1
    assert topology.spanning_tree_root(two_roots, np.array([True, False, True])) == 2
    assert topology.spanning_tree_root(two_roots, np.array([False, True, True])) is None
    with pytest.raises(ValueError, match="expected"):  # read unchecked by the compiled search
        topology.spanning_tree_root(LINKS, np.ones(2, dtype=bool))


def _roots_by_closure(a: np.ndarray) -> set[int]:
    """Every vertex that reaches all others (Warshall's closure): the reference."""
    n = a.shape[0]
    reach = (a.T > 0) | np.eye(n, dtype=bool)  # reach[j, i]: j -> i
    for k in range(n):
        reach |= reach[:, [k]] & reach[[k], :]
    return set(np.flatnonzero(reach.all(axis=1)).tolist())


@pytest.mark.parametrize("density", [0.02, 0.05, 0.1, 0.3])
def test_spanning_tree_root_agrees_with_the_closure_on_random_graphs(density):
    rng = np.random.default_rng(int(density * 100))
    found = found_among = 0
    for _ in range(200):
        n = int(rng.integers(1, 40))
        a = (rng.random((n, n)) < density).astype(float) * rng.random((n, n))
        np.fill_diagonal(a, 0.0)
        roots = _roots_by_closure(a)
        root = topology.spanning_tree_root(a)
        assert (root is None) == (not roots), (a, roots)
        assert root is None or root in roots
        found += bool(roots)
        # Of the graph some vehicles induce: as the closure of their submatrix says.
        among = rng.random(n) < 0.8
        members = np.flatnonzero(among)
        roots = {int(members[r]) for r in _roots_by_closure(a[np.ix_(among, among)])}
        root = topology.spanning_tree_root(a, among)
        assert (root is None) == (not roots), (a, among, roots)
        assert root is None or root in roots
        found_among += bool(roots)
    assert 0 < found < 200 and 0 < found_among < 200  # both outcomes drawn


@pytest.mark.parametrize("name", ["tetrahedron", "octahedron", "cube"])
def test_formation_graph_eigenvalues(name):
    m = load_mission(f"missions/{name}.toml")
    a = topology.adjacency(
        np.ascontiguousarray(m.offsets().T),
        m.links(),
        m.graph.range_m,
        topology.CONSTANT,
        5.0,
        np.ones(m.n, np.bool_),
    )
    ev = topology.laplacian_eigenvalues(a)
    assert abs(ev[0]) < 1e-9  # one zero eigenvalue
    assert np.all(ev[1:].real > 1e-9)  # the rest with positive real part
