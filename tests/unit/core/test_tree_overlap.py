"""The tree agreement inside the C-ADMM rounds (``ControlConfig.tree_overlap``, docs/algorithms.md "Tree and C-ADMM in
the same rounds"): the same tree as the agreement run first, fewer message rounds, and commands that solve the
same central problem.

References: the tree of the sequential protocol (``tree_overlap = False``) and the LCT computed centrally from the
same estimates (:func:`tree.lct` on :func:`problem.edge_weights`), the central QP (:class:`CentralQp`) on rows
rebuilt here with :func:`problem.build_rows`, and the message rounds counted from the cores' published messages.
"""

from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest

from sim_server.radio import neighbors_of
from sim_server.scenario import group_of, load_scenario
from sim_server.world import World
from swarm_agents.core import agent as core
from swarm_agents.core import problem, tree
from swarm_agents.core.config import MethodSpec
from swarm_agents.core.qp import CentralQp
from swarm_agents.runtime.setup import control_config

from ._lockstep import CountingCore, assert_certified_rows_hold, rounds_used, run_step

N_ROBOTS = 48


def _step0(seed: int, overlap: bool, drop: float = 0.0, max_iter: int | None = None,  # type: ignore[no-untyped-def]
           order: random.Random | None = None):
    scenario = load_scenario("paper48").with_overrides(robots=N_ROBOTS, steps=1)
    cfg = dataclasses.replace(control_config(scenario), tree_overlap=overlap)
    if max_iter is not None:
        cfg = dataclasses.replace(cfg, admm_max_iter=max_iter)
    groups = [int(g) for g in group_of(scenario)]
    cores = {r: CountingCore(r, groups[r], N_ROBOTS, cfg, "dec-lct") for r in range(N_ROBOTS)}
    world = World(scenario, seed=seed)
    obs = world.observe()
    first = {r: [core.ObsIn(0, obs.measured[r], obs.cov[r], obs.targets[r])] for r in cores}
    rng = random.Random(seed)

    def lose(sender: int, receiver: int, pub: core.Publish) -> bool:
        return pub.kind != "beacon" and rng.random() < drop

    cmds, now = run_step(cores, 0, first, dict(enumerate(neighbors_of(world.radio_links(), N_ROBOTS))),
                         lose=lose if drop > 0 else None, rng=order)
    assert now == 0  # every round was closed by arrivals or known losses: no deadline fired
    return cmds, cores, world, obs, cfg


@pytest.mark.parametrize("seed", [3, 5])
def test_overlapped_agreement_gives_the_central_tree_in_fewer_rounds(seed: int) -> None:
    """Step 0 of paper48, no loss: with the tree inside the C-ADMM rounds every robot enforces the same edges as
    with the tree first, both equal the LCT built centrally from the same estimates, the step uses fewer message
    rounds (saved: about the tree's rounds after the first), and the commands of both runs are within the
    C-ADMM tolerance of the central QP on those rows."""
    seq, seq_cores, world, obs, cfg = _step0(seed, overlap=False)
    ovl, ovl_cores, _, _, _ = _step0(seed, overlap=True)
    assert sorted(seq) == sorted(ovl) == list(range(N_ROBOTS))
    # the tree: sequential == overlapped == central
    x, cov = obs.measured, obs.cov
    spec = MethodSpec.for_method("central-lct", cfg)
    edges = problem.candidate_edges(x, cfg.r_comm_m, world.radio_links())
    u_nom = np.array([ovl[r].u_nom for r in range(N_ROBOTS)])
    ref = tree.lct(list(range(N_ROBOTS)), problem.edge_weights(cfg, spec, edges, x, cov, u_nom),
                   [int(g) for g in group_of(load_scenario("paper48"))])
    for r in range(N_ROBOTS):
        assert ovl_cores[r].prev_tree == seq_cores[r].prev_tree
        assert set(ovl_cores[r].prev_tree) == {e for e in ref.edges if r in e}
    # rounds, counted from what the robots published
    used_seq, used_ovl = max(rounds_used(seq_cores)), max(rounds_used(ovl_cores))
    tree_rounds = max(int(seq[r].diag.tree_rounds) for r in seq)
    print(f"seed {seed}: rounds {used_seq} -> {used_ovl}, tree rounds {tree_rounds}")
    assert used_ovl <= used_seq - (tree_rounds - 2)
    assert sum(int(ovl[r].diag.tree_rebased) for r in ovl) > 0  # step 0 has no tree in force: rows change
    # the commands: both solve the central problem of the agreed tree
    rows = problem.build_rows(cfg, spec, x, cov, edges, ref.edges, u_nom=u_nom)
    star = CentralQp(cfg.alpha_mps, cfg.slack_weight).solve(rows, u_nom)
    assert star.status == "optimal"
    for cmds in (seq, ovl):
        u = np.array([cmds[r].u for r in range(N_ROBOTS)])
        err = np.hypot(*(u - star.u).T)
        assert np.median(err) <= 0.006 and err.max() <= 0.06


@pytest.mark.parametrize("overlap", [True, False])
def test_a_lockstep_step_does_not_depend_on_the_order_messages_arrive_in(overlap: bool) -> None:
    """Perfect channel: whatever the order and batching in which the robots get their messages (a robot whose
    partners do not wait for it runs rounds ahead, and its later packets can reach a neighbour before that
    neighbour closes the current round), every robot's command, tree and round count are the same, bit for
    bit. This is what makes a lockstep run over Zenoh equal the in-memory one. Reference: the same step
    delivered one message per robot in turn."""
    ref, ref_cores, *_ = _step0(3, overlap=overlap)
    for order in (11, 12, 13):
        got, got_cores, *_ = _step0(3, overlap=overlap, order=random.Random(order))
        for r in range(N_ROBOTS):
            assert np.array_equal(got[r].u, ref[r].u), (order, r, got[r].u, ref[r].u)
            assert got_cores[r].prev_tree == ref_cores[r].prev_tree
            assert got[r].diag.step_rounds == ref[r].diag.step_rounds, (order, r)
            assert got[r].diag.tree_rebased == ref[r].diag.tree_rebased, (order, r)


@pytest.mark.parametrize(("seed", "drop", "max_iter"), [(3, 0.2, None), (4, 0.4, None), (5, 0.2, 4)])
def test_under_loss_every_robot_answers_and_certified_commands_hold_the_rows_both_robots_hold(
        seed: int, drop: float, max_iter: int | None) -> None:
    """Tree and C-ADMM messages lost at random (also with a budget smaller than the tree's rounds): every robot
    sends a command, no robot waits for a round deadline, and wherever both robots of a row are certified the
    row of the central problem rebuilt from the same estimates holds (a safety row once both heard each other's
    beacon, a connectivity row once both enforce the edge)."""
    cmds, cores, world, obs, cfg = _step0(seed, overlap=True, drop=drop, max_iter=max_iter)
    assert sorted(cmds) == list(range(N_ROBOTS))
    assert_certified_rows_hold(cmds, cores, obs.measured, obs.cov, world.radio_links(), cfg,
                               f"seed {seed} drop {drop} K {max_iter or cfg.admm_max_iter}")
