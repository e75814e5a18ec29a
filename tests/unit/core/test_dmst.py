"""Dec-LCT flooding protocol: every robot ends with the central lexicographic Kruskal tree.

Reference: swarm_agents.core.tree.lct run centrally on the whole graph (itself checked against brute force
in test_tree_bruteforce.py) and networkx for connectivity. Random geometric graphs, several seeds, N from 5
to 48; random delivery orders and delays (hypothesis); drops repaired by retransmission within the budget.
"""

from __future__ import annotations

import itertools
import random
from collections.abc import Callable

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_agents.core.dmst import NodeRecord, TreeProtocol, TreeRound, flood_sync
from swarm_agents.core.tree import lct

Instance = tuple[list[NodeRecord], dict[tuple[int, int], float], list[int]]


def geometric(n: int, seed: int, radius: float = 0.5) -> Instance:
    rng = np.random.default_rng(seed)
    side = 0.25 * np.sqrt(n)
    x = rng.uniform(0, side, (n, 2))
    groups = [int(g) for g in rng.integers(0, 3, n)]
    w: dict[tuple[int, int], float] = {}
    nbrs: dict[int, list[int]] = {i: [] for i in range(n)}
    for i, j in itertools.combinations(range(n), 2):
        if np.hypot(*(x[i] - x[j])) <= radius:
            w[(i, j)] = float(rng.normal())
            nbrs[i].append(j)
            nbrs[j].append(i)
    recs = [NodeRecord(i, groups[i], tuple(nbrs[i]), tuple(w[(min(i, j), max(i, j))] for j in nbrs[i]))
            for i in range(n)]
    return recs, w, groups


def graph(w: dict[tuple[int, int], float], n: int) -> nx.Graph:
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(w)
    return g


@pytest.mark.parametrize("n", [5, 8, 12, 20, 33, 48])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_every_robot_holds_the_central_tree(n: int, seed: int) -> None:
    recs, w, groups = geometric(n, seed)
    ref = lct(range(n), w, groups)
    protos = flood_sync(recs, range(n), budget=4 * n)
    g = graph(w, n)
    if ref.status == "ok":
        assert all(p.full_tree() == ref.edges for p in protos.values())
        assert all(p.tree_status() == "ok" for p in protos.values())
        # every robot completed within eccentricity + 1 rounds, never more than diameter + 1
        assert max(p.round for p in protos.values()) <= nx.diameter(g) + 1
    else:
        assert all(p.tree_status() != "ok" for p in protos.values())


@pytest.mark.parametrize("seed", range(6))
def test_disconnected_graph_is_detected_and_previous_tree_kept(seed: int) -> None:
    a, _, _ = geometric(8, seed)
    b, _, _ = geometric(8, seed + 100)
    shifted = [NodeRecord(r.node + 8, r.group, tuple(j + 8 for j in r.nbrs), r.weights) for r in b]
    recs = a + shifted
    previous = ((0, 1),)
    protos = flood_sync(recs, range(16), previous=previous, budget=64)
    for p in protos.values():
        assert p.tree_status() == "graph_disconnected"
        assert p.full_tree() == previous
    assert all(p.done for p in protos.values())  # detection by closure, not by running out of budget


def _run_async(recs: list[NodeRecord], order: Callable[[list[int]], list[int]],
               late: Callable[[int, int, int], int], budget: int) -> dict[int, TreeProtocol]:
    """Rounds where a message may arrive ``late(sender, receiver, round)`` rounds after it was sent."""
    live = frozenset(r.node for r in recs)
    protos = {r.node: TreeProtocol(r.node, r, live) for r in recs}
    inflight: list[tuple[int, int, TreeRound]] = []  # (due round, receiver, msg)
    for rnd in range(budget):
        if all(p.done for p in protos.values()):
            break
        for rid in order(sorted(protos)):
            p = protos[rid]
            if not p.done:
                msg = p.outgoing()
                for nb in p.neighbours:
                    inflight.append((rnd + late(rid, nb, rnd), nb, msg))
        for rid in order(sorted(protos)):
            p = protos[rid]
            if p.done:
                continue
            due = [m for (d, r, m) in inflight if r == rid and d <= rnd]
            inflight = [(d, r, m) for (d, r, m) in inflight if not (r == rid and d <= rnd)]
            got: dict[int, TreeRound] = {}
            for m in due:
                if m.sender not in got or m.round > got[m.sender].round:
                    got[m.sender] = m
            p.on_round(got)
    return protos


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(5, 24), shuffle_seed=st.integers(0, 2**31 - 1),
       late_p=st.floats(0.0, 0.5))
def test_random_delivery_orders_and_delays_give_the_same_tree(seed: int, n: int, shuffle_seed: int,
                                                              late_p: float) -> None:
    recs, w, groups = geometric(n, seed)
    ref = lct(range(n), w, groups)
    rnd = random.Random(shuffle_seed)

    def order(ids: list[int]) -> list[int]:
        out = list(ids)
        rnd.shuffle(out)
        return out

    def late(s: int, r: int, k: int) -> int:
        return 1 if rnd.random() < late_p else 0

    protos = _run_async(recs, order, late, budget=8 * n)
    if ref.status == "ok":
        assert {p.full_tree() for p in protos.values()} == {ref.edges}
    else:
        assert all(p.tree_status() != "ok" for p in protos.values())


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("drop", [0.1, 0.3])
def test_drops_are_repaired_by_retransmission_within_the_budget(seed: int, drop: float) -> None:
    recs, w, groups = geometric(30, seed)
    ref = lct(range(30), w, groups)
    rng = random.Random(seed)
    protos = flood_sync(recs, range(30), budget=200, drop=lambda s, r, k: rng.random() < drop)
    if ref.status == "ok":
        assert {p.full_tree() for p in protos.values()} == {ref.edges}
    else:
        assert all(p.tree_status() != "ok" for p in protos.values())


def test_handshake_keeps_previous_edge_when_partner_did_not_complete() -> None:
    # 0 - 1 - 2 path; robot 2 never hears anything after round 0 (its messages to 1 are lost too)
    recs = [NodeRecord(0, 0, (1,), (0.1,)), NodeRecord(1, 0, (0, 2), (0.1, 0.2)), NodeRecord(2, 0, (1,), (0.2,))]
    previous = ((0, 1), (1, 2))
    protos = flood_sync(recs, range(3), previous=previous, budget=3,
                        drop=lambda s, r, k: 2 in (s, r))
    # 1 and 2 never agree on the new tree: the old edge (1, 2) stays enforced at both ends
    assert (1, 2) in protos[1].enforced()
    assert (1, 2) in protos[2].enforced()


def _radio_superset(recs: list[NodeRecord], extra: int, seed: int) -> dict[int, set[int]]:
    """Radio neighbours = graph neighbours plus ``extra`` random radio-only links (in range, beyond R_c)."""
    radio = {r.node: set(r.nbrs) for r in recs}
    rng = random.Random(seed)
    nodes = sorted(radio)
    while extra > 0:
        i, j = rng.sample(nodes, 2)
        if j not in radio[i]:
            radio[i].add(j)
            radio[j].add(i)
            extra -= 1
    return radio


@pytest.mark.parametrize("seed", range(6))
def test_radio_only_links_do_not_leak_records_across_components(seed: int) -> None:
    """Regression: robots hear every robot in radio range, but records of a robot that is not a graph
    neighbour must not enter the view, or the view never closes and the step burns the whole round budget."""
    a, _, _ = geometric(8, seed)
    b, _, _ = geometric(8, seed + 100)
    recs = a + [NodeRecord(r.node + 8, r.group, tuple(j + 8 for j in r.nbrs), r.weights) for r in b]
    radio = _radio_superset(recs, extra=6, seed=seed)
    previous = ((0, 1),)
    g = nx.Graph()
    g.add_nodes_from(range(16))
    g.add_edges_from((r.node, j) for r in recs for j in r.nbrs)
    protos = flood_sync(recs, range(16), previous=previous, budget=64, radio=radio)
    assert all(p.done for p in protos.values())
    assert max(p.round for p in protos.values()) <= max(nx.diameter(g.subgraph(c)) for c in
                                                        nx.connected_components(g)) + 1
    for p in protos.values():
        assert p.tree_status() == "graph_disconnected" and p.full_tree() == previous
        component = nx.node_connected_component(g, p.rid)
        assert set(p.records) == component


@pytest.mark.parametrize("seed", range(4))
def test_radio_only_links_leave_the_tree_of_a_connected_graph_unchanged(seed: int) -> None:
    recs, w, groups = geometric(20, seed)
    ref = lct(range(20), w, groups)
    protos = flood_sync(recs, range(20), budget=80, radio=_radio_superset(recs, extra=10, seed=seed))
    assert all(p.done for p in protos.values())
    if ref.status == "ok":
        assert all(p.full_tree() == ref.edges for p in protos.values())
