"""Line of sight in the sim (scenario ``radio.los``): the radio's links, the world, the metrics' lambda2 and the
initial-graph check, each against brute force over every pair with an exact rational segment-to-disc distance
(fractions.Fraction on the float inputs, written here from the definition: blocked iff the distance from the
centre to the segment is strictly below the radius). The sim's own segment test is checked pair by pair against
independent references in tests/unit/core/test_graph.py.
"""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from sim_server.metrics import MetricSpec, adjacency, evaluate, lambda2_of
from sim_server.radio import links
from sim_server.scenario import (
    SCENARIO_DIR,
    ScenarioError,
    check_initial_connectivity,
    group_of,
    initial_positions,
    load_scenario,
)
from sim_server.world import World

WALL16 = SCENARIO_DIR / "wall16.toml"


def exact_blocked(a: np.ndarray, b: np.ndarray, centres: np.ndarray, radius: float) -> bool:
    ax, ay, bx, by = (Fraction(float(v)) for v in (*a, *b))
    r2 = Fraction(float(radius)) ** 2
    for c in centres:
        cx, cy = Fraction(float(c[0])), Fraction(float(c[1]))
        dx, dy = bx - ax, by - ay
        len2 = dx * dx + dy * dy
        t = Fraction(0) if len2 == 0 else min(Fraction(1), max(Fraction(0), ((cx - ax) * dx + (cy - ay) * dy) / len2))
        ex, ey = ax + t * dx - cx, ay + t * dy - cy
        if ex * ex + ey * ey < r2:
            return True
    return False


def brute_links(x: np.ndarray, r: float, centres: np.ndarray, radius: float) -> list[tuple[int, int]]:
    n = len(x)
    return [(i, j) for i in range(n) for j in range(i + 1, n)
            if 0.0 < math.hypot(x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]) <= r
            and not exact_blocked(x[i], x[j], centres, radius)]


@pytest.mark.parametrize("seed", range(4))
def test_links_with_line_of_sight_equal_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.5, 1.5, (120, 2))
    centres = rng.uniform(-1.2, 1.2, (6, 2))
    radius = 0.15
    got = links(x, 0.6, obstacles=centres, obstacle_radius_m=radius)
    assert got == brute_links(x, 0.6, centres, radius)
    assert len(got) < len(links(x, 0.6))  # obstacles did block some links
    assert links(x, 0.6, obstacles=None, obstacle_radius_m=radius) == links(x, 0.6)


def test_the_world_drops_links_blocked_by_obstacles_only_with_radio_los() -> None:
    sc = load_scenario("wall16")
    assert sc.radio.los
    world = World(sc, 0)
    x, c, r = world.positions, sc.world.obstacle_array, sc.world.obstacle_radius_m
    assert world.radio_links() == brute_links(x, sc.radio.range_m, c, r)
    # the two diagonals across the post at the origin are in range but blocked
    in_range = {(i, j) for i, j in brute_links(x, sc.radio.range_m, np.zeros((0, 2)), r)}
    assert in_range - set(world.radio_links()) == {(3, 12), (4, 11)}
    off = World(dataclasses.replace(sc, radio=dataclasses.replace(sc.radio, los=False)), 0)
    assert set(off.radio_links()) == in_range


def test_lambda2_with_line_of_sight_is_that_of_the_unblocked_graph() -> None:
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 1.6, (40, 2))
    centres = np.array([[0.8, 0.8], [0.4, 1.2]])
    radius = 0.12
    g = nx.Graph()
    g.add_nodes_from(range(40))
    g.add_edges_from(brute_links(x, 0.6, centres, radius))
    want = float(np.linalg.eigvalsh(nx.laplacian_matrix(g, nodelist=range(40)).toarray().astype(float))[1])
    got = lambda2_of(adjacency(x, 0.6, centres, radius))
    assert abs(got - want) <= 1e-9
    assert abs(lambda2_of(adjacency(x, 0.6)) - got) > 1e-6  # the obstacles matter here
    spec = MetricSpec(robot_threshold_m=0.06, obstacle_threshold_m=0.15, range_m=0.6, robot_diameter_m=0.03,
                      obstacle_radius_m=radius, obstacles=tuple(map(tuple, centres)), group=(0,) * 40, los=True)
    m = evaluate(spec, 0, x, x, np.zeros((40, 2)), np.zeros((40, 2)))
    assert abs(m.lambda2 - want) <= 1e-9
    assert MetricSpec.from_scenario(load_scenario("wall16")).los
    assert not MetricSpec.from_scenario(load_scenario("paper48")).los


def test_wall16_starts_connected_in_sight_globally_and_in_each_subgroup() -> None:
    sc = load_scenario("wall16")
    x, g = initial_positions(sc), group_of(sc)
    graph = nx.Graph()
    graph.add_nodes_from(range(len(x)))
    graph.add_edges_from(brute_links(x, sc.radio.range_m, sc.world.obstacle_array, sc.world.obstacle_radius_m))
    assert nx.is_connected(graph)
    for m in range(len(sc.groups)):
        assert nx.is_connected(graph.subgraph(np.flatnonzero(g == m).tolist()))
    check_initial_connectivity(sc)
    # the initial grid keeps clear of the posts by the robots' own margin r_obs_m
    c = sc.world.obstacle_array
    assert min(math.dist(p, q) for p in x for q in c) > float(sc.control["r_obs_m"])


def _wall16_variant(tmp_path: Path, old: str, new: str) -> Path:
    text = WALL16.read_text(encoding="utf-8")
    assert old in text, old
    p = tmp_path / "wall.toml"
    p.write_text(text.replace(old, new, 1), encoding="utf-8")
    return p


def test_an_initial_graph_cut_by_obstacles_is_a_one_line_error_that_says_what_to_do(tmp_path: Path) -> None:
    """Posts on the two rows' crossing lines cut every link between the halves: with line of sight the initial
    graph is disconnected (brute force agrees), without it the same layout is fine."""
    old = "obstacles = [[0.0, -1.5],"
    path = _wall16_variant(tmp_path, old, "obstacles = [[0.0, -0.2], [0.0, 0.2], [0.0, -1.5],")
    sc = load_scenario(path)
    x = initial_positions(sc)
    graph = nx.Graph()
    graph.add_nodes_from(range(len(x)))
    graph.add_edges_from(brute_links(x, sc.radio.range_m, sc.world.obstacle_array, sc.world.obstacle_radius_m))
    assert nx.number_connected_components(graph) == 2
    with pytest.raises(ScenarioError) as err:
        check_initial_connectivity(sc)
    msg = str(err.value)
    assert msg.startswith(f"{path}: radio.los: the initial graph is not connected: 2 components") and "\n" not in msg
    assert "line of sight" in msg and "move world.obstacles" in msg and "radio.los = false" in msg
    check_initial_connectivity(load_scenario(_wall16_variant(tmp_path, "\nlos = true ", "\nlos = false ")))


@pytest.mark.parametrize("value", ['"yes"', "1", "[true]"])
def test_radio_los_must_be_a_boolean(tmp_path: Path, value: str) -> None:
    path = _wall16_variant(tmp_path, "\nlos = true ", f"\nlos = {value} ")
    with pytest.raises(ScenarioError, match=r"radio\.los: must be true or false") as err:
        load_scenario(path)
    assert "\n" not in str(err.value)
