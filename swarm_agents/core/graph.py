"""The communication graph from estimated positions: the pairs within R_c.

Theory of operation (docs/algorithms.md, "The communication graph"). A pair (i, j), i < j, is *measured within
range* when sqrt(dx^2 + dy^2) <= R_c for dx, dy = x_hat_i - x_hat_j (this exact formula everywhere in the core,
so an agent and the central planner decide every pair, ties included, the same way).

Pure: numpy and scipy only.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

F = NDArray[np.float64]
Edge = tuple[int, int]


def pair_distance(xi: F, xj: F) -> F:
    """sqrt(dx^2 + dy^2) of (m, 2) arrays, elementwise: the one distance the core compares with R_c."""
    dx = xi - xj
    return np.asarray(np.sqrt(dx[:, 0] * dx[:, 0] + dx[:, 1] * dx[:, 1]), dtype=np.float64)


def measured_pairs(x_hat: F, r_comm: float) -> list[Edge]:
    """Every pair (i, j), i < j, with measured distance <= r_comm, sorted; x_hat (N, 2) finite.

    A k-d tree proposes candidates within a slightly inflated radius and :func:`pair_distance` decides, so the
    result equals the O(N^2) double loop with the same formula. O(N log N + P)."""
    x = np.asarray(x_hat, dtype=np.float64)
    if x.shape[0] < 2 or not r_comm >= 0.0:
        return []
    cand = np.asarray(cKDTree(x).query_pairs(r=r_comm * (1.0 + 1e-9) + 1e-12, output_type="ndarray"),
                      dtype=np.int64).reshape(-1, 2)
    if cand.shape[0] == 0:
        return []
    cand = np.sort(cand, axis=1)
    cand = cand[pair_distance(x[cand[:, 0]], x[cand[:, 1]]) <= r_comm]
    cand = cand[np.lexsort((cand[:, 1], cand[:, 0]))]
    return [(int(a), int(b)) for a, b in cand]

