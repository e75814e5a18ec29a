"""Rows violated by a run's applied commands, rebuilt centrally from its recording (docs/algorithms.md, "The
certified answer").

For every recorded step the central problem is rebuilt from what the robots reported: each command's estimate
(``est_x``, ``est_y``, ``est_c..`` in its diagnostics), the radio of that step (true positions before the step,
``links`` within R_c, line of sight included with ``radio.los``: the sim's own radio model, without link loss), the
pairs measured within R_c among those links (the safety pairs; every pair measured within R_c with
``graph = "measured"``), the recorded tree edges and each command's nominal control (which chooses the C-BOX
split with ``conn_split = "optimal"``), with :func:`problem.build_rows`, the row builder the central planner
uses. The applied commands are then evaluated on every pair and obstacle row.

Rows the robots could not both hold (a neighbour that did not hear the other, a tree edge only one end
enforced) are counted too: this is the reference, not the robots' own view. On a perfect channel the two agree.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sim_server.radio import links as radio_links
from sim_server.recording import RecordedStep, read_recording
from sim_server.scenario import Scenario
from sim_server.world import World
from swarm_agents.core import problem
from swarm_agents.core.config import ControlConfig, MethodSpec
from swarm_agents.core.problem import RowSet
from swarm_agents.core.qp import CentralQp

F = NDArray[np.float64]
TOL = 1e-9


@dataclass(frozen=True)
class RowCheck:
    """Per run: steps checked, pair and obstacle rows violated (value < -1e-9) summed over steps, the steps
    with any violation, the worst row value, the violated rows all of whose robots reported a certified
    answer (diagnostic ``certified``; 0 unless the certificate itself failed), the steps with a violated row
    whose rebuilt central QP has no feasible point (CentralQp needs slack: no command can satisfy every row),
    and the rows violated at the other steps."""

    steps: int
    pair_rows_violated: int
    obstacle_rows_violated: int
    steps_with_violation: int
    worst: float
    certified_rows_violated: int = 0
    infeasible_steps: int = 0
    rows_violated_where_feasible: int = 0


def _estimates(diags: dict[int, dict[str, float | int]], n: int) -> tuple[F, F, NDArray[np.bool_]]:
    x = np.full((n, 2), np.nan)
    c = np.tile(np.eye(2), (n, 1, 1))
    have = np.zeros(n, dtype=bool)
    for r, d in diags.items():
        if "est_x" not in d:
            continue
        x[r] = (d["est_x"], d["est_y"])
        c[r] = ((d["est_cxx"], d["est_cxy"]), (d["est_cxy"], d["est_cyy"]))
        have[r] = True
    return x, c, have


def rebuilt_steps(run_dir: Path, scenario: Scenario, cfg: ControlConfig, seed: int,
                  method: str = "dec-lct") -> Iterator[tuple[RecordedStep, RowSet, NDArray[np.bool_]]]:
    """Every recorded step with the central problem's rows rebuilt from it and the robots that reported an
    estimate (see the module docstring)."""
    if scenario.radio.link_loss > 0:
        raise ValueError(f"{scenario.name}: radio.link_loss > 0, the radio of a step cannot be rebuilt")
    rec = read_recording(run_dir)
    spec = MethodSpec.for_method(method, cfg)  # the rows do not depend on who solves them (``decentralized``)
    truth_before = World(scenario, seed=seed).positions
    n = truth_before.shape[0]
    for st in rec.steps:
        x, c, have = _estimates(st["diags"], n)
        ij = radio_links(truth_before, scenario.radio.range_m,
                         obstacles=scenario.world.obstacle_array if scenario.radio.los else None,
                         obstacle_radius_m=scenario.world.obstacle_radius_m)
        heard = [(a, b) for a, b in ij if have[a] and have[b]]
        if cfg.graph == "measured":
            heard = [(a, b) for a in range(n) for b in range(a + 1, n) if have[a] and have[b]]
        safety = problem.candidate_edges(np.nan_to_num(x), cfg.r_comm_m, heard)
        tree = [(min(a, b), max(a, b)) for a, b in st["edges"] if have[a] and have[b]]
        robots = [r for r in range(n) if have[r]]
        rows = problem.build_rows(cfg, spec, np.nan_to_num(x), c, safety, sorted(set(tree)), robots=robots,
                                  u_nom=np.nan_to_num(st["u_nom"]))
        yield st, rows, have
        truth_before = st["truth"]


def check_run(run_dir: Path, scenario: Scenario, cfg: ControlConfig, seed: int, method: str = "dec-lct") -> RowCheck:
    """Rebuild every recorded step's rows and count those the applied commands violate."""
    pair_bad = single_bad = bad_steps = cert_bad = steps = infeasible = feasible_bad = 0
    worst = np.inf
    qp = CentralQp(cfg.alpha_mps, cfg.slack_weight)
    for st, rows, have in rebuilt_steps(run_dir, scenario, cfg, seed, method):
        n = st["u"].shape[0]
        steps += 1
        pv, sv = rows.residuals(st["u"])
        nb_pair, nb_single = int((pv < -TOL).sum()), int((sv < -TOL).sum())
        cert = np.array([bool(st["diags"].get(r, {}).get("certified", 0)) for r in range(n)], dtype=bool)
        cert_bad += int(((pv < -TOL) & cert[rows.pi] & cert[rows.pj]).sum() + ((sv < -TOL) & cert[rows.si]).sum())
        pair_bad += nb_pair
        single_bad += nb_single
        bad_steps += int(nb_pair + nb_single > 0)
        worst = min(worst, float(pv.min(initial=np.inf)), float(sv.min(initial=np.inf)))
        if nb_pair + nb_single:
            if qp.solve(rows, np.where(have[:, None], st["u_nom"], 0.0)).status == "optimal":
                feasible_bad += nb_pair + nb_single
            else:
                infeasible += 1
    return RowCheck(steps, pair_bad, single_bad, bad_steps, worst, cert_bad, infeasible, feasible_bad)
