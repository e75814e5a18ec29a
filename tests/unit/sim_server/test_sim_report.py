"""Figures render to real PNG files; the report table has one row per run and fails cleanly."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim_server.figures import fig2_snapshot, fig3_metrics
from sim_server.metrics import MetricSpec, evaluate
from sim_server.radio import links
from sim_server.report import TABLE_COLUMNS, ReportError, report
from sim_server.rundir import RunDirWriter, RunMeta, StepExtras, load_metrics_csv, summarize
from sim_server.scenario import group_of, load_scenario
from sim_server.world import World

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 2000 and path.read_bytes()[:8] == PNG_MAGIC


def make_run(path: Path, method: str, seed: int, steps: int = 5) -> Path:
    s = load_scenario("small8")
    world, spec = World(s, seed), MetricSpec.from_scenario(s)
    metrics, extras = [], []
    with RunDirWriter(path) as writer:
        for _ in range(steps):
            obs = world.observe()
            u = np.clip(obs.targets - obs.measured, -0.5, 0.5)
            world.advance(u)
            m = evaluate(spec, world.step, world.positions, world.targets(), u, u)
            e = StepExtras(tree_edges=7, admm_iterations_max=4)
            writer.write_step(m, e)
            metrics.append(m)
            extras.append(e)
        meta = RunMeta(scenario=s.name, method=method, transport="memory", seed=seed, n_robots=8)
        writer.write_summary(summarize(metrics, extras, meta, world.positions))
    return path


def test_fig2_snapshot_writes_a_png(tmp_path: Path) -> None:
    s = load_scenario("paper48")
    world = World(s, 0)
    x = world.positions
    out = fig2_snapshot(x, group_of(s), [g.name for g in s.groups], s.world.obstacle_array,
                        s.world.obstacle_radius_m, links(x, 0.25), world.targets(),
                        tmp_path / "f" / "fig2.png", title="paper48, step 0")
    assert is_png(out)
    odd = fig2_snapshot(x[:4], np.array([0, 0, 1, 1]), ["not-a-colour", "teal"], np.zeros((0, 2)), 0.2, [],
                        None, tmp_path / "odd.png")
    assert is_png(odd)


def test_fig3_metrics_writes_a_png(tmp_path: Path) -> None:
    a, b = make_run(tmp_path / "a", "dec-lct", 0), make_run(tmp_path / "b", "mccst", 0)
    rows = {"a": load_metrics_csv(a / "metrics.csv"), "b": load_metrics_csv(b / "metrics.csv")}
    assert is_png(fig3_metrics(rows, tmp_path / "fig3.png"))


def test_report_has_one_row_per_run(tmp_path: Path) -> None:
    runs = [make_run(tmp_path / "runs" / name, method, seed)
            for name, method, seed in (("r1", "dec-lct", 0), ("r2", "mccst", 0), ("r3", "dec-lct", 1))]
    text = report(runs)
    lines = text.splitlines()
    assert lines[0] == "| " + " | ".join(TABLE_COLUMNS) + " |"
    assert len(lines) == 2 + len(runs)
    for line, run in zip(lines[2:], runs, strict=True):
        summary = json.loads((run / "summary.json").read_text())
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[:3] == [summary["method"], summary["scenario"], str(summary["seed"])]
    out = tmp_path / "runs" / "report"
    assert is_png(out / "fig3_metrics.png") and (out / "report.md").is_file()
    assert is_png(Path(report(runs[:1], tmp_path / "custom") and tmp_path / "custom" / "fig3_metrics.png"))


def test_report_errors_are_one_line(tmp_path: Path) -> None:
    good = make_run(tmp_path / "good", "dec-lct", 0, steps=2)
    (tmp_path / "empty").mkdir()
    broken = make_run(tmp_path / "broken", "dec-lct", 0, steps=2)
    (broken / "summary.json").write_text("{not json")
    for bad in ([tmp_path / "missing"], [good, tmp_path / "empty"], [broken], []):
        with pytest.raises(ReportError) as err:
            report(bad)
        assert "\n" not in str(err.value)
