"""The row check of ``swarm bench admm --online`` (swarm_agents/runtime/rowcheck.py) against closed-loop runs.

Independent references: central-lct's commands solve exactly the rows the check rebuilds (none violated, which
fails if the rebuild differs from the planner's rows); C-ADMM stopped after 2 iterations and applying its own
copy (no split) does violate rows (the check can fail); the split ledger's certified answers at the same
budget do not (a violated row has a robot that reported ``uncertified``).
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from sim_server.scenario import initial_positions
from swarm_agents.core.problem import SAFETY
from swarm_agents.runtime.rowcheck import check_run, rebuilt_steps
from swarm_agents.runtime.run import RunOptions, load, run_memory

pytestmark = pytest.mark.xdist_group("rowcheck")
STEPS = 8


def _run(tmp: Path, name: str, method: str, scenario: str = "paper48", robots: int | None = 12,
         **control: object) -> tuple[int, int, int]:
    opts = RunOptions(scenario=scenario, robots=robots, method=method, steps=STEPS, seed=1, out=tmp / name,
                      transport="memory", progress=False, control_overrides=tuple(control.items()))
    run_memory(opts)
    p = load(opts)
    chk = check_run(tmp / name, p.scenario, p.cfg, 1, method)
    assert chk.steps == STEPS
    return chk.pair_rows_violated, chk.obstacle_rows_violated, chk.certified_rows_violated


def test_central_commands_violate_no_rebuilt_row(tmp_path: Path) -> None:
    assert _run(tmp_path, "central", "central-lct") == (0, 0, 0)


@pytest.mark.parametrize(("scenario", "graph"), [("paper48", "measured"), ("wall16", "measured-and-heard"),
                                                 ("wall16", "measured")])
def test_the_rebuild_follows_the_graph_reading_and_line_of_sight(tmp_path: Path, scenario: str, graph: str) -> None:
    """The rebuilt safety pairs of every step are, by brute force over every pair, those measured within R_c
    that are radio links (true range, and with wall16's line of sight no post strictly closer to the true
    segment than its radius: exact rational arithmetic), or all of them under graph = measured; and
    central-lct's commands satisfy the rebuilt rows."""
    robots = 12 if scenario == "paper48" else None
    assert _run(tmp_path, f"{scenario}-{graph}", "central-lct", scenario, robots, graph=graph) == (0, 0, 0)
    opts = RunOptions(scenario=scenario, robots=robots, method="central-lct", steps=STEPS, seed=1,
                      transport="memory", control_overrides=(("graph", graph),))
    p = load(opts)
    posts = p.scenario.world.obstacle_array if p.scenario.radio.los else np.zeros((0, 2))
    rad = Fraction(p.scenario.world.obstacle_radius_m)
    truth = initial_positions(p.scenario)
    differs = 0
    for st, rows, _ in rebuilt_steps(tmp_path / f"{scenario}-{graph}", p.scenario, p.cfg, 1, "central-lct"):
        n = truth.shape[0]
        est = np.array([[st["diags"][r]["est_x"], st["diags"][r]["est_y"]] for r in range(n)])
        want = set()
        for i, j in itertools.combinations(range(n), 2):
            d = est[i] - est[j]
            if math.sqrt(d[0] * d[0] + d[1] * d[1]) > p.cfg.r_comm_m:
                continue
            true_d = math.hypot(*(truth[i] - truth[j]))
            heard = 0 < true_d <= p.scenario.radio.range_m and not any(
                _dist2(truth[i], truth[j], c) < rad * rad for c in posts)
            differs += not heard
            if heard or graph == "measured":
                want.add((i, j))
        safety = rows.kind == SAFETY
        assert set(zip(rows.pi[safety].tolist(), rows.pj[safety].tolist(), strict=True)) == want, st["step"]
        truth = st["truth"]
    assert differs > 0  # the readings differ on these runs: the comparison can tell them apart


def _dist2(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> Fraction:
    ax, ay, bx, by, cx, cy = (Fraction(float(v)) for v in (*a, *b, *c))
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    t = Fraction(0) if len2 == 0 else min(Fraction(1), max(Fraction(0), ((cx - ax) * dx + (cy - ay) * dy) / len2))
    return (ax + t * dx - cx) ** 2 + (ay + t * dy - cy) ** 2


def test_own_copies_after_two_iterations_violate_rows_and_the_ledger_does_not(tmp_path: Path) -> None:
    pair, _, _ = _run(tmp_path, "raw", "dec-lct", admm_max_iter=2, admm_certified=False, admm_anchored=False)
    ledger_pair, ledger_obstacle, certified = _run(tmp_path, "ledger", "dec-lct", admm_max_iter=2)
    assert certified == 0  # every violated row has an uncertified robot (a state no split repairs at once)
    assert ledger_pair + ledger_obstacle < pair
