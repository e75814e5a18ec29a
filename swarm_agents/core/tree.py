"""The subgroup-constrained least-constraining spanning tree (docs/algorithms.md, "The least-constraining tree").

Lexicographic Kruskal on the key (1[g(i) != g(j)], w_ij, i, j): intra-subgroup edges first, then the
lightest edges joining subgroups. The keys are distinct, so the tree is unique; every distributed
protocol in :mod:`dmst` ends with exactly this tree. Also: detection of a disconnected graph or
subgroup and the keep-previous-tree fallback. An edge of weight +inf (or nan) is not eligible: the tree
functions ignore it as if it were absent (``problem.INELIGIBLE``: a blocked line of sight). Kept out: how the
weights are computed (:mod:`problem`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

Edge = tuple[int, int]
TreeStatus = Literal["ok", "graph_disconnected", "subgroup_disconnected"]


def canonical(i: int, j: int) -> Edge:
    return (i, j) if i < j else (j, i)


def eligible(w: float) -> bool:
    """An edge of weight ``w`` may be a tree edge (w < +inf; nan is not)."""
    return w < math.inf


def edge_key(e: Edge, w: float, groups: Sequence[int]) -> tuple[int, float, int, int]:
    """Lexicographic key of edge e = (i, j), i < j (4.3)."""
    i, j = e
    return (int(groups[i] != groups[j]), w, i, j)


class _UnionFind:
    def __init__(self, nodes: Iterable[int]) -> None:
        self.parent = {v: v for v in nodes}

    def find(self, v: int) -> int:
        root = v
        while self.parent[root] != root:
            root = self.parent[root]
        while self.parent[v] != root:
            self.parent[v], v = root, self.parent[v]
        return root

    def union(self, a: int, b: int) -> bool:
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return False
        if rb < ra:
            ra, rb = rb, ra
        self.parent[rb] = ra
        return True


@dataclass(frozen=True)
class TreeResult:
    """Kruskal's output: the edges (sorted), and whether G and every G[V_m] were connected."""

    edges: tuple[Edge, ...]
    status: TreeStatus


def lct(nodes: Sequence[int], weights: dict[Edge, float], groups: Sequence[int]) -> TreeResult:
    """Lexicographic Kruskal over ``nodes`` with edge weights {(i, j): w}, i < j (4.3); ineligible edges
    (w = +inf or nan) are skipped.

    Returns the spanning forest and a status: ``graph_disconnected`` when fewer than |V| - 1 edges were
    found, ``subgroup_disconnected`` when the number of intra-group tree edges is below |V| - M (9a).
    """
    node_set = set(nodes)
    uf = _UnionFind(node_set)
    ordered = sorted((edge_key(e, w, groups), e) for e, w in weights.items()
                     if e[0] in node_set and e[1] in node_set and eligible(w))
    chosen: list[Edge] = []
    intra = 0
    for key, e in ordered:
        if uf.union(*e):
            chosen.append(e)
            intra += 1 - key[0]
            if len(chosen) == len(node_set) - 1:
                break
    n_groups = len({groups[v] for v in node_set})
    status: TreeStatus = "ok"
    if len(chosen) < len(node_set) - 1:
        status = "graph_disconnected"
    elif intra < len(node_set) - n_groups:
        status = "subgroup_disconnected"
    return TreeResult(tuple(sorted(chosen)), status)


def choose_tree(result: TreeResult, previous: tuple[Edge, ...] | None) -> tuple[tuple[Edge, ...], bool]:
    """The tree to enforce: the new LCT when valid, else the previous one (4.3 fallback).

    Returns (edges, fell_back). With no previous tree the (partial) new forest is used.
    """
    if result.status == "ok" or previous is None:
        return result.edges, result.status != "ok"
    return previous, True


def component_trees(nodes: Sequence[int], weights: dict[Edge, float], groups: Sequence[int],
                    previous: tuple[Edge, ...] | None) -> tuple[tuple[Edge, ...], TreeStatus, bool]:
    """The tree to enforce with component trees (the central form of what :mod:`dmst` agents do).

    A connected graph: its LCT (or, with a split subgroup, the previous tree: 4.3). A disconnected one: the
    LCT of every component where it is valid, the previous edges inside the other components and the
    previous edges between components (so a previous tree that spanned the swarm and each subgroup still
    does, contracted over the components). With no previous tree (``None``, step 0) a component without a
    valid LCT gets its partial forest, as :func:`choose_tree` does (the agents enforce nothing there: they
    cannot tell step 0 from an empty previous tree). Returns (edges, status of the whole graph, fell_back).
    """
    weights = {e: w for e, w in weights.items() if eligible(w)}
    whole = lct(nodes, weights, groups)
    if whole.status != "graph_disconnected":
        edges, fell_back = choose_tree(whole, previous)
        return edges, whole.status, fell_back
    prev = previous or ()
    uf = _UnionFind(nodes)
    for i, j in weights:
        if i in uf.parent and j in uf.parent:
            uf.union(i, j)
    members: dict[int, list[int]] = {}
    for v in nodes:
        members.setdefault(uf.find(v), []).append(v)
    chosen: set[Edge] = set()
    for comp in members.values():
        inside = set(comp)
        res = lct(comp, {e: w for e, w in weights.items() if e[0] in inside and e[1] in inside}, groups)
        if res.status == "ok" or previous is None:  # no previous tree (step 0): the partial forest, as above
            chosen.update(res.edges)
        else:
            chosen.update(e for e in prev if e[0] in inside and e[1] in inside)
    chosen.update(e for e in prev if e[0] in uf.parent and e[1] in uf.parent and uf.find(e[0]) != uf.find(e[1]))
    return tuple(sorted(chosen)), "graph_disconnected", True
