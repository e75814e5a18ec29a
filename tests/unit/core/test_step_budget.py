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

import numpy as np
import pytest

from sim_server.radio import neighbors_of
from sim_server.scenario import group_of, load_scenario
from sim_server.world import World
from swarm_agents.core import agent as core
from swarm_agents.core import problem
from swarm_agents.core.config import MethodSpec
from swarm_agents.runtime.setup import control_config

from ._lockstep import run_step

N_ROBOTS = 12


class _Counting(core.AgentCore):
    """An AgentCore that records the message rounds it publishes in: (kind, round) of every tree and C-ADMM
    message (the beacon round is one more), counted from its effects, not from its diagnostics."""

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self.published: set[tuple[str, int]] = set()

    def handle_many(self, events, now_ns=None):  # type: ignore[no-untyped-def]
        out = super().handle_many(events, now_ns)
        for e in out:
            if isinstance(e, core.Publish) and e.kind != "beacon":
                self.published.add((e.kind, int(e.body.round)))  # type: ignore[union-attr]
        return out


def _rounds_used(cores: dict[int, core.AgentCore]) -> list[int]:
    return [1 + len(c.published) for c in cores.values()]  # type: ignore[attr-defined]


def _step0(budget: int, seed: int) -> tuple[dict[int, core.CommandOut], dict[int, core.AgentCore], World]:
    scenario = load_scenario("paper48").with_overrides(robots=N_ROBOTS, steps=1)
    cfg = dataclasses.replace(control_config(scenario), step_round_budget=budget)
    groups = [int(g) for g in group_of(scenario)]
    cores: dict[int, core.AgentCore] = {r: _Counting(r, groups[r], N_ROBOTS, cfg, "dec-lct") for r in range(N_ROBOTS)}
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
    used = _rounds_used(cores)
    assert max(used) <= budget
    assert used == [int(cmds[r].diag["step_rounds"]) for r in cores]  # what summary.json counts
    _, free, _ = _step0(0, seed=3)
    natural = max(_rounds_used(free))
    cut = sum(c.diag["deadline_answer"] for c in cmds.values())
    assert (cut > 0) == (budget < natural)


@pytest.mark.parametrize("budget", [3, 4, 8, 12, 0])
@pytest.mark.parametrize("seed", [3, 4])
def test_certified_commands_satisfy_the_rows_both_robots_hold(budget: int, seed: int) -> None:
    cmds, cores, world = _step0(budget, seed)
    scenario = load_scenario("paper48").with_overrides(robots=N_ROBOTS, steps=1)
    cfg = control_config(scenario)
    again = World(scenario, seed=seed).observe()
    x, cov = again.measured, again.cov
    links = world.radio_links()
    spec = MethodSpec.for_method("central-lct", cfg)
    safety = problem.candidate_edges(x, cfg.r_comm_m, links)
    held = {r: set(cores[r].prev_tree) for r in cores}
    tree = sorted(set().union(*held.values()))
    u_nom = np.array([cmds[r].u_nom for r in range(N_ROBOTS)])  # the nominal controls choose the C-BOX splits
    rows = problem.build_rows(cfg, spec, x, cov, safety, tree, u_nom=u_nom)
    u = np.array([cmds[r].u for r in range(N_ROBOTS)])
    ok = np.array([cmds[r].diag["certified"] == 1.0 for r in range(N_ROBOTS)])
    pair, single = rows.residuals(u)
    both = ok[rows.pi] & ok[rows.pj]
    conn = rows.kind == problem.CONNECTIVITY
    edge_held = np.array([(int(a), int(b)) in held[int(a)] and (int(a), int(b)) in held[int(b)]
                          for a, b in zip(rows.pi, rows.pj, strict=True)], dtype=bool)
    heard = {r: set(cores[r].s.beacons) for r in cores}  # a safety row is held once both heard each other
    mutual = np.array([int(b) in heard[int(a)] and int(a) in heard[int(b)]
                       for a, b in zip(rows.pi, rows.pj, strict=True)], dtype=bool)
    check = both & np.where(conn, edge_held, mutual)
    print(f"budget {budget} seed {seed}: {int(ok.sum())}/{N_ROBOTS} certified, "
          f"{int(check.sum())}/{rows.b.shape[0]} rows checked")
    assert check.sum() >= 0.25 * rows.b.shape[0]  # the property is not vacuous
    assert pair[check].min() >= -1e-9
    assert single[ok[rows.si]].min(initial=0.0) >= -1e-9
