"""Figures render to real PNG files; the report table has one row per run and fails cleanly; Fig. 2 snapshots
of recorded runs draw the recorded robots where the recording has them."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image as mpimg
from matplotlib.colors import to_rgb

from sim_server.figures import DPI, fig2_figure, fig2_grid, fig2_snapshot, fig3_bands, fig3_metrics, seed_bands
from sim_server.metrics import MetricSpec, evaluate
from sim_server.radio import links
from sim_server.recording import McapRecorder, read_recording, scenario_meta
from sim_server.report import TABLE_COLUMNS, ReportError, parse_steps, report, snapshot_panel
from sim_server.rundir import RunDirWriter, RunMeta, StepExtras, load_metrics_csv, summarize
from sim_server.scenario import group_of, load_scenario
from sim_server.server import StepRecord
from sim_server.world import World

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 2000 and path.read_bytes()[:8] == PNG_MAGIC


def make_run(path: Path, method: str, seed: int, steps: int = 5, record: bool = False) -> Path:
    s = load_scenario("small8")
    world, spec = World(s, seed), MetricSpec.from_scenario(s)
    metrics, extras = [], []
    recorder = McapRecorder(path / "recording.mcap", scenario_meta(s, seed, method)) if record else None
    with RunDirWriter(path) as writer:
        for k in range(steps):
            obs = world.observe()
            before = world.positions
            u = np.clip(obs.targets - obs.measured, -0.5, 0.5)
            world.advance(u)
            m = evaluate(spec, k if record else world.step, world.positions, world.targets(), u, u)  # as the sim
            e = StepExtras(tree_edges=7, admm_iterations_max=4)
            writer.write_step(m, e)
            metrics.append(m)
            extras.append(e)
            if recorder is not None:
                edges = tuple(links(world.positions, s.radio.range_m)[:7])
                recorder.write_step(StepRecord(k, before, world.positions, obs.measured, obs.targets, u, u, m, e,
                                               edges, {}, ()))
        if recorder is not None:
            recorder.close()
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


def test_seed_bands_are_the_mean_and_the_band_over_seeds(tmp_path: Path) -> None:
    runs = [load_metrics_csv(make_run(tmp_path / f"s{k}", "dec-lct", k, steps=6) / "metrics.csv") for k in range(3)]
    runs[2] = runs[2][:4]  # a shorter run: the bands are over the steps every run has
    vals = np.array([[r.safety_margin for r in rows[:4]] for rows in runs])
    steps, mean, lo, hi = seed_bands(runs, "safety_margin")
    assert steps.tolist() == [r.step for r in runs[2]]
    assert np.allclose(mean, vals.mean(axis=0)) and np.array_equal(lo, vals.min(axis=0))
    assert np.array_equal(hi, vals.max(axis=0)) and not np.array_equal(lo, hi)
    _, mean_sd, lo_sd, hi_sd = seed_bands(runs, "safety_margin", band="sd")
    sd = np.array([statistics.stdev(col) for col in vals.T.tolist()])
    assert np.allclose(mean_sd, mean) and np.allclose(hi_sd - mean, sd) and np.allclose(mean - lo_sd, sd)
    _, one, lo1, hi1 = seed_bands(runs[:1], "task_distance", band="sd")
    assert np.array_equal(lo1, one) and np.array_equal(hi1, one)
    assert is_png(fig3_bands({"three": runs, "one": runs[:1]}, tmp_path / "bands.png", title="t",
                             colours={"one": "tab:red"}))


def test_fig2_grid_draws_one_panel_per_run(tmp_path: Path) -> None:
    recs = [read_recording(make_run(tmp_path / f"r{k}", "dec-lct", k, steps=3, record=True)) for k in range(3)]
    panels = [snapshot_panel(rec, 2, f"run {k}") for k, rec in enumerate(recs)]
    assert [p.title for p in panels] == ["run 0", "run 1", "run 2"]
    assert np.array_equal(panels[1].positions, recs[1].steps[2]["truth"]) and panels[1].trails is not None
    assert panels[1].trails.shape == (3, 8, 2) and panels[0].edges == recs[0].steps[2]["edges"]
    assert is_png(fig2_grid(panels, tmp_path / "grid.png", title="Fig. 2", ncols=2))
    with pytest.raises(ReportError, match="missing from the recording"):
        snapshot_panel(recs[0], 7)
    with pytest.raises(ValueError, match="no panel"):
        fig2_grid([], tmp_path / "none.png")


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


def test_snapshot_steps_draw_the_recorded_robots_where_the_recording_has_them(tmp_path: Path) -> None:
    runs = [make_run(tmp_path / "a", "dec-lct", 0, steps=6, record=True),
            make_run(tmp_path / "b", "mccst", 1, steps=6, record=True)]
    out = tmp_path / "report"
    report(runs, out, snapshot_steps="0,5,3")
    for name in ("dec-lct_s0", "mccst_s1"):
        for k in (0, 3, 5):
            assert is_png(out / f"fig2_{name}_step{k:04d}.png")
    md = (out / "report.md").read_text()
    assert "fig2_mccst_s1_step0005.png" in md and "fig3_metrics.png" in md
    # rebuild the same figure: same pixels as the report's file, and its axes say where each robot went
    rec = read_recording(runs[1])
    step = rec.steps[5]
    groups = np.asarray(rec.meta["groups"])
    names = rec.meta["group_names"]
    fig = fig2_figure(step["truth"], groups, names, np.asarray(rec.meta["obstacles"]), rec.meta["obstacle_radius_m"],
                      step["edges"], step["targets"], title="small8 mccst, step 5",
                      trails=np.stack([s["truth"] for s in rec.steps[:6]]))
    fig2_snapshot(step["truth"], groups, names, np.asarray(rec.meta["obstacles"]), rec.meta["obstacle_radius_m"],
                  step["edges"], step["targets"], tmp_path / "again.png", title="small8 mccst, step 5",
                  trails=np.stack([s["truth"] for s in rec.steps[:6]]))
    png = mpimg.imread(out / "fig2_mccst_s1_step0005.png")
    assert np.array_equal(png, mpimg.imread(tmp_path / "again.png"))
    fig.savefig(tmp_path / "probe.png", dpi=DPI)  # lays the figure out exactly as the file was
    ax = fig.axes[0]
    height = png.shape[0]
    hits = 0
    for m, name in enumerate(names):
        dots = next(c for c in ax.collections if c.get_gid() == f"robots-{m}")
        assert np.allclose(dots.get_offsets(), step["truth"][groups == m])  # the plotted points are the recording's
        want = np.array(to_rgb(name))
        for px, py in ax.transData.transform(step["truth"][groups == m]):
            r, c = round(height - py), round(px)
            patch = png[r - 1:r + 2, c - 1:c + 2, :3].reshape(-1, 3)
            hits += int((np.abs(patch - want).max(axis=1) < 0.12).any())
    assert hits >= 0.8 * len(groups), f"only {hits} of {len(groups)} robots have their subgroup's colour"


def test_snapshot_step_errors_are_one_line(tmp_path: Path) -> None:
    recorded = make_run(tmp_path / "rec", "dec-lct", 0, steps=3, record=True)
    plain = make_run(tmp_path / "plain", "dec-lct", 0, steps=3)
    cases = [([recorded], "0,3", "beyond the run"), ([recorded, plain], "0", "recording"),
             ([recorded], "0,-1", "steps >= 0"), ([recorded], "", "steps >= 0")]
    for runs, steps, message in cases:
        with pytest.raises(ReportError, match=message) as err:
            report(runs, tmp_path / "out", snapshot_steps=steps)
        assert "\n" not in str(err.value)
    assert not list((tmp_path / "out").glob("*.png")) if (tmp_path / "out").exists() else True
    assert parse_steps("2, 0,2") == (2, 0)
