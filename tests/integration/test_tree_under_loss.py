"""The tree agreement ends by itself under message loss, well inside its round budget.

Before, two faults made robots run the agreement to its 60-round budget at 20 % loss (small8, most steps; the
step then took ~100 message rounds instead of ~46):

- a robot whose view was not closed but whose neighbours had all completed waited for nobody, so it ran
  through its rounds before their records came, and gave up incomplete;
- a complete robot waiting for a neighbour whose final tree message was lost waited for that neighbour's C-ADMM
  packet, which never came while the neighbour, in C-ADMM, waited for this robot's.

Reference: the budget itself (``tree_round_budget``) and the fault-free run of the same seed, whose tree rounds
per robot-step the lossy run may exceed only by the silence the robot waits out (tau_max + 1 rounds).
"""

from __future__ import annotations

from pathlib import Path

from sim_server.recording import read_steps
from swarm_agents.core.config import ControlConfig
from swarm_agents.runtime.run import RunOptions, run_memory
from transport.fault import FaultPlan


def _tree_rounds(out: Path) -> list[list[int]]:
    return [[int(s["diags"][r]["tree_rounds"]) for r in sorted(s["diags"])] for s in read_steps(out / "recording.mcap")]


def test_the_tree_agreement_ends_inside_its_budget_under_loss(tmp_path: Path) -> None:
    cfg = ControlConfig()
    lossy, clean = tmp_path / "lossy", tmp_path / "clean"
    common = dict(scenario="small8", method="dec-lct", steps=4, seed=3, progress=False)
    run_memory(RunOptions(out=lossy, faults=FaultPlan(drop=0.2, delay_ms=20, jitter_ms=10), **common))
    run_memory(RunOptions(out=clean, **common))
    lossy_rounds, clean_rounds = _tree_rounds(lossy), _tree_rounds(clean)
    assert len(lossy_rounds) == len(clean_rounds) == 4
    bound = max(max(r) for r in clean_rounds) + cfg.admm_tau_max + 2
    assert bound < cfg.tree_round_budget
    assert max(max(r) for r in lossy_rounds) <= bound, lossy_rounds
