"""``swarm report RUN_DIR...``: compare finished runs in a markdown table and one overlaid Fig. 3.

Each run directory must hold ``summary.json`` and ``metrics.csv`` as written by ``rundir``. The table
has one row per run (columns ``TABLE_COLUMNS``); the figure and a copy of the table (``report.md``) go to
the output directory, by default ``<parent of the first run>/report``.

Kept out: recomputing metrics (the run directories are the record) and printing (the CLI prints).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sim_server.figures import fig3_metrics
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


def report(run_dirs: Sequence[Path | str], out: Path | str | None = None) -> str:
    """Load every run, write ``fig3_metrics.png`` and ``report.md`` to ``out``, return the markdown table."""
    runs = [Path(r) for r in run_dirs]
    if not runs:
        raise ReportError("no run directories given; pass one or more RUN_DIR written by `swarm run --out`")
    loaded = [_load(r) for r in runs]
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
    (out_dir / "report.md").write_text(f"# Run comparison\n\n{text}\n\n![Fig. 3]({fig_path.name})\n",
                                       encoding="utf-8")
    return text
