"""CentralPlanner per method against independently rebuilt trees and rows (docs/algorithms.md, "Methods",
"The least-constraining tree", "The per-step problem")."""

from __future__ import annotations

import dataclasses
import math

import networkx as nx
import numpy as np
import pytest

from swarm_agents.core.central import CentralPlanner
from swarm_agents.core.config import ControlConfig

from . import _reference as ref

N = 12
ALPHA = 0.5
BIG_W = 1e3  # > sum |w|: puts every inter-group edge after every intra-group edge (4.3)


# the candidate C-BOX splits of conn_split = "optimal" (docs/algorithms.md, "Optimal composition")
SPLITS = [ref.SPLIT] + [(h, 0.05, 1.0 - h - 0.05) for h in (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)]


def instance(seed: int, conn_split: str = "fixed") -> tuple[ControlConfig, np.ndarray, np.ndarray, np.ndarray,
                                                            list[int]]:
    """4 x 3 jittered grid (spacing 0.25), one subgroup per grid row, random targets, one obstacle nearby."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(4) * 0.25, np.arange(3) * 0.25)
    x = np.column_stack([gx.ravel(), gy.ravel()]) - [0.375, 0.25] + rng.uniform(-0.03, 0.03, (N, 2))
    groups = [k // 4 for k in range(N)]
    cfg = ControlConfig(alpha_mps=ALPHA, obstacles=((0.0, 0.85),), conn_split=conn_split)  # type: ignore[arg-type]
    targets = rng.uniform(-1.5, 1.5, (N, 2))
    return cfg, x, np.tile(ref.COV, (N, 1, 1)), targets, groups


def ref_nominal(x: np.ndarray, targets: np.ndarray, cfg: ControlConfig) -> np.ndarray:
    u = -cfg.gain * (x - targets)
    lim = cfg.alpha_mps * math.cos(math.pi / 8)
    nrm = np.linalg.norm(u, axis=1, keepdims=True)
    return np.where(nrm > lim, u * lim / np.maximum(nrm, 1e-300), u)


def ref_edges(x: np.ndarray, r_comm: float) -> list[tuple[int, int]]:
    return [(i, j) for i in range(N) for j in range(i + 1, N) if np.linalg.norm(x[i] - x[j]) <= r_comm]


def ref_conn_rows(method: str, cfg: ControlConfig, x: np.ndarray, i: int, j: int,
                  u_nom: np.ndarray | None = None) -> list:
    if method.startswith("mccst"):
        return [ref.cdet(x[i], x[j], cfg.r_comm_m, cfg.gamma_c)]
    if cfg.conn_split == "fixed":
        return ref.cbox(x[i], x[j], ref.COV, ref.COV, cfg.r_comm_m, cfg.gamma_c, cfg.sigma_c)
    # brute force: the candidate split whose rows the nominal controls violate least (first on ties)
    assert u_nom is not None
    cands = [ref.cbox(x[i], x[j], ref.COV, ref.COV, cfg.r_comm_m, cfg.gamma_c, cfg.sigma_c, sp) for sp in SPLITS]
    return min(cands, key=lambda rows: ref.edge_weight(rows, u_nom[i], u_nom[j]))



def ref_tree(method: str, cfg: ControlConfig, x: np.ndarray, targets: np.ndarray,
             groups: list[int]) -> tuple[tuple[int, int], ...]:
    """networkx MST with weights w + BIG_W * 1[cross-group], w from the reference rows of 4.2."""
    u_nom = ref_nominal(x, targets, cfg)
    g = nx.Graph()
    for i, j in ref_edges(x, cfg.r_comm_m):
        w = ref.edge_weight(ref_conn_rows(method, cfg, x, i, j, u_nom), u_nom[i], u_nom[j])
        g.add_edge(i, j, weight=w + BIG_W * (groups[i] != groups[j]))
    mst = nx.minimum_spanning_tree(g, algorithm="kruskal")
    return tuple(sorted((min(e), max(e)) for e in mst.edges()))


def ref_dense_rows(method: str, cfg: ControlConfig, x: np.ndarray, safety: list[tuple[int, int]],
                   tree: tuple[tuple[int, int], ...],
                   u_nom: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Independently rebuilt, normalised rows as G u + g >= 0 over the stacked u (2N,); and the obstacle row count."""
    use_z = method != "mccst"  # mccst-uncertain keeps the uncertainty-aware safety rows
    G_rows, g = [], []

    def add(i: int, ai: np.ndarray, j: int | None, aj: np.ndarray | None, b: float) -> None:
        row = np.zeros(2 * N)
        row[2 * i: 2 * i + 2] = ai
        if j is not None and aj is not None:
            row[2 * j: 2 * j + 2] = aj
        G_rows.append(row)
        g.append(b)

    for i, j in safety:
        ai, aj, b = ref.unit_row(*ref.slin(x[i], x[j], ref.COV, ref.COV, cfg.r_safe_m, cfg.gamma_s, cfg.sigma_s,
                                           use_z=use_z))
        add(i, ai, j, aj, b)
    for i, j in tree:
        for row in ref_conn_rows(method, cfg, x, i, j, u_nom):
            ai, aj, b = ref.unit_row(*row)
            add(i, ai, j, aj, b)
    n_obs = 0
    for i in range(N):
        for xo in cfg.obstacles:
            if np.linalg.norm(x[i] - np.array(xo)) <= 1.0:  # 9a obstacle filter
                a, b = ref.olin(x[i], ref.COV, np.array(xo), cfg.r_obs_m, cfg.gamma_o, cfg.sigma_o, use_z=use_z)
                a, _, b = ref.unit_row(a, None, b)
                add(i, a, None, None, b)
                n_obs += 1
    return np.array(G_rows), np.array(g), n_obs


def check_rows_hold(method: str, cfg: ControlConfig, x: np.ndarray, u: np.ndarray,
                    safety: list[tuple[int, int]], tree: tuple[tuple[int, int], ...],
                    u_nom: np.ndarray | None = None) -> None:
    """Every independently rebuilt (normalised) row value >= -1e-6 at u, and the 8-gon bound."""
    G, g, n_obs = ref_dense_rows(method, cfg, x, safety, tree, u_nom)
    assert n_obs > 0
    vals = G @ u.reshape(-1) + g
    assert vals.min() >= -1e-6, vals.min()
    A, h = ref.octagon(cfg.alpha_mps)
    assert np.all(u @ A.T <= h + 1e-6)


SEEDS = [0, 1, 2]


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
def test_nominal_method_returns_the_saturated_nominal_control(seed: int) -> None:
    cfg, x, cov, targets, groups = instance(seed)
    plan = CentralPlanner(cfg, "nominal", groups).plan(x, cov, targets, None)
    u_ref = ref_nominal(x, targets, cfg)
    np.testing.assert_allclose(plan.u, u_ref, atol=1e-15, rtol=0)
    np.testing.assert_allclose(plan.u_nom, u_ref, atol=1e-15, rtol=0)
    assert plan.qp_status is None and plan.tree == () and plan.n_pair_rows == 0


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
@pytest.mark.parametrize(("method", "conn_split"), [("central-lct", "fixed"), ("central-lct", "optimal"),
                                                    ("mccst", "fixed"), ("mccst-uncertain", "fixed")])
def test_lct_methods_enforce_the_subgroup_first_mst_and_their_rows(method: str, conn_split: str, seed: int) -> None:
    cfg, x, cov, targets, groups = instance(seed, conn_split)
    plan = CentralPlanner(cfg, method, groups).plan(x, cov, targets, None)
    tree = ref_tree(method, cfg, x, targets, groups)
    assert plan.tree == tree
    assert plan.tree_status == "ok" and not plan.tree_fallback
    safety = ref_edges(x, cfg.r_comm_m)
    k = 1 if method.startswith("mccst") else 4
    assert plan.n_pair_rows == len(safety) + k * len(tree)
    assert plan.qp_status == "optimal"
    np.testing.assert_allclose(plan.u_nom, ref_nominal(x, targets, cfg), atol=1e-15)
    check_rows_hold(method, cfg, x, plan.u, safety, tree, ref_nominal(x, targets, cfg))
    assert not np.allclose(plan.u, plan.u_nom, atol=1e-6)  # some row is active: the check is not vacuous


def moved(seed: int, x: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1000 + seed)
    return x + rng.uniform(-0.02, 0.02, x.shape), rng.uniform(-1.5, 1.5, targets.shape)


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
def test_fixed_lct_keeps_its_first_tree_when_positions_move(seed: int) -> None:
    cfg, x, cov, targets, groups = instance(seed)
    planner = CentralPlanner(cfg, "fixed-lct", groups)
    first = planner.plan(x, cov, targets, None)
    assert first.tree == ref_tree("fixed-lct", cfg, x, targets, groups)
    x2, targets2 = moved(seed, x, targets)
    assert ref_tree("central-lct", cfg, x2, targets2, groups) != first.tree  # recomputing would change it
    second = planner.plan(x2, cov, targets2, None)
    assert second.tree == first.tree
    safety2 = ref_edges(x2, cfg.r_comm_m)
    assert second.n_pair_rows == len(safety2) + 4 * len(first.tree)
    assert second.qp_status == "optimal"
    check_rows_hold("fixed-lct", cfg, x2, second.u, safety2, first.tree)


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
def test_fixed_graph_enforces_every_initial_edge(seed: int) -> None:
    cfg, x, cov, targets, groups = instance(seed)
    planner = CentralPlanner(cfg, "fixed-graph", groups)
    first = planner.plan(x, cov, targets, None)
    e0 = tuple(ref_edges(x, cfg.r_comm_m))
    assert first.tree == e0
    assert first.n_pair_rows == len(e0) + 4 * len(e0)
    x2, targets2 = moved(seed, x, targets)
    second = planner.plan(x2, cov, targets2, None)
    assert second.tree == e0
    assert second.n_pair_rows == len(ref_edges(x2, cfg.r_comm_m)) + 4 * len(e0)
    for plan, xx in ((first, x), (second, x2)):
        if plan.qp_status == "optimal":
            check_rows_hold("fixed-graph", cfg, xx, plan.u, ref_edges(xx, cfg.r_comm_m), e0)


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
def test_central_lct_keeps_the_previous_tree_when_the_graph_disconnects(seed: int) -> None:
    """4.3 fallback: robot 0 jumps out of range; the previous tree stays enforced (its stretched edge with C-BOX
    rows only, 9a), the hard QP is then infeasible and the slack QP of 3.7 must be returned."""
    cfg, x, cov, targets, groups = instance(seed)
    planner = CentralPlanner(cfg, "central-lct", groups)
    first = planner.plan(x, cov, targets, None)
    x2 = x.copy()
    x2[0] += [3.0, 0.0]
    second = planner.plan(x2, cov, targets, None)
    assert second.tree_status == "graph_disconnected" and second.tree_fallback
    assert second.tree == first.tree
    safety2 = ref_edges(x2, cfg.r_comm_m)
    assert second.n_pair_rows == len(safety2) + 4 * len(first.tree)
    G, g, _ = ref_dense_rows("central-lct", cfg, x2, safety2, first.tree)
    u_nom = ref_nominal(x2, targets, cfg)
    assert ref.dense_qp(u_nom, G, g, ALPHA)[1] == -1  # infeasible: robot 0 cannot close 3 m at once
    u_ref, _, flag = ref.dense_slack_qp(u_nom, G, g, ALPHA, cfg.slack_weight)
    assert flag == 1
    assert second.qp_status == "slack"
    np.testing.assert_allclose(second.u, u_ref, atol=1e-5, rtol=0)


def test_dec_lct_is_not_a_central_method() -> None:
    cfg, _, _, _, groups = instance(0)
    with pytest.raises(ValueError, match="dec-lct"):
        CentralPlanner(cfg, "dec-lct", groups)


# ------------------------------------------------------------------- the graph reading and line of sight
def bridge_instance() -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """Two 3 x 2 clusters (spacing 0.25) joined by exactly one measured pair, robots 5 and 6 (0.552 m apart)."""
    a = np.array([(c * 0.25, r * 0.25) for r in range(2) for c in range(3)])
    x = np.vstack([a, a + np.array([1.05, 0.3])])
    targets = x + np.array([0.05, 0.0])
    return x, np.tile(ref.COV, (N, 1, 1)), targets, [0] * 6 + [1] * 6


def test_the_graph_reading_changes_the_central_graph_when_a_measured_edge_is_not_heard() -> None:
    """The radio misses the one measured pair between the clusters: measured-and-heard leaves it out (the graph
    is disconnected, the tree a forest), measured keeps it (the tree spans, through it, and its safety row is in
    the QP). Reference: the brute-force measured pairs and networkx."""
    x, cov, targets, groups = bridge_instance()
    measured = ref_edges(x, 0.6)
    assert (5, 6) in measured
    h = nx.Graph(measured)
    assert list(nx.bridges(h)) == [(5, 6)] or set(nx.bridges(h)) == {(5, 6)}
    links = [e for e in measured if e != (5, 6)]  # (5, 6) is not heard
    heard = CentralPlanner(ControlConfig(alpha_mps=ALPHA), "central-lct", groups)
    paper = CentralPlanner(ControlConfig(alpha_mps=ALPHA, graph="measured"), "central-lct", groups)
    live = list(range(N))
    assert heard.graph(x, links, live) == links
    assert paper.graph(x, links, live) == measured
    p_heard, p_paper = heard.plan(x, cov, targets, links), paper.plan(x, cov, targets, links)
    assert p_heard.tree_status == "graph_disconnected" and (5, 6) not in p_heard.tree
    assert p_paper.tree_status == "ok" and (5, 6) in p_paper.tree
    assert nx.is_tree(nx.Graph(p_paper.tree)) and len(p_paper.tree) == N - 1
    assert p_paper.n_pair_rows - p_heard.n_pair_rows == 1 + 4 * (len(p_paper.tree) - len(p_heard.tree))


def test_measured_graph_ignores_placeholder_estimates_of_dead_robots() -> None:
    x, _, _, groups = bridge_instance()
    x = x.copy()
    x[3] = x[4]  # robot 3 is dead: its row is a stale placeholder on top of robot 4
    planner = CentralPlanner(ControlConfig(alpha_mps=ALPHA, graph="measured"), "central-lct", groups)
    live = [r for r in range(N) if r != 3]
    assert planner.graph(x, None, live) == [e for e in ref_edges(x, 0.6) if 3 not in e]


def los_instance(seed: int) -> tuple[ControlConfig, np.ndarray, np.ndarray, np.ndarray, list[int], set]:
    """instance(seed) with a small obstacle (line-of-sight radius 0.06 m) at the midpoint of the first vertical
    edge (between two grid rows, i.e. subgroups) of the reference tree without it, so that line of sight has to
    change the tree while every subgroup stays connected; the blocked pairs by the exact reference."""
    cfg0, x, cov, targets, groups = instance(seed)
    i, j = next(e for e in ref_tree("central-lct", cfg0, x, targets, groups) if e[1] == e[0] + 4)
    centre = (x[i] + x[j]) / 2.0
    cfg = ControlConfig(alpha_mps=ALPHA, obstacles=((float(centre[0]), float(centre[1])),), los_radius_m=0.06,
                        r_obs_m=0.08)
    blocked = {e for e in ref_edges(x, cfg.r_comm_m) if ref.blocked_exact(x[e[0]], x[e[1]], centre[None, :], 0.06)}
    assert (i, j) in blocked
    return cfg, x, cov, targets, groups, blocked


def ref_tree_over(method: str, cfg: ControlConfig, x: np.ndarray, targets: np.ndarray, groups: list[int],
                  edges: list[tuple[int, int]]) -> tuple[tuple[int, int], ...]:
    """ref_tree over the given edges only."""
    u_nom = ref_nominal(x, targets, cfg)
    g = nx.Graph()
    for i, j in edges:
        w = ref.edge_weight(ref_conn_rows(method, cfg, x, i, j, u_nom), u_nom[i], u_nom[j])
        g.add_edge(i, j, weight=w + BIG_W * (groups[i] != groups[j]))
    return tuple(sorted((min(e), max(e)) for e in nx.minimum_spanning_tree(g, algorithm="kruskal").edges()))


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
@pytest.mark.parametrize("method", ["central-lct", "mccst"])
def test_a_pair_blocked_from_sight_keeps_its_safety_row_but_is_never_a_tree_edge(method: str, seed: int) -> None:
    cfg, x, cov, targets, groups, blocked = los_instance(seed)
    measured = ref_edges(x, cfg.r_comm_m)
    plan = CentralPlanner(cfg, method, groups).plan(x, cov, targets, None)
    clear = [e for e in measured if e not in blocked]
    assert plan.tree == ref_tree_over(method, cfg, x, targets, groups, clear)
    assert not set(plan.tree) & blocked and plan.tree_status == "ok"
    assert plan.n_pair_rows == len(measured) + (1 if method == "mccst" else 4) * len(plan.tree)
    unblocked = CentralPlanner(dataclasses.replace(cfg, los_radius_m=0.0), method, groups).plan(x, cov, targets, None)
    assert set(unblocked.tree) & blocked  # without line of sight the tree would use a blocked pair


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
def test_fixed_graph_enforces_only_the_initial_edges_in_sight(seed: int) -> None:
    cfg, x, cov, targets, groups, blocked = los_instance(seed)
    plan = CentralPlanner(cfg, "fixed-graph", groups).plan(x, cov, targets, None)
    assert plan.tree == tuple(e for e in ref_edges(x, cfg.r_comm_m) if e not in blocked)
