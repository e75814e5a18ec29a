"""What the dashboard draws that telemetry does not carry: the run's identity and the arena's fixed parts.

``StepTelemetry`` carries per-step rows (truth, measured, targets, groups, edges, metrics). The rest comes from
the run directory, in this order of preference:

1. ``run.json`` (namespace, endpoints, scenario, method, seed, robot ids; ``sensor_cov`` and ``steps`` if a
   runner writes them), and the horizon of a finished run from ``summary.json``;
2. the ``/meta`` record at the head of ``recording.mcap`` (group names, obstacles and their radius, robot
   diameter, radio range, dt), read without scanning the rest of the file;
3. the scenario file named by either (``sim_server.scenario.load_scenario``): the sensor covariance, the
   confidence level ``sigma_s`` of the chance constraints and the horizon, plus anything 1-2 lacked.

Every field is optional: a dashboard joined with only ``--namespace`` draws what telemetry gives it.
Kept out: telemetry itself (:mod:`.state`), any transport.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

__all__ = ["RunDirError", "RunInfo", "SceneInfo", "ellipse_axes", "ellipse_axes_array", "load_run_info",
           "read_recording_meta", "scene_from_scenario", "scene_of_run"]

Matrix2 = tuple[tuple[float, float], tuple[float, float]]


class RunDirError(ValueError):
    """A run directory cannot be used; the message is one line that names it and says what to do."""


@dataclass(frozen=True)
class RunInfo:
    """The join facts of ``run.json`` (docs/outputs.md, "run.json")."""

    path: Path
    namespace: str
    endpoints: tuple[str, ...] = ()
    transport: str | None = None
    scenario: str | None = None
    method: str | None = None
    seed: int | None = None
    robot_ids: tuple[int, ...] = ()
    raw: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SceneInfo:
    """Fixed facts about the arena and the run, all optional (None / empty when unknown).

    ``sensor_cov``: the (2, 2) covariance of a measurement in m^2; ``confidence``: the probability mass the
    drawn uncertainty ellipses hold (the chance-constraint level ``sigma_s``, default 0.9); ``estimator``: the
    scenario's estimator (``raw``: the estimate is the measurement; ``kalman``: a filtered posterior).
    """

    namespace: str | None = None
    scenario: str | None = None
    method: str | None = None
    seed: int | None = None
    transport: str | None = None
    group_names: tuple[str, ...] = ()
    obstacles: tuple[tuple[float, float], ...] = ()
    obstacle_radius_m: float | None = None
    robot_diameter_m: float | None = None
    range_m: float | None = None
    dt_s: float | None = None
    steps: int | None = None
    sensor_cov: Matrix2 | None = None
    confidence: float = 0.9
    estimator: str | None = None
    sources: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """A plain JSON object (what the page's ``scene`` is)."""
        return {
            "namespace": self.namespace, "scenario": self.scenario, "method": self.method, "seed": self.seed,
            "transport": self.transport, "group_names": list(self.group_names),
            "obstacles": [list(o) for o in self.obstacles], "obstacle_radius_m": self.obstacle_radius_m,
            "robot_diameter_m": self.robot_diameter_m, "range_m": self.range_m, "dt_s": self.dt_s,
            "steps": self.steps, "sensor_cov": None if self.sensor_cov is None else [list(r) for r in self.sensor_cov],
            "confidence": self.confidence, "estimator": self.estimator, "sources": list(self.sources),
            "sensor_ellipse": None if self.sensor_cov is None else _rounded(ellipse_axes(self.sensor_cov,
                                                                                         self.confidence)),
        }


def _rounded(axes: Sequence[float]) -> list[float]:
    return [float(f"{v:.6g}") for v in axes]


# ---------------------------------------------------------------------------------------------- parsing


def _pos_float(v: object) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        return None
    return float(v)


def _int_or_none(v: object) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def _str_or_none(v: object) -> str | None:
    return v if isinstance(v, str) and v else None


def _points(v: object) -> tuple[tuple[float, float], ...]:
    if not isinstance(v, Sequence) or isinstance(v, str):
        return ()
    out = []
    for p in v:
        if (isinstance(p, Sequence) and not isinstance(p, str) and len(p) == 2
                and all(isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in p)):
            out.append((float(p[0]), float(p[1])))
    return tuple(out)


def _cov(v: object) -> Matrix2 | None:
    pts = _points(v)
    if len(pts) != 2:
        return None
    (a, b), (c, d) = pts
    if a < 0 or d < 0 or abs(b - c) > 1e-12 or a * d - b * c < 0:
        return None
    return ((a, b), (c, d))


def load_run_info(run_dir: Path | str) -> RunInfo:
    """Read ``run_dir/run.json``; ``RunDirError`` if it is missing or lacks a namespace."""
    path = Path(run_dir)
    info = path / "run.json"
    if not path.is_dir():
        raise RunDirError(f"{path}: not a directory; pass a run directory written by `swarm run --out DIR`")
    try:
        raw = json.loads(info.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RunDirError(f"{info}: missing; the run has not started yet, or this is not a run directory") from None
    except (OSError, ValueError) as exc:
        raise RunDirError(f"{info}: unreadable ({exc}); pass a run directory written by `swarm run`") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("namespace"), str) or not raw["namespace"]:
        raise RunDirError(f"{info}: has no 'namespace'; pass --namespace NS explicitly")
    endpoints = raw.get("endpoints", [])
    ids = raw.get("robot_ids", [])
    return RunInfo(
        path=path, namespace=raw["namespace"],
        endpoints=tuple(e for e in endpoints if isinstance(e, str)) if isinstance(endpoints, list) else (),
        transport=_str_or_none(raw.get("transport")), scenario=_str_or_none(raw.get("scenario")),
        method=_str_or_none(raw.get("method")), seed=_int_or_none(raw.get("seed")),
        robot_ids=tuple(i for i in ids if isinstance(i, int)) if isinstance(ids, list) else (), raw=raw)


def read_recording_meta(path: Path | str) -> dict[str, Any] | None:
    """The ``/meta`` document at the head of a recording (``path``: the ``.mcap`` or its run directory).

    Reads records only up to ``/meta`` (the first message), so a long or still growing recording costs
    nothing. None if there is no readable recording.
    """
    from mcap.exceptions import EndOfFile, McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    p = Path(path)
    p = p / "recording.mcap" if p.is_dir() else p
    try:
        with open(p, "rb") as fh:
            topics: dict[int, str] = {}
            for record in StreamReader(io.BufferedReader(fh), skip_magic=False).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    if topics.get(record.channel_id) == "/meta":
                        doc = json.loads(record.data)
                        return doc if isinstance(doc, dict) else None
                    return None  # /meta is written first; a recording without it is not ours
    except (OSError, ValueError, KeyError, McapError, EndOfFile):  # a foreign or cut-off file: "no meta"
        return None
    return None


def _from_meta(scene: SceneInfo, doc: Mapping[str, Any]) -> SceneInfo:
    meta = doc.get("scenario", {})
    if not isinstance(meta, Mapping):
        return scene
    names = meta.get("group_names")
    return replace(
        scene,
        scenario=scene.scenario or _str_or_none(meta.get("scenario")),
        method=scene.method or _str_or_none(meta.get("method")),
        seed=scene.seed if scene.seed is not None else _int_or_none(meta.get("seed")),
        group_names=tuple(str(n) for n in names) if isinstance(names, list) else scene.group_names,
        obstacles=_points(meta.get("obstacles")) if "obstacles" in meta else scene.obstacles,
        obstacle_radius_m=_pos_float(meta.get("obstacle_radius_m")) or scene.obstacle_radius_m,
        robot_diameter_m=_pos_float(meta.get("robot_diameter_m")) or scene.robot_diameter_m,
        range_m=_pos_float(meta.get("range_m")) or scene.range_m,
        dt_s=_pos_float(doc.get("dt_s")) or _pos_float(meta.get("dt_s")) or scene.dt_s,
        sensor_cov=_cov(meta.get("sensor_cov")) or scene.sensor_cov,
        sources=(*scene.sources, "recording"),
    )


def scene_from_scenario(scene: SceneInfo, name_or_path: str) -> SceneInfo:
    """``scene`` completed from a scenario file; unchanged (but for ``sources``) if it cannot be loaded.

    Fields already known win, except ``sensor_cov`` / ``confidence`` / ``steps``, which only the scenario has.
    """
    from sim_server.scenario import ScenarioError, load_scenario

    try:
        s = load_scenario(name_or_path)
    except (ScenarioError, OSError, ValueError):
        return replace(scene, sources=(*scene.sources, f"scenario {name_or_path!r} not found"))
    cov = s.noise.sensor_matrix
    sigma = s.control.get("sigma_s")
    confidence = float(sigma) if isinstance(sigma, int | float) and 0 < float(sigma) < 1 else scene.confidence
    estimator = s.control.get("estimator")
    return replace(
        scene,
        scenario=scene.scenario or s.name,
        group_names=scene.group_names or tuple(g.name for g in s.groups),
        obstacles=scene.obstacles if "recording" in scene.sources else tuple(
            (float(x), float(y)) for x, y in s.world.obstacles),
        obstacle_radius_m=scene.obstacle_radius_m or s.world.obstacle_radius_m,
        robot_diameter_m=scene.robot_diameter_m or s.world.robot_diameter_m,
        range_m=scene.range_m or s.radio.range_m,
        dt_s=scene.dt_s or s.world.dt_s,
        steps=scene.steps or s.world.steps,
        sensor_cov=scene.sensor_cov or ((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
        confidence=confidence,
        estimator=scene.estimator or (estimator if isinstance(estimator, str) and estimator else None),
        sources=(*scene.sources, "scenario"),
    )


def _summary_steps(run_dir: Path) -> int | None:
    """The horizon a finished run had (``summary.json``: ``steps_requested``, else ``steps_completed``)."""
    try:
        summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict):
        return None
    steps = _int_or_none(summary.get("steps_requested")) or _int_or_none(summary.get("steps_completed"))
    return steps if steps is not None and steps > 0 else None


def scene_of_run(run: RunInfo, scenario: str | None = None) -> SceneInfo:
    """Everything known about ``run`` (see the module docstring); ``scenario`` overrides run.json's name."""
    scene = SceneInfo(namespace=run.namespace, scenario=run.scenario, method=run.method, seed=run.seed,
                      transport=run.transport, sensor_cov=_cov(run.raw.get("sensor_cov")),
                      steps=_int_or_none(run.raw.get("steps")), sources=("run.json",))
    if scene.steps is None:
        scene = replace(scene, steps=_summary_steps(run.path))
    doc = read_recording_meta(run.path)
    if doc is not None:
        scene = _from_meta(scene, doc)
    name = scenario or scene.scenario
    if name:
        scene = scene_from_scenario(scene, name)
    return scene


def ellipse_axes(cov: Matrix2, confidence: float) -> tuple[float, float, float]:
    """Semi-axes (major, minor) in m and the major axis' angle in rad of the ``confidence`` ellipse of a 2-D
    Gaussian with covariance ``cov``: {x : x^T cov^-1 x <= k^2}, k^2 = -2 ln(1 - confidence) (chi-square, 2 dof).
    """
    (a, b), (_, d) = cov
    k = math.sqrt(-2.0 * math.log(1.0 - confidence))
    mean, diff = (a + d) / 2.0, (a - d) / 2.0
    root = math.hypot(diff, b)
    major, minor = max(mean + root, 0.0), max(mean - root, 0.0)
    return k * math.sqrt(major), k * math.sqrt(minor), 0.5 * math.atan2(2.0 * b, a - d)


def ellipse_axes_array(cov: Any, confidence: float) -> Any:
    """``ellipse_axes`` of many covariances at once: ``cov`` (N, 2, 2) -> (N, 3) rows (major, minor, angle);
    NaN rows where ``cov`` has NaN (a robot without an estimate)."""
    import numpy as np

    c = np.asarray(cov, dtype=np.float64).reshape(-1, 2, 2)
    a, b, d = c[:, 0, 0], 0.5 * (c[:, 0, 1] + c[:, 1, 0]), c[:, 1, 1]
    k = math.sqrt(-2.0 * math.log(1.0 - confidence))
    mean, root = (a + d) / 2.0, np.hypot((a - d) / 2.0, b)
    out = np.empty((c.shape[0], 3))
    out[:, 0] = k * np.sqrt(np.maximum(mean + root, 0.0))
    out[:, 1] = k * np.sqrt(np.maximum(mean - root, 0.0))
    out[:, 2] = 0.5 * np.arctan2(2.0 * b, a - d)
    return out
