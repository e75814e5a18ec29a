"""The radio model: which robots are within communication range of each other, from true positions.

A link (i, j), i < j, exists when 0 < ||x_i - x_j|| <= R_c (ARCHITECTURE.md 4, "Radio model"); each link
may be dropped independently with a per-step loss probability drawn from a caller-supplied generator.
``pairs_within`` is the one place where the sim measures pairwise distances, so the radio, the metrics
and the initial-connectivity check agree on ties exactly: the distance is ``numpy.hypot(dx, dy)`` and a
pair at exactly the threshold is in range.

Kept out: what the agents do with links (the transport filter), and any notion of time or of messages.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


def _check_positions(positions: NDArray[np.float64]) -> NDArray[np.float64]:
    x = np.asarray(positions, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("positions must be finite")
    return x


def pairs_within(positions: NDArray[np.float64], radius_m: float) -> tuple[NDArray[np.int64],
                                                                             NDArray[np.float64]]:
    """All pairs (i, j), i < j, with ||x_i - x_j|| <= radius_m, sorted, and their distances.

    positions: (N, 2). Returns (pairs (P, 2) int64, distances (P,) float64). A k-d tree proposes candidates
    with a slightly inflated radius; the exact test is then applied to ``hypot``, so the result equals a
    brute-force double loop with the same distance formula. O(N log N + P).
    """
    x = _check_positions(positions)
    if x.shape[0] < 2 or not radius_m >= 0.0:
        return np.empty((0, 2), dtype=np.int64), np.empty(0, dtype=np.float64)
    tree = cKDTree(x)
    cand = np.asarray(tree.query_pairs(r=radius_m * (1.0 + 1e-9) + 1e-12, output_type="ndarray"),
                      dtype=np.int64).reshape(-1, 2)
    cand = np.sort(cand, axis=1)
    diff = x[cand[:, 0]] - x[cand[:, 1]]
    dist = np.hypot(diff[:, 0], diff[:, 1])
    keep = dist <= radius_m
    pairs, dist = cand[keep], dist[keep]
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order], dist[order]


def links(positions: NDArray[np.float64], range_m: float, rng: np.random.Generator | None = None,
          loss: float = 0.0) -> list[tuple[int, int]]:
    """Radio links at this step: sorted (i, j), i < j, with 0 < ||x_i - x_j|| <= range_m.

    positions: (N, 2). With ``loss`` > 0 each link is dropped independently with that probability, using
    one ``rng.random()`` draw per in-range link in sorted order (so the draws are reproducible).
    """
    if not 0.0 <= loss < 1.0:
        raise ValueError(f"loss must lie in [0, 1), got {loss}")
    pairs, dist = pairs_within(positions, range_m)
    pairs = pairs[dist > 0.0]
    if loss > 0.0:
        if rng is None:
            raise ValueError("a generator is required when loss > 0")
        pairs = pairs[rng.random(len(pairs)) >= loss]
    return [(int(i), int(j)) for i, j in pairs]


def neighbors_of(link_list: list[tuple[int, int]], n: int) -> list[list[int]]:
    """Sorted neighbour list of every robot 0..n-1 from undirected links."""
    out: list[list[int]] = [[] for _ in range(n)]
    for i, j in link_list:
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise ValueError(f"link {(i, j)} is not a pair of distinct robots in 0..{n - 1}")
        out[i].append(j)
        out[j].append(i)
    for nb in out:
        nb.sort()
    return out
