"""The run directory: ``metrics.csv`` row by row, ``summary.json`` and ``run.json`` (docs/outputs.md, "The run
directory", where every column and key is described).

``RunDirWriter`` appends one CSV row per step and flushes it, so a killed run keeps every finished step.
``summarize`` is the pure reduction of the per-step metrics and the runner's per-step extras into the
summary dictionary; ``load_metrics_csv`` reads a CSV back into typed rows (for ``report``).

Conventions: per-step ``missing_commands`` is the count of that step (the summary sums it; ``messages_dropped``
is its deprecated alias there, and the old name of the CSV column, which ``load_metrics_csv`` still reads); the
summary's ``collisions`` is the number of (pair, step) collision events summed over steps; non-finite floats are
written to JSON as null. The MCAP recording is written elsewhere.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from sim_server.metrics import StepMetrics

CSV_COLUMNS = ("step", "safety_margin", "robot_margin", "obstacle_margin", "lambda2", "lambda2_min_subgroup",
               "perturbation", "task_distance", "tree_edges", "infeasible_robots", "admm_iterations_max",
               "step_wall_s", "missing_commands")
OLD_CSV_COLUMNS = {"messages_dropped": "missing_commands"}
"""Old metrics.csv column name -> its current name (read by ``load_metrics_csv``, never written)."""
SUMMARY_KEYS = ("scenario", "method", "transport", "seed", "n_robots", "steps_completed",
                "min_safety_margin", "min_robot_margin", "min_obstacle_margin", "collisions", "min_lambda2",
                "min_lambda2_subgroup",
                "disconnected_steps", "final_task_distance", "mean_perturbation", "infeasible_steps",
                "admm_iterations_median", "admm_iterations_max", "tree_rounds_median", "step_wall_s_median",
                "messages_sent", "missing_commands", "messages_dropped", "bad_messages_dropped",
                "final_positions", "steps_negative_margin", "min_robot_distance_m", "min_obstacle_distance_m")
DISCONNECTED_TOL = 1e-9


@dataclass(frozen=True)
class StepExtras:
    """What the runner knows about one step that the world does not (counts are for this step only)."""

    tree_edges: int = 0
    infeasible_robots: int = 0
    admm_iterations_max: int = 0
    tree_rounds: int = 0
    step_wall_s: float = 0.0
    missing_commands: int = 0
    """Live robots whose command did not arrive by the step deadline (u = 0 was applied)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"StepExtras.{f.name}: must be >= 0 and finite, got {v!r}")


@dataclass(frozen=True)
class RunMeta:
    """Run-level facts for the summary; ``extra`` is merged in and may not shadow a standard key."""

    scenario: str
    method: str
    transport: str
    seed: int
    n_robots: int
    messages_sent: int = 0
    bad_messages_dropped: int = 0
    extra: Mapping[str, object] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class MetricsRow:
    """One row of metrics.csv (columns ``CSV_COLUMNS``)."""

    step: int
    safety_margin: float
    robot_margin: float
    obstacle_margin: float
    lambda2: float
    lambda2_min_subgroup: float
    perturbation: float
    task_distance: float
    tree_edges: int
    infeasible_robots: int
    admm_iterations_max: int
    step_wall_s: float
    missing_commands: int

    @staticmethod
    def of(m: StepMetrics, extras: StepExtras) -> MetricsRow:
        """The CSV row of one step."""
        return MetricsRow(step=m.step, safety_margin=m.safety_margin, robot_margin=m.robot_margin,
                          obstacle_margin=m.obstacle_margin, lambda2=m.lambda2,
                          lambda2_min_subgroup=m.lambda2_min_subgroup, perturbation=m.perturbation,
                          task_distance=m.task_distance, tree_edges=extras.tree_edges,
                          infeasible_robots=extras.infeasible_robots,
                          admm_iterations_max=extras.admm_iterations_max, step_wall_s=extras.step_wall_s,
                          missing_commands=extras.missing_commands)


def _json_safe(v: Any) -> Any:
    """Plain JSON values: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(v, np.ndarray):
        return _json_safe(v.tolist())
    if isinstance(v, np.generic):
        return _json_safe(v.item())
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Mapping):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    if isinstance(v, Path):
        return str(v)
    return v


def replace_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file beside it, then ``os.replace``): a kill while
    writing leaves the old file or the new one, never half of one. Every run-directory JSON file goes through
    here."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _write_json(path: Path, data: Mapping[str, object]) -> None:
    replace_text(path, json.dumps(_json_safe(data), indent=2, allow_nan=False) + "\n")


class RunDirWriter:
    """Writes one run directory; ``metrics.csv`` gets its header at once and a flushed row per step."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] | None = open(self.path / "metrics.csv", "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._csv = csv.writer(self._file)
        self._csv.writerow(CSV_COLUMNS)
        self._file.flush()

    def write_step(self, metrics: StepMetrics, extras: StepExtras) -> MetricsRow:
        """Append and flush the row of one step; returns it."""
        if self._file is None:
            raise ValueError(f"{self.path}: the metrics file is closed")
        row = MetricsRow.of(metrics, extras)
        self._csv.writerow([getattr(row, c) for c in CSV_COLUMNS])
        self._file.flush()
        return row

    def write_summary(self, summary: Mapping[str, object]) -> Path:
        """Write summary.json (atomically)."""
        _write_json(self.path / "summary.json", summary)
        return self.path / "summary.json"

    def write_run_json(self, info: Mapping[str, object]) -> Path:
        """Write run.json (atomically): namespace, endpoints, robot ids, scenario, method, seed."""
        _write_json(self.path / "run.json", info)
        return self.path / "run.json"

    def close(self) -> None:
        """Close the metrics file (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> RunDirWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _min(values: Sequence[float]) -> float | None:
    finite = [v for v in values if not math.isnan(v)]
    return min(finite) if finite else None


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


def summarize(metrics: Sequence[StepMetrics], extras: Sequence[StepExtras], meta: RunMeta,
              final_positions: NDArray[np.float64]) -> dict[str, object]:
    """The summary.json dictionary (every key of ``SUMMARY_KEYS`` plus ``meta.extra``).

    metrics and extras: one per completed step, same order; final_positions: (N, 2) true positions.
    Minima ignore nan; a quantity with no finite value is None. disconnected_steps counts steps with
    lambda2 <= 1e-9 or a subgroup lambda2 <= 1e-9; infeasible_steps counts steps with an infeasible robot.
    """
    if len(metrics) != len(extras):
        raise ValueError(f"got {len(metrics)} metric steps but {len(extras)} extras")
    clash = sorted(set(meta.extra) & set(SUMMARY_KEYS))
    if clash:
        raise ValueError(f"RunMeta.extra may not override standard summary keys: {clash}")

    def disconnected(m: StepMetrics) -> bool:
        return m.lambda2 <= DISCONNECTED_TOL or m.lambda2_min_subgroup <= DISCONNECTED_TOL

    missing_commands = sum(e.missing_commands for e in extras)
    out: dict[str, object] = {
        "scenario": meta.scenario, "method": meta.method, "transport": meta.transport, "seed": meta.seed,
        "n_robots": meta.n_robots, "steps_completed": len(metrics),
        "min_safety_margin": _min([m.safety_margin for m in metrics]),
        "min_robot_margin": _min([m.robot_margin for m in metrics]),
        "min_obstacle_margin": _min([m.obstacle_margin for m in metrics]),
        "collisions": sum(m.collisions for m in metrics),
        "min_lambda2": _min([m.lambda2 for m in metrics]),
        "min_lambda2_subgroup": _min([m.lambda2_min_subgroup for m in metrics]),
        "disconnected_steps": sum(1 for m in metrics if disconnected(m)),
        "final_task_distance": metrics[-1].task_distance if metrics else None,
        "mean_perturbation": float(np.nanmean([m.perturbation for m in metrics])) if metrics else None,
        "infeasible_steps": sum(1 for e in extras if e.infeasible_robots > 0),
        "admm_iterations_median": _median([e.admm_iterations_max for e in extras]),
        "admm_iterations_max": max((e.admm_iterations_max for e in extras), default=None),
        "tree_rounds_median": _median([e.tree_rounds for e in extras]),
        "step_wall_s_median": _median([e.step_wall_s for e in extras]),
        "messages_sent": meta.messages_sent,
        "missing_commands": missing_commands,
        "messages_dropped": missing_commands,  # deprecated alias of missing_commands (until the next release)
        "bad_messages_dropped": meta.bad_messages_dropped,
        "final_positions": np.asarray(final_positions, dtype=np.float64).reshape(-1, 2).tolist(),
        "steps_negative_margin": sum(1 for m in metrics if m.safety_margin < 0),
        "min_robot_distance_m": _min([m.min_robot_distance for m in metrics]),
        "min_obstacle_distance_m": _min([m.min_obstacle_distance for m in metrics]),
    }
    out.update(meta.extra)
    return out


def load_metrics_csv(path: Path | str) -> list[MetricsRow]:
    """Read metrics.csv back into rows; ValueError (one line, naming the file) if it is malformed.

    A file of an older version, with a column of ``OLD_CSV_COLUMNS`` under its old name, is read the same."""
    p = Path(path)
    types = {f.name: f.type for f in dataclasses.fields(MetricsRow)}
    rows: list[MetricsRow] = []
    with open(p, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(OLD_CSV_COLUMNS.get(c, c) for c in header) != CSV_COLUMNS:
            raise ValueError(f"{p}: header must be {','.join(CSV_COLUMNS)}, got {header}")
        for line, rec in enumerate(reader, start=2):
            if len(rec) != len(CSV_COLUMNS):
                raise ValueError(f"{p}:{line}: expected {len(CSV_COLUMNS)} fields, got {len(rec)}")
            try:
                values = {c: int(v) if types[c] == "int" else float(v) for c, v in zip(CSV_COLUMNS, rec,
                                                                                        strict=True)}
            except ValueError as err:
                raise ValueError(f"{p}:{line}: {err}") from None
            rows.append(MetricsRow(**values))  # type: ignore[arg-type]
    return rows
