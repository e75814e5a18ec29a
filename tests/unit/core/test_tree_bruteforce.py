"""Lexicographic Kruskal (docs/algorithms.md, "The least-constraining tree") against brute-force enumeration of
subgroup-feasible spanning trees."""

from __future__ import annotations

import itertools
import random

import networkx as nx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_agents.core.tree import TreeResult, choose_tree, lct

Edge = tuple[int, int]


def _connected(nodes: set[int], edges: list[Edge]) -> bool:
    """Breadth-first search over ``edges`` restricted to ``nodes`` (own code, no union-find of the core)."""
    if not nodes:
        return True
    adj: dict[int, list[int]] = {v: [] for v in nodes}
    for a, b in edges:
        if a in nodes and b in nodes:
            adj[a].append(b)
            adj[b].append(a)
    start = next(iter(nodes))
    seen, stack = {start}, [start]
    while stack:
        for w in adj[stack.pop()]:
            if w not in seen:
                seen.add(w)
                stack.append(w)
    return seen == nodes


def brute_force(n: int, weights: dict[Edge, float], groups: list[int]) -> tuple[float, list[frozenset[Edge]]]:
    """Minimum total weight over all spanning trees T with T[V_m] connected for every m, and all minimisers."""
    nodes = set(range(n))
    members = [{v for v in nodes if groups[v] == g} for g in set(groups)]
    best, argbest = float("inf"), []
    for combo in itertools.combinations(sorted(weights), n - 1):
        edges = list(combo)
        if not _connected(nodes, edges):  # n-1 edges and connected == spanning tree
            continue
        if not all(_connected(m, edges) for m in members):
            continue
        w = sum(weights[e] for e in edges)
        if w < best - 1e-12:
            best, argbest = w, [frozenset(edges)]
        elif abs(w - best) <= 1e-12:
            argbest.append(frozenset(edges))
    return best, argbest


def random_instance(seed: int) -> tuple[int, dict[Edge, float], list[int]]:
    rng = random.Random(seed)
    n = rng.randint(4, 7)
    n_groups = rng.randint(1, 3)
    groups = [rng.randrange(n_groups) for _ in range(n)]
    p = rng.uniform(0.3, 0.9)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if rng.random() < p]
    ties = seed % 4 == 0  # every fourth instance has integer weights with many ties
    weights = {e: float(rng.randint(-3, 3)) if ties else rng.uniform(-1.0, 1.0) for e in pairs}
    return n, weights, groups


SEEDS = range(200)


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
def test_lct_is_the_minimum_subgroup_feasible_spanning_tree(seed: int) -> None:
    n, weights, groups = random_instance(seed)
    result = lct(list(range(n)), weights, groups)
    best, argbest = brute_force(n, weights, groups)
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(weights)
    graph_ok = nx.is_connected(g)
    groups_ok = all(nx.is_connected(g.subgraph([v for v in range(n) if groups[v] == m])) for m in set(groups))
    assert (graph_ok and groups_ok) == bool(argbest)  # theorem of 4.3: feasible iff G, G[V_m] connected
    if not graph_ok:
        assert result.status == "graph_disconnected"
        return
    if not groups_ok:
        assert result.status == "subgroup_disconnected"
        return
    assert result.status == "ok"
    tree = frozenset(result.edges)
    assert len(result.edges) == n - 1
    assert list(result.edges) == sorted(result.edges)
    assert sum(weights[e] for e in tree) == pytest.approx(best, abs=1e-9)
    assert tree in argbest
    if len(set(weights.values())) == len(weights):  # distinct weights: the minimiser is unique
        assert argbest == [tree]


def test_enough_instances_of_each_kind() -> None:
    """The seed range covers feasible, graph-disconnected and subgroup-disconnected graphs (>= 150 in all)."""
    kinds = {"ok": 0, "graph": 0, "subgroup": 0}
    for seed in SEEDS:
        n, weights, groups = random_instance(seed)
        g = nx.Graph()
        g.add_nodes_from(range(n))
        g.add_edges_from(weights)
        if not nx.is_connected(g):
            kinds["graph"] += 1
        elif not all(nx.is_connected(g.subgraph([v for v in range(n) if groups[v] == m])) for m in set(groups)):
            kinds["subgroup"] += 1
        else:
            kinds["ok"] += 1
    assert kinds["ok"] >= 100 and kinds["graph"] >= 10 and kinds["subgroup"] >= 10, kinds


def test_subgroup_split_with_n_minus_one_edges_is_detected() -> None:
    """9a: Kruskal can return N - 1 edges while a subgroup is split (group 0 = {0, 2} has no internal edge)."""
    weights = {(0, 1): 0.1, (1, 2): 0.2, (2, 3): 0.3}
    result = lct([0, 1, 2, 3], weights, [0, 1, 0, 1])
    assert len(result.edges) == 3
    assert result.status == "subgroup_disconnected"


def test_lct_ignores_edges_outside_the_live_nodes() -> None:
    weights = {(0, 1): 0.5, (1, 2): 0.1, (0, 3): -1.0, (2, 3): -2.0}
    result = lct([0, 1, 2], weights, [0, 0, 0, 0])
    assert result == TreeResult(((0, 1), (1, 2)), "ok")


def test_choose_tree_keeps_the_previous_tree_unless_status_is_ok() -> None:
    previous = ((0, 1), (1, 2), (2, 3))
    ok = lct([0, 1, 2, 3], {(0, 1): 0.0, (0, 2): 0.0, (0, 3): 0.0}, [0, 0, 0, 0])
    assert ok.status == "ok"
    assert choose_tree(ok, previous) == (((0, 1), (0, 2), (0, 3)), False)
    broken = lct([0, 1, 2, 3], {(0, 1): 0.0, (2, 3): 0.0}, [0, 0, 0, 0])
    assert broken.status == "graph_disconnected"
    assert choose_tree(broken, previous) == (previous, True)
    split = lct([0, 1, 2, 3], {(0, 1): 0.1, (1, 2): 0.2, (2, 3): 0.3}, [0, 1, 0, 1])
    assert split.status == "subgroup_disconnected"
    assert choose_tree(split, previous) == (previous, True)
    # no previous tree: the partial forest is used and the fallback is flagged
    assert choose_tree(broken, None) == (((0, 1), (2, 3)), True)


@st.composite
def weighted_graphs(draw: st.DrawFn) -> tuple[int, list[tuple[Edge, float]], list[int], list[int]]:
    n = draw(st.integers(2, 9))
    groups = draw(st.lists(st.integers(0, 2), min_size=n, max_size=n))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    chosen = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=len(pairs)))
    ws = draw(st.lists(st.floats(-2, 2, allow_nan=False) | st.sampled_from([0.0, 1.0]),
                       min_size=len(chosen), max_size=len(chosen)))
    perm = draw(st.permutations(list(range(len(chosen)))))
    return n, list(zip(chosen, ws, strict=True)), groups, perm


@settings(max_examples=300, deadline=None, derandomize=True)
@given(weighted_graphs())
def test_tree_is_invariant_to_the_order_of_the_weights_dict(
        case: tuple[int, list[tuple[Edge, float]], list[int], list[int]]) -> None:
    n, items, groups, perm = case
    a = lct(list(range(n)), dict(items), groups)
    b = lct(list(range(n)), dict(items[k] for k in perm), groups)
    c = lct(list(reversed(range(n))), dict(reversed(items)), groups)
    assert a == b == c
