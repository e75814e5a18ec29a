"""A tree partner that is not heard this step (its beacon did not come: out of range, or lost) costs no round
deadline: the shell closes each round for a sender the radio does not link (the channel knows the radio; the
lockstep shell here does as the channel does), the partner goes to the half split after tau_max silent
iterations, and the rows hold wherever both robots are certified.

Before, the channel closed a round only for a dropped message or a sender that had left the phase, so every
round waited for such a partner until the round deadline: free on the in-memory virtual clock, a stall of many
round deadlines over Zenoh (and, with the tree inside the C-ADMM rounds, a lockstep run over Zenoh that differed
from the in-memory one). References: the central rows rebuilt from the same estimates
(``assert_certified_rows_hold``) and the lockstep shell's clock (a deadline moves it)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim_server.radio import neighbors_of
from sim_server.scenario import group_of, load_scenario
from sim_server.world import World
from swarm_agents.core import agent as core
from swarm_agents.runtime.setup import control_config

from ._lockstep import assert_certified_rows_hold, run_step


@pytest.mark.parametrize("overlap", [False, True])
def test_an_unheard_tree_partner_costs_no_round_deadline(overlap: bool) -> None:
    scenario = load_scenario("paper48").with_overrides(robots=16, steps=2)
    cfg = dataclasses.replace(control_config(scenario), tree_overlap=overlap)
    groups = [int(g) for g in group_of(scenario)]
    n = len(groups)
    cores = {r: core.AgentCore(r, groups[r], n, cfg, "dec-lct") for r in range(n)}
    world = World(scenario, seed=2)

    def step(k: int, cut: int | None) -> tuple[dict[int, core.SendCommand], int, object, list]:
        obs = world.observe()
        links = [e for e in world.radio_links() if cut not in e]
        first = {r: [core.ObsIn(k, obs.measured[r], obs.cov[r], obs.targets[r])] for r in cores}
        cmds, now = run_step(cores, k, first, dict(enumerate(neighbors_of(links, n))), now_ns=k * 10**12)
        world.advance(np.array([cmds[r].u for r in range(n)]))
        return cmds, now - k * 10**12, obs, links

    cmds, waited, _, _ = step(0, None)
    assert waited == 0 and len(cmds) == n
    j = 5  # its radio is off for step 1: its tree partners do not hear it, it hears nobody
    partners = sorted({a if b == j else b for a, b in cores[j].prev_tree})
    assert partners
    cmds, waited, obs, links = step(1, j)
    assert len(cmds) == n
    assert waited == 0, "a round deadline fired"
    for r in (j, *partners):
        assert cmds[r].diag.timeouts == 0
        assert cmds[r].diag.half_split_partners >= (len(partners) if r == j else 1), (r, cmds[r].diag)
        # the edge stays enforced (a partner outside the component keeps its rows, at its last beacon)
        assert any(j in e for e in cores[r].prev_tree), (r, cores[r].prev_tree)
    assert_certified_rows_hold(cmds, cores, obs.measured, obs.cov, links, cfg, f"overlap={overlap}")
