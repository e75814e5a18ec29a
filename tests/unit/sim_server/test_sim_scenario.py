"""Scenario loading, validation, overrides, the sector assignment and task targets.

docs/algorithms.md, "The experiment".
"""

from __future__ import annotations

import dataclasses
import math
import pickle
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from sim_server.scenario import (
    SCENARIO_DIR,
    ScenarioError,
    check_initial_connectivity,
    group_of,
    initial_positions,
    load_scenario,
    targets,
    within_group_index,
)

PAPER48 = SCENARIO_DIR / "paper48.toml"


def reference_assignment(cols: int, rows: int, sizes: list[int]) -> tuple[list[int], list[int]]:
    """Independent reading of 9a on integer half-spacing coordinates: sort (theta', row-major id) tuples."""
    keyed = []
    for r in range(rows):
        for c in range(cols):
            rid = r * cols + c
            if rid >= sum(sizes):
                continue
            big_x, big_y = 2 * c - (cols - 1), 2 * r - (rows - 1)
            theta = (math.atan2(big_y, big_x) + math.pi / 4 + 1e-9) % (2 * math.pi)
            keyed.append((theta, rid))
    ordered = [rid for _, rid in sorted(keyed)]
    group, rank = [0] * len(ordered), [0] * len(ordered)
    start = 0
    for m, size in enumerate(sizes):
        for k, rid in enumerate(ordered[start:start + size]):
            group[rid], rank[rid] = m, k
        start += size
    return group, rank


def nx_graph(x: np.ndarray, range_m: float) -> nx.Graph:
    g = nx.Graph()
    g.add_nodes_from(range(len(x)))
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            if 0 < math.hypot(*(x[i] - x[j])) <= range_m:
                g.add_edge(i, j)
    return g


def test_paper48_loads_with_four_groups_of_twelve() -> None:
    s = load_scenario("paper48")
    assert s.n_robots == 48
    assert [g.name for g in s.groups] == ["magenta", "blue", "red", "green"]
    assert [g.size for g in s.groups] == [12] * 4
    assert s.source_path == PAPER48
    assert s.control["r_safe_m"] == 0.06
    x = initial_positions(s)
    assert x.shape == (48, 2)
    assert np.allclose(x.mean(axis=0), 0.0)
    assert np.isclose(x[:, 0].max() - x[:, 0].min(), 1.4) and np.isclose(x[:, 1].max() - x[:, 1].min(), 1.0)


@pytest.mark.parametrize("name", ["paper48", "small8"])
def test_sector_assignment_matches_an_independent_reading(name: str) -> None:
    s = load_scenario(name)
    group, rank = reference_assignment(s.init.cols, s.init.rows, [g.size for g in s.groups])
    assert group_of(s).tolist() == group
    assert within_group_index(s).tolist() == rank


@pytest.mark.parametrize("robots", [5, 13, 30, 100])
def test_sector_assignment_of_overridden_sizes_matches_the_reference(robots: int) -> None:
    s = load_scenario("paper48").with_overrides(robots=robots)
    group, rank = reference_assignment(s.init.cols, s.init.rows, [g.size for g in s.groups])
    assert group_of(s).tolist() == group
    assert within_group_index(s).tolist() == rank


def test_every_paper48_group_faces_its_task() -> None:
    s = load_scenario("paper48")
    x, g = initial_positions(s), group_of(s)
    for m, spec in enumerate(s.groups):
        assert float(np.dot(x[g == m].mean(axis=0), spec.center)) > 0.0, spec.name


@pytest.mark.parametrize("name", ["paper48", "small8"])
def test_initial_graph_and_every_subgroup_are_connected(name: str) -> None:
    s = load_scenario(name)
    x, g = initial_positions(s), group_of(s)
    graph = nx_graph(x, s.radio.range_m)
    assert nx.is_connected(graph)
    for m in range(len(s.groups)):
        assert nx.is_connected(graph.subgraph(np.flatnonzero(g == m).tolist()))
    check_initial_connectivity(s)


def test_disconnected_initial_graph_is_reported() -> None:
    s = load_scenario("paper48").with_overrides(range_m=0.15)
    assert not nx.is_connected(nx_graph(initial_positions(s), 0.15))
    with pytest.raises(ScenarioError, match="the initial graph is not connected"):
        check_initial_connectivity(s)


def test_small8_shape() -> None:
    s, p = load_scenario("small8"), load_scenario("paper48")
    assert s.n_robots == 8 and [g.size for g in s.groups] == [4, 4]
    assert (s.init.cols, s.init.rows, s.init.spacing_m) == (4, 2, 0.2)
    assert len(s.world.obstacles) == 1 and s.world.steps == 60
    assert set(s.control) == set(p.control)


def test_unknown_name_lists_the_available_scenarios() -> None:
    with pytest.raises(ScenarioError, match="paper48") as err:
        load_scenario("no-such-scenario")
    assert "\n" not in str(err.value)


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = PAPER48.read_text(encoding="utf-8")
    assert old in text, old
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new, 1), encoding="utf-8")
    return p


@pytest.mark.parametrize(("old", "new", "field"), [
    ("radius_m = 0.4", "radius_m = -0.4", "radius_m"),
    ("range_m = 0.6", "range_m = -0.6", "radio.range_m"),
    ("sensor_cov = [[0.003, 0.0], [0.0, 0.004]]", "sensor_cov = [[0.003, 0.001], [0.0, 0.004]]",
     "noise.sensor_cov"),
    ("sensor_cov = [[0.003, 0.0], [0.0, 0.004]]", "sensor_cov = [[0.003, 0.0], [0.0, -0.004]]",
     "noise.sensor_cov"),
    ("sensor_cov = [[0.003, 0.0], [0.0, 0.004]]", "sensor_cov = [0.003, 0.004]", "noise.sensor_cov"),
    ("cov_scale = 1.0", "cov_scale = 0.0", "noise.cov_scale"),
    ("link_loss = 0.0", "link_loss = 1.0", "radio.link_loss"),
    ("size = 12", "size = 11", "groups.size"),
    ("size = 12", "size = 13", "groups.size"),
    ("dt_s = 0.033", "dt_s = 0.033\nfoo = 1", "world.foo"),
    ("dt_s = 0.033", "dt_s = -0.033", "world.dt_s"),
    ("steps = 250", "steps = 0", "world.steps"),
    ("steps = 250", "steps = 2.5", "world.steps"),
    ('task = "rendezvous"', 'task = "wander"', "task"),
    ('layout = "grid"', 'layout = "hex"', "init.layout"),
    ("robot_diameter_m = 0.03 ", "# ", "world.robot_diameter_m"),
    ('name = "paper48"', 'name = "paper48"\nname2 = 3', "name2"),
    ("center = [1.5, 0.0]", "center = [1.5]", "groups[0].center"),
])
def test_malformed_file_names_the_field(tmp_path: Path, old: str, new: str, field: str) -> None:
    path = _variant(tmp_path, old, new)
    with pytest.raises(ScenarioError) as err:
        load_scenario(str(path))
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and field in msg and "\n" not in msg, msg


def test_bad_toml_is_a_scenario_error(tmp_path: Path) -> None:
    path = _variant(tmp_path, "dt_s = 0.033", "dt_s = = 0.033")
    with pytest.raises(ScenarioError, match="toml"):
        load_scenario(path)


def test_overrides_split_robots_evenly_and_stay_valid() -> None:
    s = load_scenario("paper48")
    assert s.with_overrides(robots=48) == s
    o = s.with_overrides(robots=30, steps=7, range_m=0.7, cov_scale=0.003)
    assert [g.size for g in o.groups] == [8, 8, 7, 7]
    assert (o.init.cols, o.init.rows, o.init.spacing_m) == (7, 5, 0.2)
    assert (o.world.steps, o.radio.range_m, o.noise.cov_scale) == (7, 0.7, 0.003)
    assert initial_positions(o).shape == (30, 2)
    check_initial_connectivity(o)
    for bad in ({"steps": 0}, {"range_m": -1.0}, {"cov_scale": -2.0}, {"robots": 3}):
        with pytest.raises(ScenarioError):
            s.with_overrides(**bad)


def test_scenario_is_immutable_and_picklable() -> None:
    s = load_scenario("small8")
    with pytest.raises(TypeError):
        s.control["gain"] = 2.0  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.name = "x"  # type: ignore[misc]
    assert pickle.loads(pickle.dumps(s)) == s


def test_circle_targets_start_on_the_x_axis_and_stay_on_the_circle() -> None:
    s = load_scenario("paper48")
    g, idx = group_of(s), within_group_index(s)
    for step in (0, 1, 37, 250, 1200):
        c = targets(s, step)
        for m, spec in enumerate(s.groups):
            sel = g == m
            if spec.task == "rendezvous":
                assert np.array_equal(c[sel], np.tile(spec.center, (int(sel.sum()), 1)))
                continue
            assert spec.radius_m is not None and spec.period_steps_per_robot is not None
            assert np.allclose(np.hypot(*(c[sel] - spec.center).T), spec.radius_m, atol=1e-12)
            first = np.flatnonzero(sel & (idx == 0))[0]
            phi = 2 * math.pi * step / (spec.period_steps_per_robot * spec.size)
            want = (spec.center[0] + spec.radius_m * math.cos(phi),
                    spec.center[1] + spec.radius_m * math.sin(phi))
            assert np.allclose(c[first], want, atol=1e-12)
    c0 = targets(s, 0)
    for m, spec in enumerate(s.groups):
        if spec.task == "circle":
            first = np.flatnonzero((g == m) & (idx == 0))[0]
            assert spec.radius_m is not None
            assert np.allclose(c0[first], (spec.center[0] + spec.radius_m, spec.center[1]), atol=1e-15)
