"""Metrics against independent references: networkx Laplacians for lambda2, double loops for the rest."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from scipy.sparse.csgraph import laplacian

from sim_server.metrics import MetricSpec, adjacency, evaluate, lambda2_of
from sim_server.scenario import ScenarioError, initial_positions, load_scenario


def nx_lambda2(x: np.ndarray, r: float, nodes: list[int] | None = None) -> float:
    g = nx.Graph()
    nodes = list(range(len(x))) if nodes is None else nodes
    g.add_nodes_from(nodes)
    for a, i in enumerate(nodes):
        for j in nodes[a + 1:]:
            if 0 < math.hypot(*(x[i] - x[j])) <= r:
                g.add_edge(i, j)
    lap = nx.laplacian_matrix(g, nodelist=nodes).toarray().astype(float)
    return float(np.linalg.eigvalsh(lap)[1])


def spec_for(n: int, groups: list[int], obstacles: tuple[tuple[float, float], ...] = (),
             range_m: float = 0.6, dense_max: int = 200) -> MetricSpec:
    return MetricSpec(robot_threshold_m=0.06, obstacle_threshold_m=0.23, range_m=range_m,
                      robot_diameter_m=0.03, obstacle_radius_m=0.2, obstacles=obstacles,
                      group=tuple(groups), dense_max=dense_max)


@pytest.mark.parametrize(("seed", "n", "side"), [(0, 30, 1.5), (1, 80, 2.5), (2, 150, 3.0), (3, 60, 6.0)])
def test_lambda2_matches_networkx(seed: int, n: int, side: float) -> None:
    x = np.random.default_rng(seed).uniform(0.0, side, (n, 2))
    assert abs(lambda2_of(adjacency(x, 0.6)) - nx_lambda2(x, 0.6)) <= 1e-9


@pytest.mark.parametrize("seed", [0, 1])
def test_sparse_lambda2_matches_networkx(seed: int) -> None:
    x = np.random.default_rng(seed).uniform(0.0, 3.5, (300, 2))
    ref = nx_lambda2(x, 0.5)
    assert ref > 1e-6
    assert abs(lambda2_of(adjacency(x, 0.5), dense_max=50) - ref) <= 1e-8


def _connected_geometric(rng: np.random.Generator, n: int) -> np.ndarray:
    """n uniform points in a square sized for mean degree ~8 at range 0.6, redrawn until connected."""
    side = 0.6 * math.sqrt(math.pi * n / 8.0)
    while True:
        x = rng.uniform(0.0, side, (n, 2))
        if nx.is_connected(nx.from_scipy_sparse_array(adjacency(x, 0.6))):
            return x


@pytest.mark.parametrize("n", [3, 20, 60, 150, 300])
def test_sparse_lambda2_equals_dense_on_connected_graphs(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(3):
        adj = adjacency(_connected_geometric(rng, n), 0.6)
        dense = lambda2_of(adj, dense_max=n)  # eigvalsh
        sparse = lambda2_of(adj, dense_max=2)  # ARPACK shift-invert, forced
        assert dense > 0.0
        assert abs(sparse - dense) <= 1e-9, (sparse, dense)


@pytest.mark.parametrize("side", [7, 12, 17])
def test_sparse_lambda2_equals_dense_on_square_grids_where_it_is_a_double_eigenvalue(side: int) -> None:
    k = np.arange(side * side)
    adj = adjacency(np.column_stack([k % side, k // side]).astype(float), 2.0)  # exact integer distances
    dense = np.linalg.eigvalsh(laplacian(adj).toarray())
    assert dense[2] - dense[1] < 1e-9  # x and y modes
    assert abs(lambda2_of(adj, dense_max=2) - dense[1]) <= 1e-9
    assert abs(lambda2_of(adj, dense_max=side * side) - dense[1]) <= 1e-9


@pytest.mark.parametrize("robots", [200, 1000])
def test_lambda2_of_the_generated_grids_sparse_equals_dense(robots: int) -> None:
    sc = load_scenario("grid").with_overrides(robots=robots)
    adj = adjacency(initial_positions(sc), sc.radio.range_m)
    assert abs(lambda2_of(adj) - float(np.linalg.eigvalsh(laplacian(adj).toarray())[1])) <= 1e-9


@pytest.mark.parametrize("n", [20, 150, 300])
def test_sparse_and_dense_lambda2_are_exactly_zero_when_disconnected(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    a, b = _connected_geometric(rng, n // 2), _connected_geometric(rng, n - n // 2)
    adj = adjacency(np.vstack([a, b + 1000.0]), 0.6)
    assert lambda2_of(adj, dense_max=2) == 0.0
    assert lambda2_of(adj, dense_max=n) == 0.0
    isolated = adjacency(np.vstack([a, [[-1000.0, -1000.0]]]), 0.6)  # one robot out of range
    assert lambda2_of(isolated, dense_max=2) == 0.0


def test_disconnected_graph_has_zero_lambda2() -> None:
    rng = np.random.default_rng(5)
    x = np.vstack([rng.uniform(0, 0.5, (20, 2)), rng.uniform(10, 10.5, (20, 2))])
    assert abs(nx_lambda2(x, 0.6)) < 1e-9
    m = evaluate(spec_for(40, [0] * 40), 0, x, x, np.zeros((40, 2)), np.zeros((40, 2)))
    assert m.lambda2 == 0.0
    assert lambda2_of(adjacency(x, 0.6), dense_max=10) == 0.0


def test_subgroup_and_live_lambda2_use_induced_subgraphs() -> None:
    rng = np.random.default_rng(8)
    x = rng.uniform(0.0, 1.5, (40, 2))
    groups = rng.integers(0, 3, 40).tolist()
    live = np.ones(40, dtype=bool)
    live[[4, 11]] = False
    m = evaluate(spec_for(40, groups), 3, x, x, np.zeros((40, 2)), np.zeros((40, 2)), live)
    alive = [i for i in range(40) if live[i]]
    assert abs(m.lambda2 - nx_lambda2(x, 0.6, alive)) <= 1e-9
    for k in range(3):
        ref = nx_lambda2(x, 0.6, [i for i in alive if groups[i] == k])
        assert abs(m.lambda2_groups[k] - ref) <= 1e-9
    assert m.lambda2_min_subgroup == min(m.lambda2_groups)


def test_margins_and_collisions_match_brute_force() -> None:
    rng = np.random.default_rng(21)
    n = 120
    x = rng.uniform(-1.5, 1.5, (n, 2))
    x[7] = x[8] + (0.01, 0.0)  # one guaranteed collision pair
    obstacles = ((0.5, 0.5), (-1.0, 0.2))
    x[9] = (0.55, 0.5)  # inside an obstacle
    live = np.ones(n, dtype=bool)
    live[7] = False  # dead robots stay bodies
    spec = spec_for(n, [i % 4 for i in range(n)], obstacles)
    m = evaluate(spec, 5, x, x, np.zeros((n, 2)), np.zeros((n, 2)), live)

    d_rr = [(math.dist(x[i], x[j]), i, j) for i in range(n) for j in range(i + 1, n)]
    d_ro = [(math.dist(x[i], o), i, k) for i in range(n) for k, o in enumerate(obstacles)]
    assert m.min_robot_distance == pytest.approx(min(d for d, _, _ in d_rr), abs=1e-14)
    assert m.robot_margin == pytest.approx(min(d for d, _, _ in d_rr) - 0.06, abs=1e-14)
    assert m.obstacle_margin == pytest.approx(min(d for d, _, _ in d_ro) - 0.23, abs=1e-14)
    assert m.min_obstacle_distance == pytest.approx(min(d for d, _, _ in d_ro) - 0.2, abs=1e-14)
    assert m.safety_margin == min(m.robot_margin, m.obstacle_margin)
    pairs = sorted((i, j) for d, i, j in d_rr if d < 0.03)
    hits = sorted((i, k) for d, i, k in d_ro if d < 0.2)
    assert (7, 8) in pairs and (9, 0) in hits
    assert list(m.collision_pairs) == pairs and sorted(m.obstacle_hits) == hits
    assert m.collisions == len(pairs) + len(hits)


def test_perturbation_and_task_distance_are_live_means() -> None:
    rng = np.random.default_rng(3)
    n = 25
    x, c, u, un = (rng.normal(size=(n, 2)) for _ in range(4))
    live = rng.random(n) > 0.3
    m = evaluate(spec_for(n, [0] * n), 0, x, c, u, un, live)
    idx = [i for i in range(n) if live[i]]
    assert m.perturbation == pytest.approx(sum(float(np.sum((u[i] - un[i]) ** 2)) for i in idx) / len(idx))
    assert m.task_distance == pytest.approx(sum(math.dist(x[i], c[i]) for i in idx) / len(idx))


def test_degenerate_cases() -> None:
    x = np.array([[0.0, 0.0], [5.0, 0.0]])
    m = evaluate(spec_for(2, [0, 1]), 0, x, x, np.zeros((2, 2)), np.zeros((2, 2)))
    assert math.isinf(m.obstacle_margin) and m.safety_margin == m.robot_margin
    assert math.isnan(m.lambda2_min_subgroup) and m.lambda2 == 0.0
    with pytest.raises(ValueError):
        evaluate(spec_for(2, [0, 1]), 0, x, x, np.zeros((3, 2)), np.zeros((2, 2)))


def test_metric_spec_from_scenario_uses_control_thresholds() -> None:
    s = load_scenario("paper48")
    spec = MetricSpec.from_scenario(s)
    assert (spec.robot_threshold_m, spec.obstacle_threshold_m, spec.range_m) == (0.06, 0.23, 0.6)
    assert len(spec.group) == 48 and len(spec.obstacles) == 4
    import dataclasses
    bare = dataclasses.replace(s, control={})
    assert MetricSpec.from_scenario(bare).robot_threshold_m == 0.06
    with pytest.raises(ScenarioError, match="r_obs_m"):
        MetricSpec.from_scenario(dataclasses.replace(s, control={"r_obs_m": "big"}))
