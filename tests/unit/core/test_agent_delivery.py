"""AgentCore under different delivery patterns: batching must not change the result or stall a robot.

A shell may hand a robot several messages at once (``handle_many``), including the next round's messages of
a fast neighbour together with the last message of the current round. The core must then run both rounds
without a deadline (in lockstep no deadline ever fires). The reference is the same swarm fed one message at a
time in publication order; both must produce the same commands, bit for bit, and every robot must finish
without a single Tick.
"""

from __future__ import annotations

import random
from collections import deque

import numpy as np
import pytest

from sim_server.radio import neighbors_of
from sim_server.scenario import group_of, load_scenario
from sim_server.world import Observation, World
from swarm_agents.core import agent as core
from swarm_agents.runtime.setup import control_config

N_ROBOTS = 12


def _event(step: int, sender: int, pub: core.Publish) -> core.Event:
    body = pub.body
    if isinstance(body, core.BeaconOut):
        return core.BeaconIn(sender, step, body.x_hat, body.cov, body.u_nom, body.group, body.tree_edges)
    if pub.kind == "tree":
        return core.TreeIn(step, body)  # type: ignore[arg-type]
    return core.AdmmIn(step, body)  # type: ignore[arg-type]


def _step(cores: dict[int, core.AgentCore], k: int, obs: Observation, nbrs: list[list[int]], batched: bool,
          rng: random.Random) -> dict[int, np.ndarray]:
    """One control step on a perfect network; returns the robots' commands."""
    inbox: dict[int, deque[core.Event]] = {r: deque() for r in cores}
    commands: dict[int, np.ndarray] = {}
    alive = tuple(sorted(cores))

    def apply(rid: int, effects: list[core.Effect]) -> None:
        for eff in effects:
            if isinstance(eff, core.CommandOut):
                commands[rid] = eff.u
            elif isinstance(eff, core.Publish):
                for j in nbrs[rid]:
                    inbox[j].append(_event(k, rid, eff))

    for r, c in cores.items():
        apply(r, c.handle_many([core.ObsIn(k, obs.measured[r], obs.cov[r], obs.targets[r], alive),
                                core.LinksIn(k, tuple(nbrs[r]))], now_ns=0))
    while any(inbox.values()):
        if batched:  # a random robot gets everything queued for it, in one call
            r = rng.choice([q for q, box in inbox.items() if box])
            batch = list(inbox[r])
            inbox[r].clear()
            apply(r, cores[r].handle_many(batch, now_ns=0))
        else:  # one message at a time, oldest first, robots in turn
            for r in sorted(inbox):
                if inbox[r]:
                    apply(r, cores[r].handle(inbox[r].popleft(), now_ns=0))
    return commands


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
                lose: object) -> dict[int, core.CommandOut]:
    """Step 0 on a network that loses the messages ``lose(sender, receiver, publish)`` says; when nothing is in
    flight, the clock jumps to the earliest deadline and those robots get a Tick."""
    inbox: dict[int, deque[core.Event]] = {r: deque() for r in cores}
    wake: dict[int, int] = {}
    commands: dict[int, core.CommandOut] = {}
    now = 0
    alive = tuple(sorted(cores))

    def apply(rid: int, effects: list[core.Effect]) -> None:
        for eff in effects:
            if isinstance(eff, core.CommandOut):
                commands[rid] = eff
                wake.pop(rid, None)
            elif isinstance(eff, core.WakeAt):
                wake[rid] = eff.now_ns
            elif isinstance(eff, core.Publish):
                for j in nbrs[rid]:
                    if not (callable(lose) and lose(rid, j, eff)):
                        inbox[j].append(_event(0, rid, eff))

    for r, c in cores.items():
        apply(r, c.handle_many([core.ObsIn(0, obs.measured[r], obs.cov[r], obs.targets[r], alive),
                                core.LinksIn(0, tuple(nbrs[r]))], now_ns=now))
    while len(commands) < len(cores):
        if any(inbox.values()):
            for r in sorted(inbox):
                if inbox[r]:
                    apply(r, cores[r].handle(inbox[r].popleft(), now_ns=now))
            continue
        now = min(t for r, t in wake.items() if r not in commands)
        for r in sorted(r for r, t in wake.items() if t <= now and r not in commands):
            apply(r, cores[r].handle(core.Tick(now), now_ns=now))
    return commands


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
        return sender == j and receiver == i and pub.kind == "tree" and pub.body.complete  # type: ignore[union-attr]

    lossy = _lossy_step(swarm(), obs, nbrs, lose)
    assert cfg.tree_round_budget >= 20
    rounds_i = lossy[i].diag["tree_rounds"]
    assert rounds_i <= perfect[i].diag["tree_rounds"] + 2 < cfg.tree_round_budget
    assert lossy[i].diag["timeouts"] <= 2
    assert lossy[j].diag["tree_rounds"] == perfect[j].diag["tree_rounds"]
