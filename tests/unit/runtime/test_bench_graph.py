"""``swarm bench graph``: its counts against brute force over every pair of the same step-0 world.

Reference: the double loop over pairs for the measured range (the core's formula) and the true range
(``math.hypot``), and the exact rational segment-to-disc distance for line of sight (tests/_shared/geometry.py).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from _shared.geometry import blocked_exact

from sim_server.scenario import load_scenario
from sim_server.world import World
from swarm_agents.cli import main
from swarm_agents.runtime.bench_graph import graph_counts


@pytest.mark.parametrize(("scenario", "seed"), [("paper48", 0), ("paper48", 2), ("wall16", 0), ("wall16", 1)])
def test_counts_equal_brute_force(scenario: str, seed: int) -> None:
    sc = load_scenario(scenario)
    world = World(sc, seed)
    x, truth = world.observe().measured, world.positions
    posts = sc.world.obstacle_array if sc.radio.los else np.zeros((0, 2))
    rad = sc.world.obstacle_radius_m
    measured, both, heard = set(), set(), set()
    for i, j in itertools.combinations(range(sc.n_robots), 2):
        d = x[i] - x[j]
        true_d = math.hypot(*(truth[i] - truth[j]))
        if 0 < true_d <= sc.radio.range_m and not blocked_exact(truth[i], truth[j], posts, rad):
            heard.add((i, j))
        if math.sqrt(d[0] * d[0] + d[1] * d[1]) <= sc.radio.range_m:
            measured.add((i, j))
    both = measured & heard
    got = graph_counts(scenario, seed)
    assert got["robots"] == sc.n_robots and got["radio_links"] == len(heard)
    assert got["measured"] == len(measured) and got["measured_and_heard"] == len(both)
    assert got["measured_los_blocked"] == sum(blocked_exact(x[i], x[j], posts, rad) for i, j in measured)
    assert got["measured_and_heard_los_blocked"] == sum(blocked_exact(x[i], x[j], posts, rad) for i, j in both)
    assert len(measured) != len(both)  # the readings differ here


def test_bad_input_is_one_line_and_exit_code_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "graph", "--scenario", "no-such-scenario"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarm bench: error: no-such-scenario: scenario:") and err.count("\n") == 1
    assert main(["bench", "graph", "--seeds", "0"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert main(["bench", "graph", "--scenario", "wall16", "--seeds", "2"]) == 0
    out = capsys.readouterr().out
    assert "wall16, step 0 (line of sight on)" in out and out.count("\n| ") == 3
