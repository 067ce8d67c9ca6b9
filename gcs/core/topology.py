"""The communication graph (Section 2.1): range-gated directed adjacency, degree, Laplacian.

Convention (the paper's): a directed edge j -> i means j's state reaches i, so a_ij > 0 and j is
in i's neighbour set N_i (Eq. 1). ``links`` is an (N, N) 0/1 matrix with links[i, j] = 1 when the
mission declares the edge j -> i. An edge carries information only while ||p_i - p_j|| <= R.
"""

from __future__ import annotations

import numpy as np

from gcs.core.jit import jit

CONSTANT = 0
WEIGHTED = 1


@jit
def adjacency(
    p: np.ndarray, links: np.ndarray, range_m: float, mode: int, eta: float, active: np.ndarray
) -> np.ndarray:
    """A(t) for positions ``p`` (3, N): a_ij = 1 (constant) or exp(-eta ||p_i - p_j|| / R)
    (Eq. 37, weighted) on declared, in-range edges between active vehicles; 0 elsewhere."""
    n = p.shape[1]
    a = np.zeros((n, n))
    for i in range(n):
        if not active[i]:
            continue
        for j in range(n):
            if links[i, j] == 0.0 or not active[j]:
                continue
            dx = p[0, i] - p[0, j]
            dy = p[1, i] - p[1, j]
            dz = p[2, i] - p[2, j]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 <= range_m * range_m:
                a[i, j] = 1.0 if mode == CONSTANT else np.exp(-eta * np.sqrt(d2) / range_m)
    return a


def degree(a: np.ndarray) -> np.ndarray:
    """Eq. 2: d_i = sum_j a_ij, the diagonal of D."""
    return a.sum(axis=1)


def laplacian(a: np.ndarray) -> np.ndarray:
    """Eq. 3: L = D - A (rows sum to zero)."""
    return np.diag(degree(a)) - a


def spanning_tree_root(a: np.ndarray, among: np.ndarray | None = None) -> int | None:
    """A vehicle from which every other is reachable along edge directions, or None.

    A directed spanning tree exists iff such a root exists (Section 2.1, condition 1). With
    ``among`` (N,) bool, of the graph those vehicles induce (the active ones), the root's index
    in ``a``; None if there are none.
    """
    n = a.shape[0]
    mask = np.ones(n, dtype=np.bool_) if among is None else np.ascontiguousarray(among, np.bool_)
    if a.shape != (n, n) or mask.shape != (n,):  # the compiled search reads unchecked
        raise ValueError(f"adjacency {a.shape} and vehicles {mask.shape}: expected (N, N), (N,)")
    root = _root_index(np.ascontiguousarray(a, dtype=np.float64), mask)
    return None if root < 0 else int(root)


@jit
def _root_index(a: np.ndarray, among: np.ndarray) -> int:
    """O(N^2) to read the matrix's rows once (into out-edge lists), then O(N + E): depth-first
    searches over j -> i (a_ij > 0) until every vertex is visited; the start of the last search
    lies in a source component of the graph's condensation, so if any root exists it is one.
    One more search from it decides; -1: none. (The boolean closure by squaring cost 10-15 ms
    per tick at 254 vehicles; searches reading the matrix by column, 0.14 ms, and the copy of
    the active vehicles' submatrix before them 0.23 ms.)"""
    n = a.shape[0]
    tails = np.empty(n * n, dtype=np.int64)  # the in-edges j -> i of each i, row by row
    ends = np.zeros(n, dtype=np.int64)
    first = np.zeros(n + 1, dtype=np.int64)  # j's out-edges: heads[first[j]:first[j + 1]]
    members = edges = 0
    for i in range(n):
        if among[i]:
            members += 1
            for j in range(n):
                if a[i, j] > 0.0 and among[j]:
                    tails[edges] = j
                    edges += 1
                    first[j + 1] += 1
        ends[i] = edges
    if members == 0:
        return -1
    for j in range(n):
        first[j + 1] += first[j]
    heads = np.empty(edges, dtype=np.int64)
    fill = first[:n].copy()
    e = 0
    for i in range(n):
        while e < ends[i]:
            j = tails[e]
            heads[fill[j]] = i
            fill[j] += 1
            e += 1
    visited = ~among
    stack = np.empty(n, dtype=np.int64)
    cursor = first[:n].copy()
    candidate = -1
    for start in range(n):
        if visited[start]:
            continue
        candidate = start
        visited[start] = True
        stack[0] = start
        top = 0
        while top >= 0:
            j = stack[top]
            while cursor[j] < first[j + 1] and visited[heads[cursor[j]]]:
                cursor[j] += 1
            if cursor[j] < first[j + 1]:
                i = heads[cursor[j]]
                visited[i] = True
                top += 1
                stack[top] = i
            else:
                top -= 1
    seen = ~among
    seen[candidate] = True
    stack[0] = candidate
    top = 0
    count = 1
    while top >= 0:
        j = stack[top]
        top -= 1
        for e in range(first[j], first[j + 1]):
            i = heads[e]
            if not seen[i]:
                seen[i] = True
                count += 1
                top += 1
                stack[top] = i
    return candidate if count == members else -1


def spanning_tree_roots(a: np.ndarray) -> np.ndarray:
    """Every vehicle from which all others are reachable, ascending (empty: no spanning tree).

    They are the vehicles that reach one root: a search backwards along the edges from it."""
    root = spanning_tree_root(a)
    reached = np.zeros(a.shape[0], dtype=bool)
    if root is None:
        return np.flatnonzero(reached)
    reached[root] = True
    frontier = reached.copy()
    while frontier.any():
        # a[i, j] > 0 is the edge j -> i: the j's that feed the frontier
        frontier = (a[frontier] > 0.0).any(axis=0) & ~reached
        reached |= frontier
    return np.flatnonzero(reached)


def has_spanning_tree(a: np.ndarray, among: np.ndarray | None = None) -> bool:
    """Section 2.1, condition 1 (of the graph the vehicles ``among`` induce, if given)."""
    return spanning_tree_root(a, among) is not None


def laplacian_eigenvalues(a: np.ndarray) -> np.ndarray:
    """Eigenvalues of L sorted by real part: with a spanning tree one is 0 and the rest have
    positive real part (Section 2.1, condition 2)."""
    ev = np.linalg.eigvals(laplacian(a))
    return ev[np.argsort(ev.real, kind="stable")]
