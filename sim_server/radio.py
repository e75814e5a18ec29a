"""The radio model: which robots are within communication range of each other, from true positions.

A link (i, j), i < j, exists when 0 < ||x_i - x_j|| <= R_c (docs/wire.md, "radio"; docs/architecture.md, "The
channel") and, with line of sight on (scenario ``radio.los = true``), no obstacle disc blocks the TRUE segment
between the two robots: blocked means the segment passes strictly closer than the obstacle radius to a centre (a
tangent segment, or an endpoint on the circle, is not blocked; an endpoint inside the disc is). Each remaining
link may be dropped independently with a per-step loss probability drawn from a caller-supplied generator.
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


def sight_blocked(a: NDArray[np.float64], b: NDArray[np.float64], centres: NDArray[np.float64],
                  radius_m: float) -> NDArray[np.bool_]:
    """(E,) True where the segment [a_e, b_e] (a, b: (E, 2)) passes strictly closer than ``radius_m`` to one of
    ``centres`` (K, 2): an endpoint inside a disc, or the perpendicular foot inside the segment and the
    perpendicular distance below the radius. Tangent (distance exactly the radius) is not blocked."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(a.shape[0], dtype=bool)
    if a.shape[0] == 0 or c.shape[0] == 0 or not radius_m > 0.0:
        return out
    r2 = radius_m * radius_m
    for cx, cy in c:  # K is small (obstacles); the E segments are vectorised
        ax, ay, bx, by = a[:, 0] - cx, a[:, 1] - cy, b[:, 0] - cx, b[:, 1] - cy
        inside = (ax * ax + ay * ay < r2) | (bx * bx + by * by < r2)
        sx, sy = bx - ax, by - ay
        len2 = sx * sx + sy * sy
        # the foot of the perpendicular from the centre lies strictly inside the segment when the centre
        # projects between the endpoints: (0 - a).s > 0 and (0 - b).s < 0
        between = (-(ax * sx + ay * sy) > 0.0) & ((bx * sx + by * sy) > 0.0)
        cross = ax * by - ay * bx  # |a x b| = perpendicular distance * |s|
        with np.errstate(invalid="ignore", divide="ignore"):
            near = between & (len2 > 0.0) & (cross * cross < r2 * len2)
        out |= inside | near
    return out


def links(positions: NDArray[np.float64], range_m: float, rng: np.random.Generator | None = None,
          loss: float = 0.0, obstacles: NDArray[np.float64] | None = None,
          obstacle_radius_m: float = 0.0) -> list[tuple[int, int]]:
    """Radio links at this step: sorted (i, j), i < j, with 0 < ||x_i - x_j|| <= range_m.

    positions: (N, 2). ``obstacles`` (K, 2) with ``obstacle_radius_m`` > 0: line of sight, a link whose true
    segment is blocked (:func:`sight_blocked`) does not exist. With ``loss`` > 0 each remaining link is dropped
    independently with that probability, using one ``rng.random()`` draw per such link in sorted order (so the
    draws are reproducible).
    """
    if not 0.0 <= loss < 1.0:
        raise ValueError(f"loss must lie in [0, 1), got {loss}")
    pairs, dist = pairs_within(positions, range_m)
    pairs = pairs[dist > 0.0]
    if obstacles is not None and obstacle_radius_m > 0.0 and len(pairs):
        x = np.asarray(positions, dtype=np.float64)
        pairs = pairs[~sight_blocked(x[pairs[:, 0]], x[pairs[:, 1]], obstacles, obstacle_radius_m)]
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
