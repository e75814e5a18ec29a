"""The step budget (docs/algorithms.md, "The certified answer"): with ``step_round_budget = R`` no robot uses more
than R message rounds in a step, every robot still sends a command, and the commands of certified robots
satisfy every row of the central problem built from the same estimates that both of its robots hold (a safety
row once both heard each other's beacon, a connectivity row once both enforce the edge).

The reference rows are rebuilt here from the observations (raw estimator: the estimate is the measurement),
the radio links and the tree edges each robot enforced, with :func:`problem.build_rows` (the central planner's
row builder), not read from the cores.
"""

from __future__ import annotations

import dataclasses

import pytest

from sim_server.radio import neighbors_of
from sim_server.scenario import group_of, load_scenario
from sim_server.world import World
from swarm_agents.core import agent as core
from swarm_agents.runtime.setup import control_config

from ._lockstep import CountingCore, assert_certified_rows_hold, rounds_used, run_step

N_ROBOTS = 12


def _step0(budget: int, seed: int) -> tuple[dict[int, core.SendCommand], dict[int, core.AgentCore], World]:
    scenario = load_scenario("paper48").with_overrides(robots=N_ROBOTS, steps=1)
    cfg = dataclasses.replace(control_config(scenario), step_round_budget=budget)
    groups = [int(g) for g in group_of(scenario)]
    cores: dict[int, core.AgentCore] = {r: CountingCore(r, groups[r], N_ROBOTS, cfg, "dec-lct")
                                        for r in range(N_ROBOTS)}
    world = World(scenario, seed=seed)
    obs = world.observe()
    first = {r: [core.ObsIn(0, obs.measured[r], obs.cov[r], obs.targets[r])] for r in cores}
    cmds, now = run_step(cores, 0, first, dict(enumerate(neighbors_of(world.radio_links(), N_ROBOTS))))
    assert now == 0  # the budget is counted in rounds: no deadline fires in lockstep
    return cmds, cores, world


@pytest.mark.parametrize("budget", [3, 4, 6, 8, 12])
def test_no_robot_uses_more_rounds_than_the_budget(budget: int) -> None:
    cmds, cores, _ = _step0(budget, seed=3)
    assert sorted(cmds) == list(range(N_ROBOTS))
    used = rounds_used(cores)
    assert max(used) <= budget
    assert used == [int(cmds[r].diag.step_rounds) for r in cores]  # what summary.json counts
    _, free, _ = _step0(0, seed=3)
    natural = max(rounds_used(free))
    cut = sum(c.diag.deadline_answer for c in cmds.values())
    assert (cut > 0) == (budget < natural)


@pytest.mark.parametrize("budget", [3, 4, 8, 12, 0])
@pytest.mark.parametrize("seed", [3, 4])
def test_certified_commands_satisfy_the_rows_both_robots_hold(budget: int, seed: int) -> None:
    cmds, cores, world = _step0(budget, seed)
    scenario = load_scenario("paper48").with_overrides(robots=N_ROBOTS, steps=1)
    again = World(scenario, seed=seed).observe()
    assert_certified_rows_hold(cmds, cores, again.measured, again.cov, world.radio_links(), control_config(scenario),
                               f"budget {budget} seed {seed}")
