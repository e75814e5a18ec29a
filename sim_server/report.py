"""``swarm report RUN_DIR...``: compare finished runs in a markdown table and one overlaid Fig. 3, and with
``--snapshot-steps K,...`` the Fig. 2 snapshots of every run at those steps.

Each run directory must hold ``summary.json`` and ``metrics.csv`` as written by ``rundir``. The table
has one row per run (columns ``TABLE_COLUMNS``); the figure (one curve per run in each of Fig. 3's four
panels) and a copy of the table (``report.md``) go to the output directory, by default
``<parent of the first run>/report``. Snapshots need the run's ``recording.mcap``: the arena's obstacles,
the robots (true positions after step k) by subgroup, the enforced tree edges and the targets of step k, and
every robot's trajectory over steps 0..k, in ``fig2_<run>_step<k>.png``.

Kept out: recomputing metrics (the run directories are the record) and printing (the CLI prints).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sim_server.figures import Fig2Panel, fig2_snapshot, fig3_metrics
from sim_server.recording import Recording, RecordingError, read_recording, recording_path
from sim_server.rundir import MetricsRow, load_metrics_csv

OPTIONAL_COLUMNS = frozenset({"estimator", "nees_mean", "nees_max"})
"""Columns a run may lack (not every runner reports estimator consistency); shown as empty cells."""
TABLE_COLUMNS = ("method", "scenario", "seed", "transport", "estimator", "collisions", "steps_negative_margin",
                 "min_safety_margin", "min_robot_distance_m", "min_obstacle_distance_m", "min_lambda2",
                 "min_lambda2_subgroup", "disconnected_steps", "final_task_distance", "mean_perturbation",
                 "infeasible_steps", "admm_iterations_median", "nees_mean", "nees_max")


class ReportError(ValueError):
    """A run directory cannot be reported; the message is one line naming it and what to do."""


def _cell(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return "n/a" if not math.isfinite(v) else f"{v:.4g}"
    return str(v).replace("|", "\\|")


def _load(run: Path) -> tuple[dict[str, Any], list[MetricsRow]]:
    if not run.is_dir():
        raise ReportError(f"{run}: not a directory; pass run directories written by `swarm run --out`")
    summary_path, csv_path = run / "summary.json", run / "metrics.csv"
    for p in (summary_path, csv_path):
        if not p.is_file():
            raise ReportError(f"{p}: missing; is {run} a finished run directory?")
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ReportError(f"{summary_path}: not valid JSON ({err}); re-run or delete the directory") from None
    if not isinstance(summary, dict):
        raise ReportError(f"{summary_path}: must hold a JSON object")
    missing = [c for c in TABLE_COLUMNS if c not in summary and c not in OPTIONAL_COLUMNS]
    if missing:
        raise ReportError(f"{summary_path}: missing keys {missing}; was it written by this version?")
    try:
        rows = load_metrics_csv(csv_path)
    except ValueError as err:
        raise ReportError(str(err).splitlines()[0]) from None
    return summary, rows


def _labels(runs: Sequence[Path], summaries: Sequence[dict[str, Any]]) -> list[str]:
    labels = [f"{s['method']} s{s['seed']}" for s in summaries]
    if len(set(labels)) < len(labels):
        labels = [r.name or str(r) for r in runs]
    if len(set(labels)) < len(labels):
        labels = [f"{k}: {lab}" for k, lab in enumerate(labels)]
    return labels


def table(summaries: Sequence[dict[str, Any]]) -> str:
    """The markdown comparison table, one row per summary."""
    lines = ["| " + " | ".join(TABLE_COLUMNS) + " |", "|" + "|".join("---" for _ in TABLE_COLUMNS) + "|"]
    lines += ["| " + " | ".join(_cell(s.get(c)) for c in TABLE_COLUMNS) + " |" for s in summaries]
    return "\n".join(lines)


def parse_steps(text: str) -> tuple[int, ...]:
    """``"0,100,249"`` -> (0, 100, 249): distinct steps >= 0 in the given order; ``ReportError`` otherwise."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part.isdigit():
            raise ReportError(f"--snapshot-steps {text!r}: expected steps >= 0 separated by commas, e.g. 0,100,249")
        if int(part) not in out:
            out.append(int(part))
    return tuple(out)


def _recording(run: Path, steps: Sequence[int]) -> Recording:
    path = recording_path(run)
    if not path.is_file():
        raise ReportError(f"{path}: missing; --snapshot-steps needs the recording `swarm run` writes "
                          "(or leave --snapshot-steps out)")
    try:
        rec = read_recording(path)
    except RecordingError as err:
        raise ReportError(str(err).splitlines()[0]) from None
    if not rec.steps:
        raise ReportError(f"{path}: holds no complete step; --snapshot-steps needs a run that ran")
    last = rec.steps[-1]["step"]
    beyond = [k for k in steps if k > last]
    if beyond:
        raise ReportError(f"{run}: --snapshot-steps {beyond[0]} is beyond the run, whose recording ends at step "
                          f"{last}; pick steps 0..{last}")
    return rec


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9.-]+", "_", label).strip("_") or "run"


def snapshot_panel(rec: Recording, k: int, title: str | None = None, where: str = "") -> Fig2Panel:
    """The Fig. 2 panel of step ``k`` of a recording: true positions by subgroup, the enforced edges, the targets
    and every robot's trajectory over steps 0..k. ``title`` defaults to "<scenario> <method>, step k";
    ``where`` names the run in titles and errors (default: the recording's path)."""
    meta = rec.meta
    by_step = {s["step"]: s for s in rec.steps}
    if k not in by_step:
        raise ReportError(f"{where or rec.path}: step {k} is missing from the recording (a gap); pick another step")
    n = rec.steps[0]["truth"].shape[0]
    groups = np.asarray(meta.get("groups") or [0] * n, dtype=np.int64)
    if groups.shape != (n,):
        groups = np.zeros(n, dtype=np.int64)
    names = [str(x) for x in meta.get("group_names") or []]
    obstacles = np.asarray(meta.get("obstacles") or [], dtype=np.float64).reshape(-1, 2)
    radius = float(meta.get("obstacle_radius_m") or 0.2)
    step = by_step[k]
    trails = np.stack([by_step[j]["truth"] for j in sorted(by_step) if j <= k])
    if title is None:
        name = meta.get("scenario", where or rec.path.parent.name)
        title = f"{name} {meta.get('method', '')}, step {k}".replace("  ", " ")
    return Fig2Panel(step["truth"], groups, names, obstacles, radius, step["edges"], step["targets"], title, trails)


def snapshots(run: Path, rec: Recording, steps: Sequence[int], out_dir: Path, label: str) -> list[Path]:
    """Fig. 2 of ``run`` at each of ``steps`` (all within ``rec``): ``out_dir/fig2_<label>_step<k>.png``."""
    paths = []
    for k in steps:
        title = f"{rec.meta.get('scenario', run.name)} {rec.meta.get('method', '')}, step {k}".replace("  ", " ")
        pan = snapshot_panel(rec, k, title, where=str(run))
        paths.append(fig2_snapshot(pan.positions, pan.groups, pan.group_names, pan.obstacles, pan.obstacle_radius,
                                   pan.edges, pan.targets, out_dir / f"fig2_{_slug(label)}_step{k:04d}.png",
                                   title=pan.title, trails=pan.trails))
    return paths


def report(run_dirs: Sequence[Path | str], out: Path | str | None = None,
           snapshot_steps: Sequence[int] | str | None = None) -> str:
    """Load every run, write ``fig3_metrics.png`` and ``report.md`` to ``out`` (and with ``snapshot_steps`` the
    Fig. 2 snapshots of every run at those steps), return the markdown table."""
    runs = [Path(r) for r in run_dirs]
    if not runs:
        raise ReportError("no run directories given; pass one or more RUN_DIR written by `swarm run --out`")
    steps = parse_steps(snapshot_steps) if isinstance(snapshot_steps, str) else tuple(snapshot_steps or ())
    loaded = [_load(r) for r in runs]
    recordings = [_recording(r, steps) for r in runs] if steps else []
    summaries = [s for s, _ in loaded]
    out_dir = Path(out) if out is not None else runs[0].resolve().parent / "report"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ReportError(f"{out_dir}: cannot create the output directory ({err.strerror})") from None
    labels = _labels(runs, summaries)
    fig_path = fig3_metrics({lab: rows for lab, (_, rows) in zip(labels, loaded, strict=True)},
                            out_dir / "fig3_metrics.png", title="Fig. 3: " + ", ".join(labels))
    text = table(summaries)
    doc = f"# Run comparison\n\n{text}\n\n![Fig. 3]({fig_path.name})\n"
    for run, rec, label in zip(runs, recordings, labels, strict=False):
        pngs = snapshots(run, rec, steps, out_dir, label)
        doc += f"\n## Fig. 2: {label}\n\n" + "".join(f"![{label}, step {k}]({p.name})\n"
                                                      for k, p in zip(steps, pngs, strict=True))
    (out_dir / "report.md").write_text(doc, encoding="utf-8")
    return text
