"""The communication graph (Section 2.1): range-gated directed adjacency, degree, Laplacian.

Convention (the paper's): a directed edge j -> i means j's state reaches i, so a_ij > 0 and j is
in i's neighbour set N_i (Eq. 1). ``links`` is an (N, N) 0/1 matrix with links[i, j] = 1 when the
mission declares the edge j -> i. An edge carries information only while ||p_i - p_j|| <= R.
"""

from __future__ import annotations

import numpy as np

from gcs.jit import jit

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


def spanning_tree_root(a: np.ndarray) -> int | None:
    """A vehicle from which every other is reachable along edge directions, or None.

    A directed spanning tree exists iff such a root exists (Section 2.1, condition 1).
    """
    n = a.shape[0]
    reach = (a.T > 0) | np.eye(n, dtype=bool)  # reach[j, i]: one hop j -> i
    closure = reach.copy()
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2)))) + 1)):
        c = closure.astype(np.float64)  # BLAS matmul; integer matmul is ~100x slower
        closure = closure | ((c @ c) > 0.0)
    roots = np.flatnonzero(closure.all(axis=1))
    return int(roots[0]) if roots.size else None


def has_spanning_tree(a: np.ndarray) -> bool:
    """Section 2.1, condition 1."""
    return spanning_tree_root(a) is not None


def laplacian_eigenvalues(a: np.ndarray) -> np.ndarray:
    """Eigenvalues of L sorted by real part: with a spanning tree one is 0 and the rest have
    positive real part (Section 2.1, condition 2)."""
    ev = np.linalg.eigvals(laplacian(a))
    return ev[np.argsort(ev.real, kind="stable")]
