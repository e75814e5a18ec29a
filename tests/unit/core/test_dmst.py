"""Dec-LCT flooding protocol: every robot ends with the central lexicographic Kruskal tree.

Reference: swarm_agents.core.tree.lct run centrally on the whole graph (itself checked against brute force
in test_tree_bruteforce.py) and networkx for connectivity. Random geometric graphs, several seeds, N from 5
to 48; random delivery orders and delays (hypothesis); drops repaired by retransmission within the budget.
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Callable

import networkx as nx
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from swarm_agents.core.dmst import NodeRecord, TreeProtocol, TreeRound, flood_sync
from swarm_agents.core.tree import canonical, component_trees, lct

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


# ----------------------------------------------------------------------------- component trees (lost beacons)
def grouped(n: int, seed: int, k: int = 3) -> Instance:
    """``geometric`` with connected subgroups, as in the scenarios: a multi-source BFS from ``k`` random robots
    labels each robot with its BFS parent's group (so every group is connected in the graph)."""
    recs, w, _ = geometric(n, seed)
    g = graph(w, n)
    rng = random.Random(seed)
    label: dict[int, int] = {}
    frontier = []
    for grp, v in enumerate(rng.sample(range(n), k)):
        label[v] = grp
        frontier.append(v)
    while frontier:
        nxt = []
        for v in frontier:
            for u in sorted(g[v]):
                if u not in label:
                    label[u] = label[v]
                    nxt.append(u)
        frontier = nxt
    groups = [label.get(v, 0) for v in range(n)]
    return [NodeRecord(r.node, groups[r.node], r.nbrs, r.weights) for r in recs], w, groups


def _cut(recs: list[NodeRecord], edges: set[tuple[int, int]]) -> list[NodeRecord]:
    """The records with ``edges`` gone at both ends (both beacons lost), weights kept for the rest."""
    out = []
    for r in recs:
        keep = [(j, wt) for j, wt in zip(r.nbrs, r.weights, strict=True)
                if (min(r.node, j), max(r.node, j)) not in edges]
        out.append(NodeRecord(r.node, r.group, tuple(j for j, _ in keep), tuple(wt for _, wt in keep)))
    return out


def _enforced_graph(protos: dict[int, TreeProtocol], heard: dict[int, set[int]]) -> set[tuple[int, int]]:
    """Union of the robots' enforced edges; asserts both endpoints of every edge agree."""
    per = {rid: set(p.enforced(heard=heard[rid])) for rid, p in protos.items()}
    union = set().union(*per.values())
    for i, j in union:
        assert (i, j) in per[i] and (i, j) in per[j], f"endpoints disagree on {(i, j)}"
    return union


def _expected(recs: list[NodeRecord], previous: tuple[tuple[int, int], ...], groups: list[int],
              w: dict[tuple[int, int], float]) -> set[tuple[int, int]]:
    """Reference, from networkx and the central lct: every component's LCT where it is valid (else the previous
    edges inside it), plus the previous edges between components."""
    g = nx.Graph()
    g.add_nodes_from(r.node for r in recs)
    g.add_edges_from((r.node, j) for r in recs for j in r.nbrs)
    comp = {v: k for k, c in enumerate(nx.connected_components(g)) for v in c}
    out: set[tuple[int, int]] = set()
    for c in nx.connected_components(g):
        res = lct(sorted(c), {e: wt for e, wt in w.items() if g.has_edge(*e) and e[0] in c}, groups)
        out |= set(res.edges) if res.status == "ok" else {e for e in previous if e[0] in c and e[1] in c}
    out |= {e for e in previous if comp[e[0]] != comp[e[1]]}
    return out


@pytest.mark.parametrize("seed", range(6))
def test_step_zero_enforces_each_components_tree(seed: int) -> None:
    """No previous tree and a disconnected graph: every robot of a component with a valid LCT enforces that
    tree's incident edges (before component trees, nothing at all was enforced for the whole run)."""
    a, wa, ga = geometric(8, seed)
    b, wb, gb = geometric(8, seed + 100)
    recs = a + [NodeRecord(r.node + 8, r.group, tuple(j + 8 for j in r.nbrs), r.weights) for r in b]
    w = {**wa, **{(i + 8, j + 8): v for (i, j), v in wb.items()}}
    groups = ga + gb
    protos = flood_sync(recs, range(16), budget=64)
    got = _enforced_graph(protos, {r: set() for r in range(16)})
    assert got == _expected(recs, (), groups, w)
    for c in nx.connected_components(graph(w, 16)):
        if lct(sorted(c), {e: v for e, v in w.items() if e[0] in c}, groups).status == "ok":
            assert nx.is_tree(nx.Graph(e for e in got if e[0] in c)) or len(c) == 1


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(6, 30), cut_p=st.floats(0.0, 0.4), cut_seed=st.integers(0, 999))
def test_lost_beacons_keep_the_swarm_and_every_subgroup_spanned(seed: int, n: int, cut_p: float,
                                                                cut_seed: int) -> None:
    """The previous tree spans the swarm; this step random edges are lost at both ends (their beacons did not
    arrive), splitting the views into components. The robots enforce exactly the reference set, and (networkx)
    it spans the swarm and each subgroup, as the previous tree did."""
    recs, w, groups = grouped(n, seed)
    full = lct(range(n), w, groups)
    assume(full.status == "ok")  # a connected instance (nearly all are)
    previous = full.edges
    rng = random.Random(cut_seed)
    lost = {e for e in sorted(w) if rng.random() < cut_p}
    cut = _cut(recs, lost)
    protos = flood_sync(cut, range(n), previous=previous, budget=4 * n)
    heard = {r: {j for e in previous if r in e for j in e if j != r} for r in range(n)}  # in radio range
    got = _enforced_graph(protos, heard)
    kept_w = {e: v for e, v in w.items() if e not in lost}
    assert got == _expected(cut, previous, groups, kept_w)
    assert got == set(component_trees(list(range(n)), kept_w, groups, previous)[0])  # the central planner's rule
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(got)
    assert nx.is_connected(g)
    for grp in set(groups):
        members = [v for v in range(n) if groups[v] == grp]
        assert nx.is_connected(g.subgraph(members)) or len(members) == 1


@pytest.mark.parametrize("seed", range(4))
def test_a_robot_heard_one_way_leaves_the_others_their_component_tree(seed: int) -> None:
    """Robot x lists y but y lost x's beacon: x's record reaches the others through the robots that list it,
    yet x is in no component with them. They still adopt their component's tree; x and y keep their previous
    edge at both ends."""
    recs, w, groups = grouped(20, seed)
    full = lct(range(20), w, groups)
    assert full.status == "ok"
    previous = full.edges
    x = next(v for v in range(20) if sum(v in e for e in previous) == 1)  # a leaf of the previous tree
    y = next(j for e in previous if x in e for j in e if j != x)
    # y and every other robot lost x's beacons; x heard them all (x lists its neighbours, nobody lists x)
    cut = [r if r.node == x else NodeRecord(r.node, r.group, tuple(j for j in r.nbrs if j != x),
                                            tuple(wt for j, wt in zip(r.nbrs, r.weights, strict=True) if j != x))
           for r in recs]
    radio = {r.node: set(recs[r.node].nbrs) for r in recs}
    protos = flood_sync(cut, range(20), previous=previous, budget=80, radio=radio)
    rest = [v for v in range(20) if v != x]
    assert all(protos[v].component == frozenset(rest) for v in rest)
    heard = {r: {j for e in previous if r in e for j in e if j != r} for r in range(20)}
    got = _enforced_graph(protos, heard)
    ref_rest = lct(rest, {e: v for e, v in w.items() if x not in e}, groups)
    assert ref_rest.status == "ok"  # x was a leaf: the rest stays connected, every subgroup too
    assert got == set(ref_rest.edges) | {canonical_edge(x, y)}


def canonical_edge(i: int, j: int) -> tuple[int, int]:
    return (min(i, j), max(i, j))


def _block(recs: list[NodeRecord], w: dict[tuple[int, int], float], seed: int,
           share: float) -> tuple[list[NodeRecord], dict[tuple[int, int], float], set[tuple[int, int]]]:
    """The same records with a random share of the edges ineligible (weight +inf: a blocked line of sight);
    share 1.0: every edge between the lower and the upper half of the ids (a wall across a connected graph)."""
    rng = random.Random(seed)
    half = len(recs) // 2
    if share == 1.0:
        blocked = {e for e in w if (e[0] < half) != (e[1] < half)}
    else:
        blocked = {e for e in sorted(w) if rng.random() < share} or {rng.choice(sorted(w))}
    out = [NodeRecord(r.node, r.group, r.nbrs, tuple(math.inf if canonical(r.node, j) in blocked else v
                                                       for j, v in zip(r.nbrs, r.weights, strict=True)))
           for r in recs]
    return out, {e: v for e, v in w.items() if e not in blocked}, blocked


BIG_W = 1e3  # > sum |w| of these instances: every inter-group edge after every intra-group edge


@pytest.mark.parametrize("n", [8, 20, 48])
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("share", [0.1, 0.3, 1.0])
def test_blocked_edges_carry_records_but_never_enter_the_tree(n: int, seed: int, share: float) -> None:
    """Records flood over every mutual edge, but a robot's component and tree use eligible edges only: every
    robot holds the minimum spanning tree of the eligible graph (networkx, with the subgroup penalty), or
    reports the split, and its component is its networkx component of the eligible graph."""
    recs, w, groups = geometric(n, seed)
    recs, eligible, blocked = _block(recs, w, seed, share)
    assert blocked
    if share == 1.0:  # the wall splits a graph that the records still span
        assert nx.is_connected(graph(w, n)) and not nx.is_connected(graph(eligible, n))
    g = graph(eligible, n)
    protos = flood_sync(recs, range(n), budget=4 * n)
    ref = lct(range(n), {**eligible, **dict.fromkeys(blocked, math.inf)}, groups)
    assert ref == lct(range(n), eligible, groups)
    for p in protos.values():
        assert not set(p.full_tree()) & blocked
        assert p.component == frozenset(nx.node_connected_component(g, p.rid))
    if ref.status == "ok":
        h = nx.Graph()
        h.add_nodes_from(range(n))
        h.add_weighted_edges_from((i, j, v + BIG_W * (groups[i] != groups[j])) for (i, j), v in eligible.items())
        mst = tuple(sorted(canonical(a, b) for a, b in nx.minimum_spanning_tree(h, algorithm="kruskal").edges()))
        assert ref.edges == mst
        assert all(p.full_tree() == ref.edges and p.tree_status() == "ok" for p in protos.values())
    else:
        assert all(p.tree_status() != "ok" for p in protos.values())
    # the central form agrees: component trees over the weights with +inf equal those over the eligible edges
    full = {**eligible, **dict.fromkeys(blocked, math.inf)}
    assert component_trees(list(range(n)), full, groups, None) == component_trees(list(range(n)), eligible, groups,
                                                                                  None)
    for p in protos.values():
        if p.component_ok:
            central, _, _ = component_trees(list(range(n)), eligible, groups, None)
            assert set(p.adopted) <= set(central)


@pytest.mark.parametrize("n,seed", [(12, 0), (33, 1), (48, 2)])
def test_without_loss_every_robot_sends_each_record_once(n: int, seed: int) -> None:
    """A neighbour's answer to our round-r message is its round r + 1 one, so a record sent in round r is not sent
    again in round r + 1: without loss no robot sends a record twice, and every robot still holds the central
    tree (the whole-id ``have`` protocol of wire version 4 sent each record ~1.8 times per robot)."""
    recs, w, groups = geometric(n, seed)
    connected = nx.is_connected(graph(w, n))
    protos = {r.node: TreeProtocol(r.node, r, frozenset(range(n))) for r in recs}
    sent: dict[int, list[int]] = {rid: [] for rid in protos}
    for _ in range(200):
        if all(p.done for p in protos.values()):
            break
        out = {rid: p.outgoing() for rid, p in protos.items() if not p.done}
        for rid, m in out.items():
            sent[rid].extend(rec.node for rec in m.records)
        for p in protos.values():
            if not p.done:
                p.on_round({nb: out[nb] for nb in p.neighbours if nb in out})
    assert all(p.done for p in protos.values())
    for rid, nodes in sent.items():
        assert len(nodes) == len(set(nodes)), (rid, sorted(nodes))
    ref = lct(range(n), w, groups)
    if connected and ref.status == "ok":
        assert {p.full_tree() for p in protos.values()} == {ref.edges}


def test_an_incomplete_robot_waits_for_its_complete_neighbours() -> None:
    """Robot 2 of the path 0 - 1 - 2 - 3 lost the round in which 1 and 3 relayed what it lacked. Its neighbours
    are complete, but it is not: it must wait for their next messages (which carry the records), not run through
    its rounds on nothing."""
    path = [NodeRecord(0, 0, (1,), (0.1,)), NodeRecord(1, 0, (0, 2), (0.1, 0.2)),
            NodeRecord(2, 1, (1, 3), (0.2, 0.3)), NodeRecord(3, 1, (2,), (0.3,))]
    p = TreeProtocol(2, path[2], frozenset(range(4)))
    done_1 = TreeRound(1, 0, (path[1],), (1,), True, ())
    done_3 = TreeRound(3, 0, (path[3],), (3,), True, ())
    p.outgoing()
    p.on_round({1: done_1, 3: done_3})
    assert not p.complete and p.neighbour_complete == {1: True, 3: True}
    assert p.waiting_for() == (1, 3)
    p.outgoing()
    p.on_round({1: TreeRound(1, 1, (path[0],), (0,), True, ()), 3: TreeRound(3, 1, (), (), True, ())})
    assert p.complete and p.waiting_for() == ()
