"""The communication graph (docs/algorithms.md, "The communication graph").

Reference: the measured graph against the O(N^2) double loop over every pair (plain Python floats, the same
distance formula).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from swarm_agents.core import graph, problem

F = np.ndarray


def brute_measured(x: F, r: float) -> set[tuple[int, int]]:
    out = set()
    for i, j in itertools.combinations(range(len(x)), 2):
        dx, dy = float(x[i, 0]) - float(x[j, 0]), float(x[i, 1]) - float(x[j, 1])
        if math.sqrt(dx * dx + dy * dy) <= r:
            out.add((i, j))
    return out


def random_layout(seed: int) -> tuple[F, float]:
    """Random points, some duplicated, some exactly at the range from another (dyadic offsets), many within
    rounding of it (where a k-d tree's own distance and the core's formula can disagree)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 90))
    r = float(rng.choice([0.125, 0.25, 0.5, 0.6, 1.0]))
    x = rng.uniform(-1.5, 1.5, (n, 2)).round(int(rng.integers(2, 8)))
    k = int(rng.integers(0, max(1, n // 4)))
    for a, b in rng.integers(0, n, (k, 2)):
        x[b] = x[a] + (r, 0.0) if rng.random() < 0.5 else x[a] + (0.0, -r)  # exactly at range (dyadic r)
    for a, b in rng.integers(0, n, (n, 2)):  # within an ulp or two of the range, in any direction
        ang = rng.uniform(0.0, 2.0 * np.pi)
        x[b] = x[a] + r * np.array([np.cos(ang), np.sin(ang)])
    if n > 3:
        x[n - 1] = x[0]  # a zero-distance pair
    return x, r


@pytest.mark.parametrize("seed", range(25))
def test_measured_graph_equals_the_double_loop(seed: int) -> None:
    x, r = random_layout(seed)
    got = problem.candidate_edges(x, r, None)
    assert got == sorted(got) and len(set(got)) == len(got)
    assert set(got) == brute_measured(x, r)
    assert set(graph.measured_pairs(x, r)) == brute_measured(x, r)


@pytest.mark.parametrize("seed", range(10))
def test_measured_and_heard_is_the_measured_graph_among_the_links(seed: int) -> None:
    x, r = random_layout(seed)
    rng = np.random.default_rng(seed + 1000)
    n = len(x)
    links = [(int(a), int(b)) for a, b in rng.integers(0, n, (3 * n, 2)) if a != b]
    heard = {(min(a, b), max(a, b)) for a, b in links}
    got = problem.candidate_edges(x, r, links)
    assert set(got) == brute_measured(x, r) & heard and got == sorted(got)

