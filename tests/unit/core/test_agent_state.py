"""The agent's explicit state (docs/algorithms.md, "One robot's step"): the phase changes only along the
transition table, the core runs dec-lct only, a command's diagnostics keep their wire form, and
``AdmmAgent(cfg, ...)`` builds the variant the config names.

References: the transition table as docs/algorithms.md states it (idle -> beacon -> tree -> C-ADMM -> done, or
idle -> done), the ``admm_status`` codes docs/wire.md lists, and the variant names of ``ControlConfig``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm_agents.core import agent as core
from swarm_agents.core.admm import AdmmAgent
from swarm_agents.core.admm_variants import OneExchange, TwoExchange
from swarm_agents.core.agent_state import (
    TRANSITIONS,
    BeaconPhase,
    DonePhase,
    IdlePhase,
    Own,
    PhaseError,
    StepState,
)
from swarm_agents.core.config import ConfigError, ControlConfig
from swarm_agents.core.localqp import LocalProblem

from .test_admm import instance

OBS = core.ObsIn(0, np.zeros(2), np.eye(2) * 1e-3, np.ones(2))
OWN = Own(np.zeros(2), np.eye(2) * 1e-3, np.zeros(2))


def test_the_transition_table_is_the_documented_machine() -> None:
    moves = {(a.name, b.name) for a, nxt in TRANSITIONS.items() for b in nxt}
    assert moves == {("idle", "beacon"), ("idle", "done"), ("beacon", "tree"), ("tree", "admm"), ("admm", "done")}


def test_a_step_refuses_a_move_the_table_does_not_list() -> None:
    s = StepState(0, OBS)
    assert isinstance(s.phase, IdlePhase)
    with pytest.raises(PhaseError, match="idle to idle"):
        s.enter(IdlePhase())
    s.enter(BeaconPhase(OWN))
    with pytest.raises(PhaseError, match="beacon to done"):
        s.enter(DonePhase())
    assert s.phase.name == "beacon"


def test_a_run_goes_idle_beacon_tree_admm_done_and_the_host_reads_step_and_phase() -> None:
    cfg = ControlConfig()
    c = core.AgentCore(0, 0, 1, cfg)
    assert (c.step, c.phase, c.admm) == (None, "idle", None)
    out = c.handle(OBS)
    assert [type(e) for e in out[:-1]] == [core.PublishBeacon] * cfg.beacon_copies and isinstance(out[-1],
                                                                                                  core.WakeAt)
    assert (c.step, c.phase) == (0, "beacon")
    out = c.handle(core.RoundClosed(0, "beacon", 0))  # alone: the tree round waits for nobody
    cmd = [e for e in out if isinstance(e, core.SendCommand)]
    assert len(cmd) == 1 and c.phase == "done" and c.admm is not None and c.heard == frozenset()
    d = cmd[0].diag
    assert d.admm_status == "converged" and d.certified and d.step_rounds == 1 + d.tree_rounds + d.admm_rounds


def test_the_core_refuses_a_centralised_method() -> None:
    for method in ("central-lct", "fixed-lct", "fixed-graph", "mccst", "nominal"):
        with pytest.raises(ConfigError, match="dec-lct only"):
            core.AgentCore(0, 0, 2, ControlConfig(), method)


def test_diagnostics_keep_their_wire_keys_order_and_codes() -> None:
    est = core.EstimateDiag(0.1, 0.2, 0.003, 0.0, 0.004)
    base = core.StepDiag(admm_iterations=7, admm_rounds=8, admm_residual=1e-3, admm_status="converged",
                         tree_rounds=3, tree_rebased=1, gifts_rejected=0, step_rounds=12, tree_fallback=True,
                         tree_edges_incident=2, half_split_partners=1, static_bodies=0, silent_neighbours=1,
                         applied="anchored", deadline_answer=False, timeouts=2, rounds_closed_by_shell=4,
                         bad_measurements=0, stale_dropped=5, estimate=est)
    wire = base.to_wire()
    assert list(wire) == [
        "admm_iterations", "admm_rounds", "admm_residual", "admm_status", "tree_rounds", "tree_rebased",
        "gifts_rejected", "step_rounds", "tree_fallback", "tree_edges_incident", "half_split_partners",
        "static_bodies", "silent_neighbours", "anchored", "certified", "uncertified", "deadline_answer",
        "infeasible", "timeouts", "rounds_closed_by_shell", "bad_measurements", "stale_dropped",
        "est_x", "est_y", "est_cxx", "est_cxy", "est_cyy"]
    assert all(type(v) is float for v in wire.values())
    assert (wire["tree_fallback"], wire["anchored"], wire["certified"], wire["est_y"]) == (1.0, 1.0, 0.0, 0.2)
    codes = {st: dataclasses.replace(base, admm_status=st).to_wire()["admm_status"]
             for st in ("converged", "max_iter", "stalled", "local_infeasible")}
    assert codes == {"converged": 0.0, "max_iter": 1.0, "stalled": 2.0, "local_infeasible": 3.0}
    assert dataclasses.replace(base, admm_status="local_infeasible").to_wire()["infeasible"] == 1.0


def test_admm_agent_builds_the_variant_the_config_names() -> None:
    cfg, rows, u_nom = instance(12, 0)
    pb = LocalProblem.from_rows(0, rows, u_nom[0])
    one = AdmmAgent(cfg, pb)
    two = AdmmAgent(dataclasses.replace(cfg, admm_variant="two-exchange"), pb)
    assert type(one) is OneExchange and type(two) is TwoExchange
    assert (one.rounds_per_iteration, two.rounds_per_iteration) == (1, 2)
    assert type(TwoExchange(cfg, pb)) is TwoExchange  # a variant built directly stays that variant
