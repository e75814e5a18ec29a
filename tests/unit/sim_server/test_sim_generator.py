"""The generated scenario (deploy/scenarios/grid.toml, sim_server/generator.py) at N = 48, 200, 1000: the initial
configuration is feasible at rest under the scenario's noise, by the project's row builders on the TRUE initial
positions and by an independent computation from scipy.stats.norm quantiles, and connected (networkx) globally and
per subgroup through edges whose connectivity rows hold with the margin.

docs/algorithms.md, "Scenarios for N robots".
"""

from __future__ import annotations

import dataclasses
import math
import pickle
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.stats import norm

import sim_server.scenario as scenario_lib
from sim_server.generator import CONTROL_DEFAULTS, spacing_window
from sim_server.scenario import Scenario, ScenarioError, group_of, initial_positions, load_scenario
from swarm_agents.cli import main
from swarm_agents.core import problem
from swarm_agents.core.config import ControlConfig, MethodSpec
from swarm_agents.runtime.setup import control_config

SIZES = (48, 200, 1000)


@dataclass(frozen=True)
class Generated:
    sc: Scenario
    x: np.ndarray
    """True initial positions (N, 2)."""
    pairs: np.ndarray
    """Every pair (i, j), i < j, within R_c (a k-d tree query), (P, 2)."""
    d: np.ndarray
    """Their distances (P,)."""


@pytest.fixture(scope="module", params=SIZES)
def generated(request: pytest.FixtureRequest) -> Generated:
    sc = load_scenario("grid").with_overrides(robots=request.param)
    x = initial_positions(sc)
    pairs = np.array(sorted(cKDTree(x).query_pairs(sc.radio.range_m)), dtype=np.int64)
    return Generated(sc, x, pairs, np.hypot(*(x[pairs[:, 0]] - x[pairs[:, 1]]).T))


def _std_along(cov: np.ndarray, n: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ki,ij,kj->k", n, cov, n))


def test_every_pair_is_safe_at_rest_with_the_margin(generated: Generated) -> None:
    sc, x, pairs, d = generated.sc, generated.x, generated.pairs, generated.d
    cfg = control_config(sc)
    spec = MethodSpec.for_method("dec-lct", cfg)
    R = sc.noise.sensor_matrix
    S = np.tile(R, (len(pairs), 1, 1))
    # the project's S-LIN rows at the true positions, every pair within R_c (a graph edge at t = 0): u = 0 passes
    _, _, b = problem.safety_rows(cfg, spec, x[pairs[:, 0]], x[pairs[:, 1]], S, S)
    assert float(b.min()) > 0.0
    # independently: d >= R_s + z(sigma_s) s_n + k s, s_n the pair's std along its line, s the largest
    n = (x[pairs[:, 0]] - x[pairs[:, 1]]) / d[:, None]
    s_n = _std_along(2.0 * R, n)
    k, s = 1.0, math.sqrt(float(np.linalg.eigvalsh(2.0 * R)[-1]))
    need = 0.06 + norm.ppf(0.9) * s_n + k * s
    assert bool(np.all(d >= need - 1e-12)), float((d - need).min())
    # no closer pair exists anywhere (the k-d tree above found every pair within R_c; the nearest is the pitch)
    assert math.isclose(float(d.min()), sc.init.spacing_m, rel_tol=1e-12)


def test_obstacles_are_clear_at_rest(generated: Generated) -> None:
    sc, x = generated.sc, generated.x
    obs = sc.world.obstacle_array
    assert len(obs) > 0
    cfg = control_config(sc)
    spec = MethodSpec.for_method("dec-lct", cfg)
    cov = np.tile(sc.noise.sensor_matrix, (len(x), 1, 1))
    _, _, b = problem.obstacle_rows(cfg, spec, x, cov, list(range(len(x))))
    assert float(b.min(initial=math.inf)) > 0.0  # the rows of the obstacles within 1 m (there may be none)
    s_one = math.sqrt(float(np.linalg.eigvalsh(sc.noise.sensor_matrix)[-1]))
    d = np.hypot(x[:, None, 0] - obs[None, :, 0], x[:, None, 1] - obs[None, :, 1])
    assert float(d.min()) >= 0.23 + (norm.ppf(0.9) + 1.0) * s_one - 1e-12


def test_nearest_neighbour_edges_hold_connectivity_and_connect_every_subgroup(generated: Generated) -> None:
    sc, x, pairs, d = generated.sc, generated.x, generated.pairs, generated.d
    pitch = sc.init.spacing_m
    near = pairs[d <= pitch * (1 + 1e-9)]
    cfg = control_config(sc)
    spec = MethodSpec.for_method("dec-lct", cfg)
    R = sc.noise.sensor_matrix
    S = np.tile(R, (len(near), 1, 1))
    xi, xj = x[near[:, 0]], x[near[:, 1]]
    s = math.sqrt(float(np.linalg.eigvalsh(2.0 * R)[-1]))
    n = (xi - xj) / np.hypot(*(xi - xj).T)[:, None]
    # the project's C-BOX rows hold at u = 0, also with the pair measured k s = 1 std farther apart
    for shift in (0.0, s):
        _, _, b = problem.conn_rows(cfg, spec, xi + shift * n, xj, S, S)
        assert float(b.min()) > 0.0, shift
    # independently: the four box vertices, from norm quantiles, lie within R_c at distance pitch + k s
    eps = 1.0 - 0.9
    s_n, s_t = _std_along(2.0 * R, n), _std_along(2.0 * R, np.column_stack([-n[:, 1], n[:, 0]]))
    far = pitch + s + norm.ppf(1 - 0.475 * eps) * s_n
    near_side = pitch + s - norm.ppf(1 - 0.05 * eps) * s_n
    beta = norm.ppf(1 - 0.475 * eps / 2) * s_t
    assert bool(np.all(np.maximum(far, np.abs(near_side)) ** 2 + beta ** 2 <= 0.6 ** 2))
    # these edges alone connect the swarm and every subgroup (so a tree of held edges exists)
    g = nx.Graph()
    g.add_nodes_from(range(len(x)))
    g.add_edges_from(map(tuple, near.tolist()))
    assert nx.is_connected(g)
    groups = group_of(sc)
    for m in range(len(sc.groups)):
        assert nx.is_connected(g.subgraph(np.flatnonzero(groups == m).tolist())), sc.groups[m].name
    scenario_lib.check_initial_connectivity(sc)


def test_subgroups_and_tasks_scale_with_n(generated: Generated) -> None:
    sc, x = generated.sc, generated.x
    sizes = [g.size for g in sc.groups]
    assert sum(sizes) == sc.n_robots and min(sizes) >= 8 and max(sizes) <= 20
    assert 10 <= sc.n_robots / len(sc.groups) <= 14
    assert {g.task for g in sc.groups} == ({"rendezvous"} if len(sc.groups) == 1 else {"rendezvous", "circle"})
    g, idx = group_of(sc), scenario_lib.within_group_index(sc)
    c = np.asarray(sc.init.center)
    for m, spec in enumerate(sc.groups):
        members = x[g == m]
        assert sorted(idx[g == m].tolist()) == list(range(spec.size))
        # the task centre is the tile's centre pushed out by `spread`: the subgroups move apart
        mean = members.mean(axis=0) - c
        assert float(np.dot(np.asarray(spec.center) - c - mean, mean)) >= -1e-9
    assert sc.generator is not None
    half = np.asarray(sc.generator.arena_m) / 2.0
    for pts in (x, scenario_lib.targets(sc, 0), sc.world.obstacle_array):
        assert bool(np.all(np.abs(pts - c) <= half))


def test_the_generated_48_is_paper48s_shape() -> None:
    sc = load_scenario("grid")
    assert (sc.n_robots, sc.init.cols, sc.init.rows, [g.size for g in sc.groups]) == (48, 8, 6, [12] * 4)
    assert sc.with_overrides(robots=48) == sc.with_overrides(robots=48)
    assert pickle.loads(pickle.dumps(sc)) == sc
    assert sc.with_overrides(steps=3).init == sc.init
    wider = sc.with_overrides(range_m=0.8)  # a longer range widens the window: the pitch follows it
    assert wider.init.spacing_m > sc.init.spacing_m


def test_control_defaults_are_control_configs() -> None:
    defaults = ControlConfig()
    for key, value in CONTROL_DEFAULTS.items():
        assert getattr(defaults, key) == value, key


def test_the_window_is_the_row_formulas() -> None:
    sc = load_scenario("grid")
    w = spacing_window(sc.noise, sc.radio, sc.control, sc.world.dt_s, 1.0)
    s = math.sqrt(0.008)
    assert math.isclose(w.safe_m, 0.06 + norm.ppf(0.9) * s, rel_tol=1e-12)
    hold = math.sqrt(0.36 - (norm.ppf(1 - 0.0475 / 2) * s) ** 2) - norm.ppf(1 - 0.0475) * s
    assert math.isclose(w.hold_m, hold, rel_tol=1e-12)
    assert math.isclose(sc.init.spacing_m, (w.safe_m + w.hold_m) / 2, rel_tol=1e-12)


def test_too_many_robots_for_the_arena_is_one_line() -> None:
    with pytest.raises(ScenarioError) as err:
        load_scenario("grid").with_overrides(robots=5000)
    msg = str(err.value)
    assert "\n" not in msg and "generate.arena_m" in msg and "5000 robots do not fit" in msg


def test_noise_with_no_feasible_spacing_is_one_line() -> None:
    with pytest.raises(ScenarioError, match=r"noise.sensor_cov: no grid spacing is feasible") as err:
        load_scenario("grid").with_overrides(cov_scale=4.0)
    assert "\n" not in str(err.value)


def test_the_cli_refuses_an_infeasible_request_with_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--scenario", "grid", "--robots", "5000", "--steps", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "do not fit" in err[0]


def test_a_file_may_not_lay_out_what_it_generates(tmp_path: Path) -> None:
    source = load_scenario("grid").source_path
    assert source is not None
    bad = tmp_path / "bad.toml"
    text = source.read_text()
    bad.write_text(text.replace("obstacle_radius_m = 0.2\n", "obstacle_radius_m = 0.2\nobstacles = [[5, 5]]\n"))
    with pytest.raises(ScenarioError, match=r"world.obstacles: unknown key"):
        load_scenario(bad)
    assert dataclasses.is_dataclass(load_scenario("grid").generator)


@pytest.mark.parametrize("robots", [24, 200, 1000])
def test_tiles_are_the_cell_intervals_and_ranks_go_round_the_tile(robots: int) -> None:
    sc = load_scenario("grid").with_overrides(robots=robots)
    cols, rows, (tx, ty) = sc.init.cols, sc.init.rows, sc.init.tiles
    col_start = [math.ceil(t * cols / tx) for t in range(tx + 1)]
    row_start = [math.ceil(t * rows / ty) for t in range(ty + 1)]
    ref = []
    for rid in range(robots):
        c, r = rid % cols, rid // cols
        tc = next(t for t in range(tx) if col_start[t] <= c < col_start[t + 1])
        tr = next(t for t in range(ty) if row_start[t] <= r < row_start[t + 1])
        ref.append(tr * tx + tc)
    assert group_of(sc).tolist() == ref
    idx = scenario_lib.within_group_index(sc)
    for m in range(tx * ty):
        members = [i for i in range(robots) if ref[i] == m]
        c0, c1 = col_start[m % tx], col_start[m % tx + 1] - 1
        r0, r1 = row_start[m // tx], row_start[m // tx + 1] - 1
        angle = {i: math.atan2(i // cols - (r0 + r1) / 2, i % cols - (c0 + c1) / 2) % (2 * math.pi)
                 for i in members}
        assert [i for i in sorted(members, key=lambda i: (angle[i], i))] == sorted(members, key=lambda i: idx[i])
