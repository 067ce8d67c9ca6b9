"""Formations from a few numbers: the offsets of common shapes, their communication graphs, a
ground layout to start from, and the range that keeps the graph's edges in range.

What ``python -m gcs mission new`` writes (gcs.mission_tool); pure numpy, no I/O. Every shape
is given by ``edge``, the distance between neighbouring vehicles, which is also the shape's
shortest distance between two vehicles; :func:`place` sets it centred above the target seen
from above, its lowest vehicle on the target's height. Offsets are (N, 3) arrays, ENU (m);
edges are (E, 2) arrays of slot indices [from, to] (information flows from -> to, as in the
mission files).

Safe starts: the vehicles start on a ground grid (:func:`ground_grid`), and each takes the
grid spot :func:`assign` gives it, one where no two vehicles' start-to-slot segments would gain
by swapping spots: (s_i - s_j) . (g_i - g_j) >= 0 for every pair. Then two vehicles flying their
segments in step are never closer than min(start gap, slot gap) / sqrt(2) (Turpin, Michael and
Kumar's CAPT argument: their squared distance is (1-t)^2 |ds|^2 + t^2 |dg|^2 plus a cross term
this makes non-negative), and by convexity an edge is never longer than at one of the two ends,
so :func:`range_for` measures it only there.
"""

from __future__ import annotations

import math
from typing import Literal, get_args

import numpy as np

ShapeName = Literal["ring", "line", "grid", "prism", "tetrahedron", "octahedron", "cube", "sphere"]
SHAPES: tuple[str, ...] = get_args(ShapeName)
FIXED_N = {"tetrahedron": 4, "octahedron": 6, "cube": 8}  # shapes whose count is their own
GRAPHS = ("nearest", "ring")
# Two vehicles are neighbours when one is within this factor of the other's nearest distance:
# above 1 for the sphere's slightly uneven spacing, below sqrt(2) so a square's diagonal (grid,
# cube, octahedron, prism) is not an edge.
NEIGHBOUR_FACTOR = 1.2
GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def _polygon(sides: int, edge: float) -> np.ndarray:
    """(sides, 3) regular polygon of side ``edge`` in the plane z = 0, counter-clockwise from
    east."""
    radius = edge / (2.0 * math.sin(math.pi / sides))
    angle = 2.0 * math.pi * np.arange(sides) / sides
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(sides)], axis=1)


def ring(n: int, edge: float) -> np.ndarray:
    """``n`` vehicles evenly on a horizontal circle, neighbours ``edge`` apart."""
    return _polygon(n, edge)


def line(n: int, edge: float) -> np.ndarray:
    """``n`` vehicles on a line along x (east), ``edge`` apart."""
    return np.stack([edge * np.arange(n), np.zeros(n), np.zeros(n)], axis=1)


def grid(n: int, edge: float, columns: int) -> np.ndarray:
    """``n`` vehicles on a horizontal grid of ``columns`` along x, rows along y, ``edge`` apart;
    the last row holds what remains."""
    k = np.arange(n)
    return np.stack([edge * (k % columns), edge * (k // columns), np.zeros(n)], axis=1)


def prism(sides: int, layers: int, edge: float) -> np.ndarray:
    """A regular ``sides``-gon of side ``edge`` repeated in ``layers`` layers ``edge`` apart
    (``sides`` * ``layers`` vehicles, layer by layer from the bottom)."""
    base = _polygon(sides, edge)
    lift = np.repeat(edge * np.arange(layers), sides)
    return np.tile(base, (layers, 1)) + np.outer(lift, [0.0, 0.0, 1.0])


def tetrahedron(edge: float) -> np.ndarray:
    """Regular tetrahedron: an equilateral base, counter-clockwise, then the apex."""
    base = _polygon(3, edge)
    apex = [0.0, 0.0, edge * math.sqrt(2.0 / 3.0)]
    return np.vstack([base, apex])


def octahedron(edge: float) -> np.ndarray:
    """Regular octahedron: the middle square, counter-clockwise, then the top and bottom
    apexes (the order of missions/octahedron.toml)."""
    square = _polygon(4, edge)
    half = edge / math.sqrt(2.0)
    return np.vstack([square, [0.0, 0.0, half], [0.0, 0.0, -half]])


def cube(edge: float) -> np.ndarray:
    """Cube: the bottom square, counter-clockwise, then the top one (missions/cube.toml's
    order)."""
    square = edge * np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    return np.vstack([square, square + np.array([0.0, 0.0, edge])])


def sphere(n: int, edge: float) -> np.ndarray:
    """``n`` vehicles on a sphere (a Fibonacci lattice: even spacing for any n, from the bottom
    up), scaled so the two closest are ``edge`` apart."""
    z = (2.0 * np.arange(n) + 1.0) / n - 1.0
    r = np.sqrt(1.0 - z * z)
    angle = GOLDEN_ANGLE * np.arange(n)
    unit = np.stack([r * np.cos(angle), r * np.sin(angle), z], axis=1)
    return unit * (edge / min_distance(unit)[0])


def place(points: np.ndarray) -> np.ndarray:
    """``points`` moved so that, seen from above, they are centred on the target, and their
    lowest is on its height: the target flies the shape's base, the paper's z0 = 4 m."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]])
    return points - centre


def distances(points: np.ndarray) -> np.ndarray:
    """(N, N) distances between the rows of ``points`` (N, 3)."""
    return np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)


def min_distance(points: np.ndarray) -> tuple[float, int, int]:
    """The shortest distance between two of ``points`` and the two slots; inf for one point."""
    d = distances(points)
    d[np.diag_indices(len(points))] = np.inf
    i, j = np.unravel_index(np.argmin(d), d.shape)
    return float(d[i, j]), int(i), int(j)


def _spanning_tree_pairs(d: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, of a minimum spanning tree of the complete graph weighted by ``d``
    (Prim's, O(N^2))."""
    n = d.shape[0]
    inside = np.zeros(n, dtype=bool)
    inside[0] = True
    best, parent = d[0].copy(), np.zeros(n, dtype=int)
    pairs = []
    for _ in range(n - 1):
        j = int(np.argmin(np.where(inside, np.inf, best)))
        pairs.append((min(parent[j], j), max(parent[j], j)))
        inside[j] = True
        closer = d[j] < best
        best, parent = np.where(closer, d[j], best), np.where(closer, j, parent)
    return pairs


def nearest_edges(points: np.ndarray) -> np.ndarray:
    """Both directions between neighbours (:data:`NEIGHBOUR_FACTOR`), and along a minimum
    spanning tree, which keeps the graph connected whatever the spacing: every vehicle hears
    its neighbours, so the graph has a spanning tree rooted anywhere."""
    d = distances(points)
    n = len(points)
    off = ~np.eye(n, dtype=bool)
    nearest = np.where(off, d, np.inf).min(axis=1)
    bound = NEIGHBOUR_FACTOR * nearest
    near = off & ((d <= bound[:, None]) | (d <= bound[None, :]))
    for a, b in _spanning_tree_pairs(d):
        near[a, b] = near[b, a] = True
    lower, upper = np.nonzero(np.triu(near))
    pairs = np.stack([lower, upper], axis=1)
    return np.stack([pairs, pairs[:, ::-1]], axis=1).reshape(-1, 2)  # [a, b] then [b, a]


def ring_edges(n: int, chord_step: int) -> np.ndarray:
    """The directed ring 0 -> 1 -> ... -> n-1 -> 0, plus chords from every vehicle to the one
    ``chord_step`` places on (0 or 1: none), which shorten the paths information takes."""
    k = np.arange(n)
    edges = [np.stack([k, (k + 1) % n], axis=1)]
    if chord_step % n > 1:
        edges.append(np.stack([k, (k + chord_step) % n], axis=1))
    return np.concatenate(edges)


def ground_grid(n: int, spacing: float, footprint: np.ndarray) -> np.ndarray:
    """(N, 3) spots on the ground (z = 0): a grid at least ``spacing`` apart that spans the
    box of ``footprint`` (N, 2), the formation seen from above, with rows and columns in its
    proportions (a line of vehicles starts in a line). Vehicles then climb more than they
    travel across, so they fly their paths nearly in step (the module's docstring)."""
    lo, hi = footprint.min(axis=0), footprint.max(axis=0)
    width = hi - lo
    aspect = (width[0] + spacing) / (width[1] + spacing)
    columns = min(n, max(1, round(math.sqrt(n * aspect))))
    counts = np.array([columns, math.ceil(n / columns)])
    step = np.maximum(spacing, width / np.maximum(counts - 1, 1))
    k = np.arange(n)
    spots = np.stack([k % columns, k // columns], axis=1) * step
    spots += (lo + hi) / 2.0 - (spots.min(axis=0) + spots.max(axis=0)) / 2.0
    return np.column_stack([spots, np.zeros(n)])


def assign(spots: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``spots`` reordered so that vehicle k starts at row k and no pair would gain by
    swapping (the module's docstring): each swap of the worst pair lowers the sum of squared
    start-to-goal distances, so the search ends."""
    s = spots.copy()
    while True:
        # (s_i - s_j) . (g_i - g_j) for every pair, from the products s_i . g_j
        m = s @ goals.T
        d = np.diag(m)
        gain = d[:, None] + d[None, :] - m - m.T
        i, j = np.unravel_index(np.argmin(gain), gain.shape)
        if gain[i, j] >= -1e-9:
            return s
        s[[i, j]] = s[[j, i]]


def edge_lengths(edges: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(E,) length of each edge at ``points``."""
    return np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)


def range_for(edges: np.ndarray, *positions: np.ndarray) -> float:
    """The longest edge at any of ``positions`` (each (N, 3)): the range that keeps every edge
    in range at both ends of the flight to formation, and so between them (module docstring)."""
    return max(float(edge_lengths(edges, p).max(initial=0.0)) for p in positions)
