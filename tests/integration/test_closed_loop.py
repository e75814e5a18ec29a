"""Closed-loop runs of the paper's experiment over the in-memory bus.

The sim server (sim_server, its own metrics code) grades every method from the true positions; the
references are the centralised solution of the same problem (central-lct) and the baselines. These are the
long tests of the suite: `make test` runs them beside the unit tests on two pytest-xdist workers. The module
holds one 120-step dec-lct run (paper48-kf seed 0, about half of the scenario's 250 steps; 250 steps over 3 seeds
are `swarm bench reliability --scenario paper48-kf`) and a 60-step one under faults; dec-lct against the central
QP step by step is tests/integration/test_admm_accuracy.py (60 steps); more seeds and longer lossy runs are
the job of `swarm bench safety`, `swarm bench reliability` and `swarm bench admm --online`. Tests that share
runs (cached per worker in the module's directory) are pinned to one worker with `xdist_group`; each dec-lct
run is its own group.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from sim_server.rundir import load_metrics_csv
from swarm_agents.runtime.run import RunOptions, run_memory
from transport.fault import FaultPlan

# A 250-step dec-lct run took about 12.5 min alone on this 2-core machine (more when it is shared); the suite's
# 900 s per-test timeout (pyproject) fired inside the agent host in the middle of such a run, which the runner
# then reported as a crashed agent. These tests get 45 min each.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(2700)]


def _run(tmp: Path, **kw: Any) -> tuple[dict[str, Any], list[Any]]:
    name = "-".join(f"{k}{v}" for k, v in sorted(kw.items()))
    out = tmp / name
    if not (out / "summary.json").exists():
        run_memory(RunOptions(out=out, progress=False, transport="memory", **kw))
    summary = json.loads((out / "summary.json").read_text())
    keys = ("collisions", "steps_negative_margin", "min_safety_margin", "min_lambda2", "min_lambda2_subgroup",
            "disconnected_steps", "final_task_distance", "mean_perturbation", "infeasible_steps", "nees_mean",
            "messages_dropped_by_fault", "fallback_steps", "wall_s")
    print(f"\n[run {name}] " + ", ".join(f"{k}={summary.get(k)}" for k in keys))
    return summary, load_metrics_csv(out / "metrics.csv")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("closed-loop")


def _connected_every_step(rows: list[Any]) -> bool:
    return all(r.lambda2 > 1e-9 and r.lambda2_min_subgroup > 1e-9 for r in rows)


CENTRAL = pytest.mark.xdist_group("closed-loop-central")


@CENTRAL
def test_central_lct_keeps_global_and_subgroup_connectivity_on_paper48(runs: Path) -> None:
    summary, rows = _run(runs, method="central-lct", seed=0)
    assert summary["steps_completed"] == 250 and len(rows) == 250
    assert _connected_every_step(rows)


@CENTRAL
def test_fixed_graph_stalls_at_least_twice_the_task_distance_of_central_lct(runs: Path) -> None:
    central, _ = _run(runs, method="central-lct", seed=0)
    fixed, _ = _run(runs, method="fixed-graph", seed=0)
    assert fixed["final_task_distance"] >= 2.0 * central["final_task_distance"]


def test_same_seed_gives_bit_identical_metrics(tmp_path: Path) -> None:
    a = run_memory(RunOptions(method="central-lct", seed=3, steps=40, out=tmp_path / "a", progress=False,
                              transport="memory"))
    b = run_memory(RunOptions(method="central-lct", seed=3, steps=40, out=tmp_path / "b", progress=False,
                              transport="memory"))
    assert (tmp_path / "a" / "metrics.csv").read_bytes().split(b"\n")[0] == \
        (tmp_path / "b" / "metrics.csv").read_bytes().split(b"\n")[0]
    ra, rb = load_metrics_csv(tmp_path / "a" / "metrics.csv"), load_metrics_csv(tmp_path / "b" / "metrics.csv")
    fields = ("safety_margin", "lambda2", "lambda2_min_subgroup", "perturbation", "task_distance")
    assert [[getattr(r, f) for f in fields] for r in ra] == [[getattr(r, f) for f in fields] for r in rb]
    assert a["final_positions"] == b["final_positions"]
    c = run_memory(RunOptions(method="central-lct", seed=4, steps=40, out=tmp_path / "c", progress=False,
                              transport="memory"))
    assert c["final_positions"] != a["final_positions"]  # the seed matters


@pytest.mark.xdist_group("closed-loop-dec-lct-faults")
def test_dec_lct_under_drops_and_delays_stays_safe_and_connected_and_counts_fallbacks(runs: Path) -> None:
    """20 % drops and 20 +- 10 ms delays on paper48-kf, the scenario built to be collision-free: the raw
    paper48 noise is not, even without faults (`swarm bench safety`: 3 of 10 seeds collide), and under these
    faults its seed 0 collided in two runs at commit 1391213 (1 and 6 pair-steps; lossy in-memory runs were not
    reproducible run to run then, they are since session 3, see the README). 60 of the 250 steps, for the
    suite's time: the crowded start, where the fallbacks happen."""
    summary, rows = _run(runs, scenario="paper48-kf", method="dec-lct", seed=0, steps=60,
                         faults=FaultPlan(drop=0.2, delay_ms=20.0, jitter_ms=10.0), round_timeout_ms=60.0)
    assert summary["steps_completed"] == 60 and len(rows) == 60
    assert summary["collisions"] == 0
    assert _connected_every_step(rows)
    assert summary["messages_dropped_by_fault"] > 0
    fallbacks = summary["fallback_steps"]
    # the channel knows what it dropped: it ends those rounds itself, a lost message costs no round deadline
    assert summary["rounds_closed_by_shell"] > 0
    assert fallbacks["half_split_partners"] + fallbacks["tree_fallback"] > 0


@CENTRAL
def test_mccst_without_uncertainty_disconnects_where_central_lct_does_not(runs: Path) -> None:
    """The paper's claim (Fig. 2f): the tree built without the uncertainty loses connectivity. Seed 0, paper48,
    graded by the sim from the truth: MCCST has steps with lambda2 = 0 (and collides: its safety rows ignore
    the noise), central-lct on the same seed none."""
    summary, rows = _run(runs, method="mccst", seed=0)
    central, central_rows = _run(runs, method="central-lct", seed=0)
    assert summary["steps_completed"] == len(rows) == 250
    # lambda2 is exactly 0.0 on a disconnected graph (a components pass decides it before any eigensolver)
    assert summary["disconnected_steps"] == sum(1 for r in rows if 0.0 in (r.lambda2, r.lambda2_min_subgroup)) > 0
    assert summary["collisions"] > 0 and central["collisions"] == 0
    assert central["disconnected_steps"] == 0 and _connected_every_step(central_rows)


@pytest.mark.xdist_group("closed-loop-dec-lct-kf")
def test_kalman_scenario_is_collision_free_and_connected(runs: Path) -> None:
    summary, rows = _run(runs, scenario="paper48-kf", method="dec-lct", seed=0, steps=120)
    assert summary["steps_completed"] == 120
    assert summary["collisions"] == 0
    assert all(r.safety_margin >= 0.0 for r in rows)
    assert _connected_every_step(rows)
    # the filter is consistent: mean NEES near the state dimension 2
    assert 1.5 <= summary["nees_mean"] <= 2.6


@CENTRAL
def test_raw_estimator_reproduces_the_paper_comparison(runs: Path) -> None:
    """MCCST disconnects on at least one seed; the fixed graph stalls (raw estimator, paper48)."""
    disconnects = []
    for seed in (0, 1, 2):
        s, _ = _run(runs, method="mccst", seed=seed)
        disconnects.append(s["disconnected_steps"])
    assert max(disconnects) > 0
    central, _ = _run(runs, method="central-lct", seed=0)
    fixed, _ = _run(runs, method="fixed-graph", seed=0)
    assert fixed["final_task_distance"] > 2.0 * central["final_task_distance"]

