"""The central planner: the same rows, tree and QP as the agents, solved for all robots at once.

This is the reference the decentralised agents are graded against (``central-lct``) and the home of the
baselines (docs/algorithms.md, "Methods": ``mccst``, ``fixed-lct``, ``fixed-graph``, ``nominal``). Pure: it takes
estimates and radio links, returns commands and diagnostics. Its graph follows ``ControlConfig.graph``
(docs/algorithms.md, "The communication graph"); edges blocked from sight are in the graph (safety rows) but
not eligible for the tree ("Line of sight").
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import problem
from .config import ControlConfig, MethodSpec
from .qp import CentralQp, QpStatus
from .tree import Edge, TreeStatus, component_trees

F = NDArray[np.float64]


@dataclass(frozen=True)
class Plan:
    """One step's output: commands u (N,2), nominal u_nom (N,2), enforced tree edges, statuses."""

    u: F
    u_nom: F
    tree: tuple[Edge, ...]
    tree_status: TreeStatus
    tree_fallback: bool
    qp_status: QpStatus | None
    n_pair_rows: int


class CentralPlanner:
    """Solves one method's per-step problem for the whole swarm."""

    def __init__(self, cfg: ControlConfig, method: str, groups: Sequence[int]) -> None:
        self.cfg = cfg
        self.spec = MethodSpec.for_method(method, cfg)
        if self.spec.decentralized:
            raise ValueError("dec-lct is solved by the agents, not the central planner")
        self.groups = [int(g) for g in groups]
        self.qp = CentralQp(cfg.alpha_mps, cfg.slack_weight)
        self.tree: tuple[Edge, ...] | None = None

    def select_tree(self, edges: list[Edge], x_hat: F, cov: F, u_nom: F,
                    live: Sequence[int]) -> tuple[tuple[Edge, ...], TreeStatus, bool]:
        """The connectivity edges to enforce this step (4.3, 4.4)."""
        if self.spec.tree != "lct" and self.tree is not None:
            return self.tree, "ok", False
        if self.spec.tree == "fixed-graph":
            self.tree = tuple(problem.tree_eligible(self.cfg, x_hat, edges))
            return self.tree, "ok", False
        weights = problem.edge_weights(self.cfg, self.spec, edges, x_hat, cov, u_nom)
        chosen, status, fell_back = component_trees(list(live), weights, self.groups, self.tree)
        self.tree = chosen
        return chosen, status, fell_back

    def graph(self, x_hat: F, links: Iterable[Edge] | None, live: Sequence[int]) -> list[Edge]:
        """The communication graph among the ``live`` robots (sorted, i < j): pairs measured within R_c that are
        radio ``links`` (``graph = "measured-and-heard"``; None: every pair), or, with ``graph = "measured"``,
        every pair measured within R_c whatever the radio (docs/algorithms.md, "The communication graph")."""
        live_set = set(live)
        use = None if self.cfg.graph == "measured" else links
        if use is None:
            # only the live robots' estimates are meaningful (the others may be placeholders)
            ids = sorted(live_set)
            sub = problem.candidate_edges(x_hat[ids], self.cfg.r_comm_m, None)
            return sorted((ids[a], ids[b]) for a, b in sub)
        return [e for e in problem.candidate_edges(x_hat, self.cfg.r_comm_m, use)
                if e[0] in live_set and e[1] in live_set]

    def plan(self, x_hat: F, cov: F, targets: F, links: Iterable[Edge] | None,
             live: Sequence[int] | None = None) -> Plan:
        """Commands for every robot from estimates x_hat (N,2), cov (N,2,2), targets (N,2) and the step's radio
        ``links`` (read only with ``graph = "measured-and-heard"``; None: every pair can hear every other)."""
        n = x_hat.shape[0]
        u_nom = problem.nominal_control(x_hat, targets, self.cfg)
        if not self.spec.constrained:
            return Plan(u_nom, u_nom, (), "ok", False, None, 0)
        live_ids = list(range(n)) if live is None else sorted(live)
        edges = self.graph(x_hat, links, live_ids)
        tree, status, fell_back = self.select_tree(edges, x_hat, cov, u_nom, live_ids)
        if links is not None and fell_back and self.cfg.graph == "measured-and-heard":
            # a kept edge whose robots are out of radio range cannot be held by communication: same rule as
            # the agents, which only couple with robots they hear
            radio = {(min(a, b), max(a, b)) for a, b in links}
            tree = tuple(e for e in tree if e in radio)
            self.tree = tree
        rows = problem.build_rows(self.cfg, self.spec, x_hat, cov, edges, tree, u_nom=u_nom)
        res = self.qp.solve(rows, u_nom)
        return Plan(res.u, u_nom, tree, status, fell_back, res.status, rows.n_pair_rows)
