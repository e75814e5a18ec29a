"""The communication graph (docs/algorithms.md, "The communication graph", "Line of sight").

References: the measured graph against the O(N^2) double loop over every pair (plain Python floats, the same
distance formula); the line-of-sight test against two independent references from _reference.py, the exact
rational distance from the disc centre to the segment (fractions.Fraction on the float inputs) and dense
sampling along the segment. Both implementations are checked, the core's (swarm_agents.core.graph, measured
segments) and the sim's (sim_server.radio.sight_blocked, true segments, written differently).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest

from sim_server.radio import sight_blocked
from swarm_agents.core import graph, problem
from swarm_agents.core.config import ControlConfig, MethodSpec

from . import _reference as ref

F = np.ndarray
Blocked = Callable[[F, F, F, float], np.ndarray]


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


# ------------------------------------------------------------------------------------- line of sight
def core_blocked(p: F, q: F, c: F, radius: float) -> np.ndarray:
    return graph.segments_blocked(p, q, c, radius)


IMPLEMENTATIONS: dict[str, Blocked] = {"core": core_blocked, "sim": sight_blocked}


def random_segments(seed: int) -> tuple[F, F, F, float]:
    """Random segments and discs, with endpoints inside discs, zero-length segments and long crossings."""
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 6))
    c = rng.uniform(-1.0, 1.0, (k, 2))
    radius = float(rng.uniform(0.05, 0.5))
    m = 300
    p = rng.uniform(-1.5, 1.5, (m, 2))
    inside = rng.random(m) < 0.15
    which = rng.integers(0, k, m)
    ang = rng.uniform(0, 2 * np.pi, m)
    rad = radius * np.sqrt(rng.uniform(0, 0.99, m))
    p[inside] = c[which[inside]] + rad[inside, None] * np.column_stack([np.cos(ang), np.sin(ang)])[inside]
    q = p + rng.normal(0.0, 0.6, (m, 2))
    point = rng.random(m) < 0.1
    q[point] = p[point]
    return p, q, c, radius


@pytest.mark.parametrize("impl", list(IMPLEMENTATIONS))
@pytest.mark.parametrize("seed", range(12))
def test_line_of_sight_equals_the_exact_and_the_sampled_references(impl: str, seed: int) -> None:
    p, q, c, radius = random_segments(seed)
    got = IMPLEMENTATIONS[impl](p, q, c, radius)
    r2 = float(radius) ** 2
    ambiguous = 0
    for e in range(len(p)):
        d2 = min(float(ref.segment_disc_distance2_exact(p[e], q[e], cc)) for cc in c)
        if abs(d2 - r2) <= 1e-12:  # within rounding of tangent: not decidable in floats (none in practice)
            continue
        assert bool(got[e]) == ref.blocked_exact(p[e], q[e], c, radius), (e, p[e], q[e])
        sampled = ref.blocked_sampled(p[e], q[e], c, radius)
        ambiguous += sampled is None
        if sampled is not None:
            assert bool(got[e]) == sampled, (e, p[e], q[e])
    assert ambiguous < 0.05 * len(p)
    assert 0 < int(got.sum()) < len(p)  # both outcomes occur


def tangent_cases() -> list[tuple[tuple[float, float], tuple[float, float], bool]]:
    """Exactly representable (dyadic) segments against the disc centred (0.5, 0.25), radius 0.125."""
    return [
        ((-1.0, 0.375), (2.0, 0.375), False),     # horizontal tangent above
        ((-1.0, 0.125), (2.0, 0.125), False),     # horizontal tangent below
        ((0.625, -1.0), (0.625, 1.0), False),     # vertical tangent right
        ((0.375, 2.0), (0.375, -2.0), False),     # vertical tangent left, reversed
        ((0.625, 0.25), (1.5, 0.75), False),      # endpoint on the circle, pointing away
        ((0.5, 0.375), (0.5, 0.375), False),      # a point on the circle
        ((-1.0, 0.3671875), (2.0, 0.3671875), True),  # 1/128 inside the tangent line
        ((0.5, 0.25), (0.5, 0.25), True),         # a point at the centre
        ((0.5625, 0.25), (3.0, 3.0), True),       # endpoint inside
        ((0.0, 0.0), (0.375, 0.25), False),       # ends on the circle at its leftmost point
        ((0.0, 0.0), (0.40625, 0.25), True),      # ends just inside it
        ((0.25, 0.0), (0.25, 0.5), False),        # clear, parallel at distance 0.25
    ]


@pytest.mark.parametrize("impl", list(IMPLEMENTATIONS))
@pytest.mark.parametrize(("a", "b", "blocked"), tangent_cases())
def test_tangent_is_not_blocked_inside_is(impl: str, a: tuple[float, float], b: tuple[float, float],
                                          blocked: bool) -> None:
    c = np.array([[0.5, 0.25], [-5.0, -5.0]])
    p, q = np.array([a]), np.array([b])
    assert ref.blocked_exact(p[0], q[0], c, 0.125) is blocked
    assert bool(IMPLEMENTATIONS[impl](p, q, c, 0.125)[0]) is blocked
    assert bool(IMPLEMENTATIONS[impl](q, p, c, 0.125)[0]) is blocked  # either direction


def test_no_discs_or_no_radius_blocks_nothing() -> None:
    p, q = np.zeros((3, 2)), np.ones((3, 2))
    for impl in IMPLEMENTATIONS.values():
        assert not impl(p, q, np.zeros((0, 2)), 0.5).any()
        assert not impl(p, q, np.array([[0.5, 0.5]]), 0.0).any()


@pytest.mark.parametrize("seed", range(5))
def test_edge_weights_mark_exactly_the_blocked_measured_segments(seed: int) -> None:
    """problem.edge_weights: +inf exactly where the exact reference says the measured segment is blocked; the
    weights of clear edges are those without line of sight (bit for bit)."""
    rng = np.random.default_rng(seed)
    n = 30
    x = rng.uniform(-1.0, 1.0, (n, 2))
    obstacles = tuple((float(a), float(b)) for a, b in rng.uniform(-0.8, 0.8, (3, 2)))
    cfg = ControlConfig(obstacles=obstacles, los_radius_m=0.15)
    off = ControlConfig(obstacles=obstacles)
    spec = MethodSpec.for_method("central-lct", cfg)
    cov = np.tile(ref.COV, (n, 1, 1))
    u = rng.uniform(-0.3, 0.3, (n, 2))
    edges = problem.candidate_edges(x, cfg.r_comm_m, None)
    w, w_off = problem.edge_weights(cfg, spec, edges, x, cov, u), problem.edge_weights(off, spec, edges, x, cov, u)
    c = np.array(obstacles)
    blocked = {e for e in edges if ref.blocked_exact(x[e[0]], x[e[1]], c, 0.15)}
    assert 0 < len(blocked) < len(edges)
    assert {e for e, v in w.items() if v == math.inf} == blocked
    assert all(w[e] == w_off[e] for e in edges if e not in blocked)
    assert problem.tree_eligible(cfg, x, edges) == [e for e in edges if e not in blocked]
    assert problem.tree_eligible(off, x, edges) == edges
