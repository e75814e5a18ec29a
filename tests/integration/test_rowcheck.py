"""The row check of ``swarm bench admm --online`` (swarm_agents/runtime/rowcheck.py) against closed-loop runs.

Independent references: central-lct's commands solve exactly the rows the check rebuilds (none violated, which
fails if the rebuild differs from the planner's rows); C-ADMM stopped after 2 iterations and applying its own
copy (no split) does violate rows (the check can fail); the split ledger's certified answers at the same
budget do not (a violated row has a robot that reported ``uncertified``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from swarm_agents.runtime.rowcheck import check_run
from swarm_agents.runtime.run import RunOptions, load, run_memory

pytestmark = pytest.mark.xdist_group("rowcheck")
STEPS = 8


def _run(tmp: Path, name: str, method: str, **control: object) -> tuple[int, int, int]:
    opts = RunOptions(scenario="paper48", robots=12, method=method, steps=STEPS, seed=1, out=tmp / name,
                      transport="memory", progress=False, control_overrides=tuple(control.items()))
    run_memory(opts)
    p = load(opts)
    chk = check_run(tmp / name, p.scenario, p.cfg, 1, method)
    assert chk.steps == STEPS
    return chk.pair_rows_violated, chk.obstacle_rows_violated, chk.certified_rows_violated


def test_central_commands_violate_no_rebuilt_row(tmp_path: Path) -> None:
    assert _run(tmp_path, "central", "central-lct") == (0, 0, 0)


def test_own_copies_after_two_iterations_violate_rows_and_the_ledger_does_not(tmp_path: Path) -> None:
    pair, _, _ = _run(tmp_path, "raw", "dec-lct", admm_max_iter=2, admm_certified=False, admm_anchored=False)
    ledger_pair, ledger_obstacle, certified = _run(tmp_path, "ledger", "dec-lct", admm_max_iter=2)
    assert certified == 0  # every violated row has an uncertified robot (a state no split repairs at once)
    assert ledger_pair + ledger_obstacle < pair
