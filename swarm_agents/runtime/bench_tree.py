"""``swarm bench tree``: Dec-LCT flooding rounds per step against the graph diameter (and messages sent).

Instances: the paper48 layout grown to N robots with the scenario's noise; every robot's node record is
built exactly as an agent builds it (measured range, canonical-order weights), the protocol is run with
synchronous rounds (:func:`swarm_agents.core.dmst.flood_sync`), and each robot's tree is checked against the
centralised lexicographic Kruskal. Goal: rounds <= diameter + 5.
"""

from __future__ import annotations

import argparse
import time

import networkx as nx
import numpy as np

from sim_server.scenario import group_of, initial_positions, load_scenario, targets
from swarm_agents.core import problem, tree
from swarm_agents.core.config import MethodSpec
from swarm_agents.core.dmst import NodeRecord, flood_sync

from . import benches
from .setup import control_config


def _records(n: int, seed: int) -> tuple[list[NodeRecord], dict[tuple[int, int], float], list[int]]:
    sc = load_scenario("paper48").with_overrides(robots=n)
    cfg = control_config(sc)
    spec = MethodSpec.for_method("dec-lct", cfg)
    rng = np.random.default_rng(seed)
    x = initial_positions(sc)
    S = sc.noise.sensor_matrix
    x_hat = x + rng.multivariate_normal(np.zeros(2), S, size=n)
    cov = np.tile(S, (n, 1, 1))
    u_nom = problem.nominal_control(x_hat, targets(sc, 0), cfg)
    edges = problem.candidate_edges(x_hat, cfg.r_comm_m, None)
    w = problem.edge_weights(cfg, spec, edges, x_hat, cov, u_nom)
    groups = [int(g) for g in group_of(sc)]
    nbrs: dict[int, list[int]] = {i: [] for i in range(n)}
    for i, j in edges:
        nbrs[i].append(j)
        nbrs[j].append(i)
    recs = [NodeRecord(i, groups[i], tuple(sorted(nbrs[i])), tuple(w[(min(i, j), max(i, j))] for j in sorted(nbrs[i])))
            for i in range(n)]
    return recs, w, groups


def bench_tree(sizes: tuple[int, ...] = (48, 200, 500), seeds: int = 3, quick: bool = False) -> str:
    if quick:
        sizes, seeds = (48, 200), 2
    lines = ["| N | seed | edges | diameter | rounds (max over robots) | rounds - diameter | records sent | "
             "all trees == Kruskal | protocol ms |", "|---|---|---|---|---|---|---|---|---|"]
    for n in sizes:
        for seed in range(seeds):
            recs, w, groups = _records(n, seed)
            g = nx.Graph()
            g.add_nodes_from(range(n))
            g.add_edges_from(w)
            diam = nx.diameter(g) if nx.is_connected(g) else -1
            t0 = time.perf_counter()
            protos = flood_sync(recs, range(n), budget=4 * n)
            dt = time.perf_counter() - t0
            ref = tree.lct(range(n), w, groups)
            same = all(p.full_tree() == ref.edges for p in protos.values()) if ref.status == "ok" else \
                all(p.tree_status() != "ok" for p in protos.values())
            rounds = max(p.round for p in protos.values())
            sent = sum(p.records_sent for p in protos.values())
            lines.append(f"| {n} | {seed} | {len(w)} | {diam} | {rounds} | {rounds - diam} | {sent} | {same} | "
                         f"{dt * 1e3:.0f} |")
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``swarm bench tree [--quick]``."""
    benches.add_quick_bench(sub, "tree", __doc__, lambda quick: bench_tree(quick=quick))


if __name__ == "__main__":
    print(bench_tree())
