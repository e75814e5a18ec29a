"""AgentCore under different delivery patterns: batching must not change the result or stall a robot.

A shell may hand a robot several messages at once (``handle_many``), including the next round's messages of
a fast neighbour together with the last message of the current round. The core must then run both rounds
without a deadline (in lockstep no deadline ever fires). The reference is the same swarm fed one message at a
time in publication order; both must produce the same commands, bit for bit, and every robot must finish
without a single Tick.
"""

from __future__ import annotations

import random

import numpy as np
import pytest

from sim_server.radio import neighbors_of
from sim_server.scenario import group_of, load_scenario
from sim_server.world import Observation, World
from swarm_agents.core import agent as core
from swarm_agents.runtime.setup import control_config

from ._lockstep import Lose, run_step

N_ROBOTS = 12


def _obs(k: int, obs: Observation, r: int) -> list[core.Event]:
    return [core.ObsIn(k, obs.measured[r], obs.cov[r], obs.targets[r])]


def _step(cores: dict[int, core.AgentCore], k: int, obs: Observation, nbrs: list[list[int]], batched: bool,
          rng: random.Random) -> dict[int, np.ndarray]:
    """One control step on a perfect network; returns the robots' commands (no deadline may fire)."""
    first = {r: _obs(k, obs, r) for r in cores}
    cmds, now = run_step(cores, k, first, dict(enumerate(nbrs)), rng=rng if batched else None)
    assert now == 0, f"step {k}: a round deadline fired"
    return {r: c.u for r, c in cmds.items()}


def _run(steps: int, batched: bool, seed: int) -> list[dict[int, np.ndarray]]:
    """Run ``steps`` control steps of a 12-robot swarm on a perfect network; return each step's commands."""
    scenario = load_scenario("paper48").with_overrides(robots=N_ROBOTS, steps=steps)
    cfg = control_config(scenario)
    groups = [int(g) for g in group_of(scenario)]
    cores = {r: core.AgentCore(r, groups[r], N_ROBOTS, cfg, "dec-lct") for r in range(N_ROBOTS)}
    world = World(scenario, seed=3)
    rng = random.Random(seed)
    out: list[dict[int, np.ndarray]] = []
    for k in range(steps):
        commands = _step(cores, k, world.observe(), neighbors_of(world.radio_links(), N_ROBOTS), batched, rng)
        assert sorted(commands) == list(range(N_ROBOTS)), \
            f"step {k}: robots {sorted(set(cores) - set(commands))} stalled without a deadline"
        assert all(c.phase == "done" for c in cores.values())
        out.append(commands)
        world.advance(np.array([commands[r] for r in range(N_ROBOTS)]))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batched_delivery_gives_the_same_commands_without_deadlines(seed: int) -> None:
    reference = _run(3, batched=False, seed=0)
    batched = _run(3, batched=True, seed=seed)
    for k, (a, b) in enumerate(zip(reference, batched, strict=True)):
        for r in range(N_ROBOTS):
            assert np.array_equal(a[r], b[r]), f"step {k} robot {r}: {a[r]} != {b[r]}"


def _lossy_step(cores: dict[int, core.AgentCore], obs: Observation, nbrs: list[list[int]],
                lose: Lose | None) -> dict[int, core.SendCommand]:
    """Step 0 on a network that loses the messages ``lose(sender, receiver, publish)`` says."""
    first = {r: _obs(0, obs, r) for r in cores}
    return run_step(cores, 0, first, dict(enumerate(nbrs)), lose=lose)[0]


def test_a_lost_final_tree_message_does_not_hold_the_robot_for_the_whole_round_budget() -> None:
    """Robot j's last tree message (the one saying it is complete) never reaches robot i. j, with all its
    neighbours complete, goes on to C-ADMM and sends no more tree messages; i must notice (j's ADMM packet
    arrived) and go on too, not wait a round deadline per round until the budget of 60 is spent. Reference: the
    same swarm on a perfect network (tree rounds per robot) and the budget."""
    scenario = load_scenario("paper48").with_overrides(robots=N_ROBOTS, steps=1)
    cfg = control_config(scenario)
    groups = [int(g) for g in group_of(scenario)]
    world = World(scenario, seed=3)
    obs, nbrs = world.observe(), neighbors_of(world.radio_links(), N_ROBOTS)

    def swarm() -> dict[int, core.AgentCore]:
        return {r: core.AgentCore(r, groups[r], N_ROBOTS, cfg, "dec-lct") for r in range(N_ROBOTS)}

    perfect = _lossy_step(swarm(), obs, nbrs, None)
    i = max(range(N_ROBOTS), key=lambda r: len(nbrs[r]))
    j = nbrs[i][0]

    def lose(sender: int, receiver: int, pub: core.Publish) -> bool:
        return sender == j and receiver == i and isinstance(pub, core.PublishTree) and pub.body.complete

    # without the channel closing rounds (real time): i notices from j's ADMM packet, at most a deadline or two
    lossy = {r: c for r, c in _run_lossy(swarm(), obs, nbrs, lose, close_rounds=False).items()}
    assert cfg.tree_round_budget >= 20
    rounds_i = lossy[i].diag.tree_rounds
    assert rounds_i <= perfect[i].diag.tree_rounds + 2 < cfg.tree_round_budget
    assert lossy[i].diag.timeouts <= 2
    assert lossy[j].diag.tree_rounds == perfect[j].diag.tree_rounds
    # with the channel closing rounds (lockstep simulation): the lost message is known lost, no deadline fires
    closed = _run_lossy(swarm(), obs, nbrs, lose, close_rounds=True)
    assert closed[i].diag.timeouts == 0 and closed[i].diag.rounds_closed_by_shell >= 1
    assert closed[i].diag.tree_rounds <= perfect[i].diag.tree_rounds + 2


def _run_lossy(cores: dict[int, core.AgentCore], obs: Observation, nbrs: list[list[int]], lose: Lose,
               close_rounds: bool) -> dict[int, core.SendCommand]:
    first = {r: _obs(0, obs, r) for r in cores}
    if close_rounds:
        return run_step(cores, 0, first, dict(enumerate(nbrs)), lose=lose)[0]
    # the beacon round still closes by the shell (nothing is lost there); tree rounds only by the core
    return run_step(cores, 0, first, dict(enumerate(nbrs)), lose=lose, close_rounds="beacon")[0]
