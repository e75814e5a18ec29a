"""C-ADMM at the production settings against the central QP of the same state, step by step and robot by robot.

paper48 seed 0, dec-lct with every default (K = 40, rho, over-relaxation, online warm starts, the split ledger's
certified answer, the tree first, the fixed C-BOX split), in memory on a perfect channel, 60 steps. (With the
tree inside the C-ADMM rounds, ``tree_overlap = true``, the same run passed too, at commit db8d85f.)
For each recorded step the central problem is
rebuilt from what the robots reported (their estimates, the step's radio, the recorded tree:
swarm_agents/runtime/rowcheck.py) and solved by CentralQp (OSQP on the whole swarm), the independent reference.

Stated tolerances (measured at commit a86be84: median 0.0036, p95 0.013, max 0.048 m/s; per-step perturbation
ratio 1.008 to 1.050). The gap is the price of the tightening delta = 0.005 that keeps the anchored targets
feasible plus the unfinished iterations, not noise:

- every command is certified, and no rebuilt pair or obstacle row is violated;
- per step, the perturbation sum |u - u_nom|^2 is at least the central optimum's (the commands are feasible for
  the central problem, so less would mean the reference is wrong) and at most 6 % above it;
- per robot-step, |u - u*|: median <= 0.006, 95th percentile <= 0.02, max <= 0.06 m/s (alpha = 0.5 m/s).

The same holds over 15 steps with each edge's C-BOX split chosen per step (``conn_split = "optimal"``,
docs/algorithms.md "Optimal composition"): the robots choose it from what they hear, the rebuilt reference from
what they reported; the reference rows must differ from the fixed split's (the option took effect). Over 60 steps
that option leaves one robot-step uncertified (measured; why it is not the default).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from swarm_agents.core.config import ControlConfig
from swarm_agents.core.qp import CentralQp
from swarm_agents.runtime.rowcheck import check_run, rebuilt_steps
from swarm_agents.runtime.run import RunOptions, load, run_memory

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("admm-accuracy"), pytest.mark.timeout(1800)]
STEPS = 60


@pytest.mark.parametrize(("conn_split", "steps"), [("fixed", STEPS), ("optimal", 15)])
def test_dec_lct_commands_match_the_central_qp_of_every_step(tmp_path: Path, conn_split: str, steps: int) -> None:
    over = () if conn_split == ControlConfig().conn_split else (("conn_split", conn_split),)  # the default: none
    opts = RunOptions(scenario="paper48", method="dec-lct", steps=steps, seed=0, out=tmp_path / "dec",
                      transport="memory", progress=False, control_overrides=over)
    run_memory(opts)
    summary = json.loads((tmp_path / "dec" / "summary.json").read_text())
    assert summary["steps_completed"] == steps and summary["conn_split"] == conn_split
    assert summary["round_deadlines_fired"] == 0  # fault-free lockstep: the channel closes every round
    assert summary["answers"]["certified"] == 48 * steps
    assert summary["disconnected_steps_global"] == 0 and summary["disconnected_steps_subgroup"] == 0
    p = load(opts)
    assert p.cfg.conn_split == conn_split
    assert check_run(tmp_path / "dec", p.scenario, p.cfg, 0).pair_rows_violated == 0
    qp = CentralQp(p.cfg.alpha_mps, p.cfg.slack_weight)
    errors, ratios = [], []
    for st, rows, have in rebuilt_steps(tmp_path / "dec", p.scenario, p.cfg, 0):
        assert have.all()
        ref = qp.solve(rows, st["u_nom"])
        assert ref.status == "optimal"
        errors.append(np.hypot(*(st["u"] - ref.u).T))
        ratios.append(float(((st["u"] - st["u_nom"]) ** 2).sum() / ((ref.u - st["u_nom"]) ** 2).sum()))
    if conn_split == "optimal":
        fixed = dataclasses.replace(p.cfg, conn_split="fixed")
        pairs = zip(rebuilt_steps(tmp_path / "dec", p.scenario, p.cfg, 0),
                    rebuilt_steps(tmp_path / "dec", p.scenario, fixed, 0), strict=True)
        assert any(not np.array_equal(a[1].b, b[1].b) for a, b in pairs)  # the option took effect
    e = np.concatenate(errors)
    print(f"\n|u - u*| median {np.median(e):.4f} p95 {np.percentile(e, 95):.4f} max {e.max():.4f} m/s; "
          f"perturbation ratio per step {min(ratios):.4f} to {max(ratios):.4f}")
    assert len(ratios) == steps
    assert min(ratios) >= 1.0 - 1e-6 and max(ratios) <= 1.06
    assert np.median(e) <= 0.006 and np.percentile(e, 95) <= 0.02 and e.max() <= 0.06
