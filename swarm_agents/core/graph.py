"""The communication graph from estimated positions: pairs within R_c, and line of sight past obstacle discs.

Theory of operation (docs/algorithms.md, "The communication graph" and "Line of sight"). A pair (i, j), i < j,
is *measured within range* when sqrt(dx^2 + dy^2) <= R_c for dx, dy = x_hat_i - x_hat_j (this exact formula
everywhere in the core, so an agent and the central planner decide every pair, ties included, the same
way). Its *measured segment* [x_hat_i, x_hat_j] is *blocked* by an obstacle disc (centre c, radius r) when the
distance from c to the segment is strictly less than r: a tangent segment (distance exactly r) and a segment
whose endpoint lies on the circle are not blocked; an endpoint inside the disc is. A zero-length segment is
the point x_hat_i. Segments are always evaluated from the lower id to the higher, so both ends of a pair get
the same bits.

Pure: numpy and scipy only; the sim has its own, independently written line-of-sight test for the radio
(sim_server/radio.py), from true positions.
"""

from __future__ import annotations

from collections.abc import Sequence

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


def segment_disc_distance(p: F, q: F, centres: F) -> F:
    """Distance from every centre to every segment [p_e, q_e]: p, q (E, 2), centres (K, 2) -> (E, K).

    The closest point is p + t (q - p) with t the projection of c - p on q - p clamped to [0, 1]; t = 0 for a
    zero-length segment."""
    d = q - p
    len2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
    wx = centres[None, :, 0] - p[:, 0, None]
    wy = centres[None, :, 1] - p[:, 1, None]
    dot = wx * d[:, 0, None] + wy * d[:, 1, None]
    safe = np.where(len2 > 0.0, len2, 1.0)[:, None]
    t = np.where(len2[:, None] > 0.0, np.clip(dot / safe, 0.0, 1.0), 0.0)
    ex = t * d[:, 0, None] - wx
    ey = t * d[:, 1, None] - wy
    return np.asarray(np.sqrt(ex * ex + ey * ey), dtype=np.float64)


def segments_blocked(p: F, q: F, centres: F, radius: float) -> NDArray[np.bool_]:
    """(E,) True where segment [p_e, q_e] passes strictly closer than ``radius`` to some centre (K, 2)."""
    e = np.asarray(p, dtype=np.float64).reshape(-1, 2)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    if e.shape[0] == 0 or c.shape[0] == 0 or not radius > 0.0:
        return np.zeros(e.shape[0], dtype=bool)
    dist = segment_disc_distance(e, np.asarray(q, dtype=np.float64).reshape(-1, 2), c)
    return np.asarray(np.any(dist < radius, axis=1), dtype=bool)


def blocked_edges(x_hat: F, edges: Sequence[Edge], centres: Sequence[tuple[float, float]],
                  radius: float) -> NDArray[np.bool_]:
    """(len(edges),) True where the measured segment of edge (i, j), i < j, is blocked (module docstring)."""
    if not edges:
        return np.zeros(0, dtype=bool)
    e = np.asarray(edges, dtype=np.int64)
    lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
    return segments_blocked(x_hat[lo], x_hat[hi], np.asarray(centres, dtype=np.float64).reshape(-1, 2), radius)
