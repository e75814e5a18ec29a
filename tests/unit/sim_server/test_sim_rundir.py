"""The run directory: metrics.csv round trip, the summary keys and reductions, run.json."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from sim_server.metrics import MetricSpec, StepMetrics, evaluate
from sim_server.rundir import (
    CSV_COLUMNS,
    SUMMARY_KEYS,
    MetricsRow,
    RunDirWriter,
    RunMeta,
    StepExtras,
    load_metrics_csv,
    summarize,
)
from sim_server.scenario import load_scenario
from sim_server.world import World

EXPECTED_SUMMARY = {
    "scenario", "method", "transport", "seed", "n_robots", "steps_completed", "min_safety_margin",
    "min_robot_margin", "min_obstacle_margin", "collisions", "min_lambda2", "min_lambda2_subgroup",
    "disconnected_steps", "final_task_distance", "mean_perturbation", "infeasible_steps",
    "admm_iterations_median", "admm_iterations_max", "tree_rounds_median", "step_wall_s_median",
    "messages_sent", "missing_commands", "messages_dropped", "bad_messages_dropped", "final_positions",
    "steps_negative_margin", "min_robot_distance_m", "min_obstacle_distance_m",
}


def simulate(steps: int, seed: int = 0) -> tuple[list[StepMetrics], list[StepExtras], np.ndarray]:
    s = load_scenario("small8")
    world, spec, rng = World(s, seed), MetricSpec.from_scenario(s), np.random.default_rng(seed)
    metrics, extras = [], []
    for k in range(steps):
        obs = world.observe()
        u_nom = np.clip(obs.targets - obs.measured, -0.5, 0.5)
        u = u_nom + rng.normal(scale=0.05, size=u_nom.shape)
        world.advance(u)
        metrics.append(evaluate(spec, world.step, world.positions, world.targets(), u, u_nom))
        extras.append(StepExtras(tree_edges=7, infeasible_robots=k % 2, admm_iterations_max=10 + k,
                                 tree_rounds=3 + k, step_wall_s=0.01 * (k + 1), missing_commands=k))
    return metrics, extras, world.positions


def test_csv_round_trip_and_summary_keys(tmp_path: Path) -> None:
    metrics, extras, final = simulate(3)
    run = tmp_path / "run"
    with RunDirWriter(run) as writer:
        written = [writer.write_step(m, e) for m, e in zip(metrics, extras, strict=True)]
        writer.write_run_json({"namespace": "swarm/test", "robot_ids": list(range(8))})
        meta = RunMeta(scenario="small8", method="nominal", transport="memory", seed=0, n_robots=8,
                       messages_sent=123, bad_messages_dropped=2, extra={"note": "unit"})
        writer.write_summary(summarize(metrics, extras, meta, final))
    with open(run / "metrics.csv", newline="") as fh:
        assert tuple(next(csv.reader(fh))) == CSV_COLUMNS
    assert load_metrics_csv(run / "metrics.csv") == written
    summary = json.loads((run / "summary.json").read_text())
    assert set(summary) >= EXPECTED_SUMMARY and set(SUMMARY_KEYS) == EXPECTED_SUMMARY
    assert summary["note"] == "unit" and summary["steps_completed"] == 3
    assert summary["min_safety_margin"] == min(m.safety_margin for m in metrics)
    assert summary["min_lambda2"] == min(m.lambda2 for m in metrics)
    assert summary["final_task_distance"] == metrics[-1].task_distance
    assert summary["mean_perturbation"] == pytest.approx(sum(m.perturbation for m in metrics) / 3)
    assert summary["infeasible_steps"] == 1
    assert (summary["admm_iterations_max"], summary["missing_commands"]) == (12, 3)
    assert summary["messages_dropped"] == summary["missing_commands"]  # the deprecated alias
    assert (summary["admm_iterations_median"], summary["tree_rounds_median"]) == (11.0, 4.0)
    assert summary["step_wall_s_median"] == pytest.approx(0.02)
    assert (summary["messages_sent"], summary["bad_messages_dropped"]) == (123, 2)
    assert np.array_equal(np.array(summary["final_positions"]), final)
    assert json.loads((run / "run.json").read_text())["robot_ids"] == list(range(8))


def test_rows_are_flushed_as_they_are_written(tmp_path: Path) -> None:
    metrics, extras, _ = simulate(2)
    writer = RunDirWriter(tmp_path)
    writer.write_step(metrics[0], extras[0])
    assert len(load_metrics_csv(tmp_path / "metrics.csv")) == 1
    writer.close()
    with pytest.raises(ValueError):
        writer.write_step(metrics[1], extras[1])


def test_summary_reductions_on_handmade_steps() -> None:
    metrics, extras, final = simulate(4)
    edited = [dataclasses.replace(metrics[0], safety_margin=-0.01, lambda2=0.0),
              dataclasses.replace(metrics[1], lambda2_min_subgroup=math.nan),
              dataclasses.replace(metrics[2], lambda2_min_subgroup=1e-12, collisions=2),
              metrics[3]]
    meta = RunMeta(scenario="small8", method="mccst", transport="memory", seed=1, n_robots=8)
    out = summarize(edited, extras, meta, final)
    assert out["disconnected_steps"] == 2 and out["steps_negative_margin"] == 1
    assert out["collisions"] == 2 and out["min_lambda2"] == 0.0
    assert out["min_lambda2_subgroup"] == 1e-12
    with pytest.raises(ValueError, match="override"):
        summarize(edited, extras, dataclasses.replace(meta, extra={"seed": 3}), final)
    empty = summarize([], [], meta, final)
    assert set(empty) == EXPECTED_SUMMARY and empty["min_lambda2"] is None


def test_non_finite_values_become_json_null(tmp_path: Path) -> None:
    metrics, extras, final = simulate(1)
    nan_step = dataclasses.replace(metrics[0], lambda2_min_subgroup=math.nan, obstacle_margin=math.inf)
    writer = RunDirWriter(tmp_path)
    writer.write_step(nan_step, extras[0])
    meta = RunMeta(scenario="s", method="m", transport="memory", seed=0, n_robots=8)
    writer.write_summary(summarize([nan_step], extras[:1], meta, final))
    writer.close()
    assert json.loads((tmp_path / "summary.json").read_text())["min_lambda2_subgroup"] is None
    row = load_metrics_csv(tmp_path / "metrics.csv")[0]
    assert math.isnan(row.lambda2_min_subgroup) and math.isinf(row.obstacle_margin)


def test_an_old_csv_with_the_messages_dropped_column_is_read(tmp_path: Path) -> None:
    """A run directory written before the rename (column ``messages_dropped``) reads as it did."""
    metrics, extras, _ = simulate(3)
    with RunDirWriter(tmp_path / "new") as writer:
        written = [writer.write_step(m, e) for m, e in zip(metrics, extras, strict=True)]
    header, *rows = (tmp_path / "new" / "metrics.csv").read_text().splitlines()
    assert header.endswith(",missing_commands")
    old = tmp_path / "old.csv"
    old.write_text("\n".join([header.removesuffix("missing_commands") + "messages_dropped", *rows]) + "\n")
    assert load_metrics_csv(old) == written
    assert [r.missing_commands for r in load_metrics_csv(old)] == [0, 1, 2]


def test_malformed_csv_is_rejected(tmp_path: Path) -> None:
    p = tmp_path / "metrics.csv"
    p.write_text("step,foo\n1,2\n")
    with pytest.raises(ValueError, match="header"):
        load_metrics_csv(p)
    p.write_text(",".join(CSV_COLUMNS) + "\n" + ",".join(["x"] * len(CSV_COLUMNS)) + "\n")
    with pytest.raises(ValueError, match=":2:"):
        load_metrics_csv(p)
    with pytest.raises(ValueError):
        StepExtras(step_wall_s=-1.0)
    assert MetricsRow.__dataclass_fields__.keys() == set(CSV_COLUMNS)
