"""The run recording ``recording.mcap`` (docs/outputs.md, "recording.mcap"): a crash-safe writer and a tolerant
reader.

Theory of operation. ``McapRecorder`` writes an *unchunked* MCAP file: every record goes to the file as it is
made, and after each step the file object is flushed (and, with ``fsync=True``, synced to the disk). A run
killed with SIGKILL therefore leaves the header, the channels, ``/meta`` and every step whose
``write_step`` returned; what is missing is only the summary and the footer that ``close`` appends. Unchunked
files need no ``Writer.flush`` (absent from older ``mcap`` 1.x releases); the price is that the finished file
has no chunk index, so Foxglove and ``mcap.reader.make_reader`` fall back to reading it linearly.

Channels (JSON with ``jsonschema`` schemas, except the telemetry bytes); every message of step k has
log_time = publish_time = k * dt in ns, sequence = k, and carries ``step``, ``t_s`` (= k * dt) and the wall
clock ``wall_time_s`` (UNIX seconds) at which it was recorded:

=================== ================================================================================
``/meta``           once, first: format tag, version, dt_s, the caller's scenario meta
``/sim/truth``      true positions after the step, ``positions: [{x, y}, ...]`` in robot order (m)
``/sim/measured``   the noisy measurements the robots were given at the step
``/sim/targets``    task targets c_i(k)
``/sim/edges``      enforced tree edges ``[{i, j}, ...]``
``/sim/commands``   applied ``u`` and nominal ``u_nom`` (m/s), per-robot diagnostics, ``missing`` ids
``/scene``          ``foxglove.SceneUpdate``: robots as spheres coloured by subgroup, targets, obstacles,
                    tree edges as a line list (frame ``world``); ``scene=False`` leaves it out
``/telemetry/step`` the exact msgpack ``StepTelemetry`` bytes published that step (encoding ``msgpack``, no
                    schema), so ``replay`` republishes a byte-identical stream
``/sim/metrics``    every number of ``StepMetrics``, ``lambda2_groups``, the collision lists and every
                    ``StepExtras`` field; written LAST, so it marks the step as complete
=================== ================================================================================

Non-finite floats (an empty margin is +inf, a lambda2 of fewer than two robots is nan) are written as JSON
null and read back as nan. ``read_recording`` (and ``read_steps``, ``read_telemetry``) scan the file with the
``mcap`` streaming reader over a stream that refuses short reads, so a file cut anywhere yields exactly the
steps whose ``/sim/metrics`` record is whole; a closed file is read the same way through to its footer.
Anything else that does not parse (bad magic, garbage inside a record) is a ``RecordingError``.

Kept out: the run-directory files (``rundir``), republishing (``replay``), any transport.

Why one module past 400 lines: the writer and the reader of one file format are kept together so that they agree
(the reader's tests write with the writer).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Final, TypedDict

import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Footer, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

from sim_server.metrics import StepMetrics
from sim_server.rundir import OLD_CSV_COLUMNS, StepExtras
from sim_server.scenario import Scenario, group_of

if TYPE_CHECKING:
    from sim_server.server import StepRecord

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "RECORDING_NAME",
    "STEP_TOPICS",
    "McapRecorder",
    "RecordedStep",
    "Recording",
    "RecordingError",
    "read_recording",
    "read_steps",
    "read_telemetry",
    "recording_path",
    "scenario_meta",
]

F = NDArray[np.float64]

RECORDING_NAME: Final = "recording.mcap"
FORMAT: Final = "declct.recording"
FORMAT_VERSION: Final = 1

TOPIC_META: Final = "/meta"
TOPIC_TRUTH: Final = "/sim/truth"
TOPIC_MEASURED: Final = "/sim/measured"
TOPIC_TARGETS: Final = "/sim/targets"
TOPIC_EDGES: Final = "/sim/edges"
TOPIC_COMMANDS: Final = "/sim/commands"
TOPIC_METRICS: Final = "/sim/metrics"
TOPIC_SCENE: Final = "/scene"
TOPIC_TELEMETRY: Final = "/telemetry/step"
STEP_TOPICS: Final = (TOPIC_TRUTH, TOPIC_MEASURED, TOPIC_TARGETS, TOPIC_EDGES, TOPIC_COMMANDS, TOPIC_METRICS)
"""The JSON channels every step has, in write order; ``/sim/metrics`` last."""

_MAX_STEP: Final = 2**32 - 1  # MCAP's message sequence is a uint32
_PAIR_FIELDS: Final = {"collision_pairs": ("i", "j"), "obstacle_hits": ("robot", "obstacle")}
_PALETTE: Final = ((0.85, 0.15, 0.75), (0.15, 0.4, 0.95), (0.1, 0.65, 0.3), (0.95, 0.55, 0.1),
                   (0.55, 0.3, 0.85), (0.1, 0.7, 0.75), (0.8, 0.2, 0.2), (0.45, 0.45, 0.45))
"""Subgroup colours (r, g, b): magenta and blue first, as in the paper's figures."""


class RecordingError(ValueError):
    """The file is missing, is not an MCAP recording, or is corrupt (a cut-off tail is not an error)."""


# ---------------------------------------------------------------------------------------------- JSON


def _plain(v: Any) -> Any:
    """Plain JSON values: numpy scalars and arrays to Python, non-finite floats to None, keys to str."""
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return _plain(v.item())
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, Path):
        return str(v)
    return v


def _dumps(obj: Mapping[str, Any]) -> bytes:
    return json.dumps(_plain(obj), allow_nan=False, separators=(",", ":")).encode("utf-8")


def _points(rows: F) -> list[dict[str, float]]:
    return [{"x": float(x), "y": float(y)} for x, y in rows]


def _num(v: object) -> float:
    """A JSON number back to float; null (a non-finite value on the way in) is nan."""
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TypeError(f"expected a number, got {type(v).__name__}")
    return float(v)


def _rows_of(points: object) -> F:
    if not isinstance(points, list):
        raise TypeError("positions must be a list")
    return np.array([[_num(p["x"]), _num(p["y"])] for p in points], dtype=np.float64).reshape(-1, 2)


# ---------------------------------------------------------------------------------------------- schemas

_NUMBER: Final = {"type": "number"}
_INTEGER: Final = {"type": "integer"}
_STAMP: Final = {"step": _INTEGER, "t_s": _NUMBER, "wall_time_s": _NUMBER}


def _object(title: str | None, props: Mapping[str, object], required: Sequence[str] | None = None) -> dict[str, object]:
    out: dict[str, object] = {"type": "object", "properties": dict(props)}
    if title is not None:
        out = {"title": title, **out}
    out["required"] = list(props) if required is None else list(required)
    return out


def _array(items: object) -> dict[str, object]:
    return {"type": "array", "items": items}


_POINT2: Final = _object("declct.Point2", {"x": _NUMBER, "y": _NUMBER})
_POSITIONS_SCHEMA: Final = _object("declct.Positions", {**_STAMP, "frame_id": {"type": "string"},
                                                        "positions": _array(_POINT2)})
_EDGES_SCHEMA: Final = _object("declct.Edges", {**_STAMP, "edges": _array(_object(None, {"i": _INTEGER,
                                                                                           "j": _INTEGER}))})
_COMMANDS_SCHEMA: Final = _object("declct.Commands", {
    **_STAMP, "u": _array(_POINT2), "u_nom": _array(_POINT2),
    "diagnostics": _array(_object(None, {"rid": _INTEGER, "values": {"type": "object"}})),
    "missing": _array(_INTEGER)})
_META_SCHEMA: Final = _object("declct.Meta", {"format": {"type": "string"}, "version": _INTEGER, "dt_s": _NUMBER,
                                              "wall_time_s": _NUMBER, "scenario": {"type": "object"}})


def _scalar_fields(cls: type) -> list[tuple[str, str]]:
    """(name, "int" | "float") of the dataclass fields annotated int or float (annotations are strings)."""
    out = []
    for f in dataclasses.fields(cls):
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        if kind in ("int", "float"):
            out.append((f.name, kind))
    return out


_METRIC_SCALARS: Final = _scalar_fields(StepMetrics)
_EXTRA_SCALARS: Final = _scalar_fields(StepExtras)
_METRICS_SCHEMA: Final = _object("declct.Metrics", {
    **_STAMP,
    **{name: (_INTEGER if kind == "int" else _NUMBER) for name, kind in _METRIC_SCALARS + _EXTRA_SCALARS},
    "lambda2_groups": _array(_NUMBER),
    **{name: _array(_object(None, {a: _INTEGER, b: _INTEGER})) for name, (a, b) in _PAIR_FIELDS.items()}})


def _scene_schema() -> dict[str, object]:
    """The part of the public ``foxglove.SceneUpdate`` JSON schema these messages use (same names and types;
    like the public schema it requires nothing: Foxglove fills omitted fields, e.g. empty primitive lists)."""

    def obj(title: str | None, props: Mapping[str, object]) -> dict[str, object]:
        return _object(title, props, required=())

    vec3 = obj("foxglove.Vector3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
    quat = obj("foxglove.Quaternion", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER, "w": _NUMBER})
    color = obj("foxglove.Color", {"r": _NUMBER, "g": _NUMBER, "b": _NUMBER, "a": _NUMBER})
    stamp = obj("time", {"sec": _INTEGER, "nsec": _INTEGER})
    duration = obj("duration", {"sec": _INTEGER, "nsec": _INTEGER})
    pose = obj("foxglove.Pose", {"position": vec3, "orientation": quat})
    sphere = obj("foxglove.SpherePrimitive", {"pose": pose, "size": vec3, "color": color})
    point3 = obj("foxglove.Point3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
    line = obj("foxglove.LinePrimitive", {
        "type": _INTEGER, "pose": pose, "thickness": _NUMBER, "scale_invariant": {"type": "boolean"},
        "points": _array(point3), "color": color, "colors": _array(color), "indices": _array(_INTEGER)})
    entity = obj("foxglove.SceneEntity", {
        "timestamp": stamp, "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": duration,
        "frame_locked": {"type": "boolean"}, "spheres": _array(sphere), "lines": _array(line)})
    deletion = obj("foxglove.SceneEntityDeletion", {"timestamp": stamp, "type": _INTEGER, "id": {"type": "string"}})
    return obj("foxglove.SceneUpdate", {"deletions": _array(deletion), "entities": _array(entity)})


# ---------------------------------------------------------------------------------------------- writer


def scenario_meta(scenario: Scenario, seed: int, method: str) -> dict[str, object]:
    """The standard ``scenario_meta`` of a run: what ``/meta`` and the scene need (dt_s, groups, obstacles)."""
    return {
        "scenario": scenario.name, "method": method, "seed": int(seed), "n_robots": scenario.n_robots,
        "dt_s": scenario.world.dt_s, "groups": [int(g) for g in group_of(scenario)],
        "group_names": [g.name for g in scenario.groups], "group_tasks": [g.task for g in scenario.groups],
        "robot_diameter_m": scenario.world.robot_diameter_m,
        "obstacle_radius_m": scenario.world.obstacle_radius_m,
        "obstacles": [list(o) for o in scenario.world.obstacles], "range_m": scenario.radio.range_m,
    }


def _positive(meta: Mapping[str, object], key: str, default: float | None = None) -> float:
    v = meta.get(key, default)
    if v is None:
        raise ValueError(f"scenario_meta[{key!r}]: required (a positive number), missing")
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise ValueError(f"scenario_meta[{key!r}]: must be a positive number, got {v!r}")
    return float(v)


def _rows(a: object, name: str, n: int | None) -> F:
    out = np.asarray(a, dtype=np.float64)
    if out.ndim != 2 or out.shape[1] != 2 or (n is not None and out.shape[0] != n):
        want = "(N, 2)" if n is None else f"({n}, 2)"
        raise ValueError(f"StepRecord.{name} must have shape {want}, got {out.shape}")
    return out


class McapRecorder:
    """Writes ``recording.mcap`` step by step; see the module docstring for the channels and crash safety.

    ``scenario_meta`` must hold ``dt_s`` (the step period in s); ``groups`` (subgroup per robot),
    ``robot_diameter_m``, ``obstacles`` ([x, y] centres) and ``obstacle_radius_m`` are used for ``/scene``
    when present (``scenario_meta(scenario, seed, method)`` builds them all). ``fsync=True`` also syncs the
    file to the disk after every step (survives a power cut, not only a killed process).
    """

    def __init__(self, path: Path | str, scenario_meta: Mapping[str, object], *, scene: bool = True,
                 fsync: bool = False) -> None:
        self.path = Path(path)
        self.dt_s = _positive(scenario_meta, "dt_s")  # the step period: it sets the recording's time axis
        self._dt_ns = round(self.dt_s * 1e9)
        self._meta = _plain(dict(scenario_meta))
        meta_doc = _dumps({"format": FORMAT, "version": FORMAT_VERSION, "dt_s": self.dt_s, "wall_time_s": time.time(),
                           "scenario": self._meta})  # fails here, before the file exists, if not JSON-able
        self._scene = scene
        self._fsync = fsync
        groups = scenario_meta.get("groups")
        if groups is not None and not (isinstance(groups, Sequence) and all(
                isinstance(g, int | np.integer) and not isinstance(g, bool) and g >= 0 for g in groups)):
            raise ValueError(f"scenario_meta['groups']: must be a list of subgroup indices >= 0, got {groups!r}")
        self._groups = None if groups is None else [int(g) for g in groups]
        self._diameter_m = _positive(scenario_meta, "robot_diameter_m", 0.05)
        self._obstacle_r_m = _positive(scenario_meta, "obstacle_radius_m", 0.2)
        obstacles = np.asarray(scenario_meta.get("obstacles", ()), dtype=np.float64)
        if obstacles.size and (obstacles.ndim != 2 or obstacles.shape[1] != 2):
            raise ValueError(f"scenario_meta['obstacles']: must be a list of [x, y], got shape {obstacles.shape}")
        self._obstacles = obstacles.reshape(-1, 2)
        self._last_step = -1
        self._n: int | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: io.BufferedWriter | None = open(self.path, "wb")  # noqa: SIM115 (closed by close())
        try:
            self._writer = Writer(self._file, use_chunking=False, compression=CompressionType.NONE)
            self._writer.start(profile="", library=f"declct-swarm {FORMAT}/{FORMAT_VERSION}")
            self._channels = self._register()
            self._add(TOPIC_META, 0, meta_doc)
            self._writer.add_metadata("run", {k: json.dumps(v) for k, v in self._meta.items()})
            self._sync()
        except BaseException:
            self._file.close()
            self._file = None
            raise

    def _register(self) -> dict[str, int]:
        w = self._writer

        def schema(s: Mapping[str, object]) -> int:
            return int(w.register_schema(name=str(s["title"]), encoding="jsonschema",
                                         data=json.dumps(s).encode("utf-8")))

        positions = schema(_POSITIONS_SCHEMA)
        ids = {TOPIC_META: schema(_META_SCHEMA), TOPIC_TRUTH: positions, TOPIC_MEASURED: positions,
               TOPIC_TARGETS: positions, TOPIC_EDGES: schema(_EDGES_SCHEMA),
               TOPIC_COMMANDS: schema(_COMMANDS_SCHEMA), TOPIC_METRICS: schema(_METRICS_SCHEMA)}
        if self._scene:
            ids[TOPIC_SCENE] = schema(_scene_schema())
        channels = {topic: int(w.register_channel(topic=topic, message_encoding="json", schema_id=sid))
                    for topic, sid in ids.items()}
        channels[TOPIC_TELEMETRY] = int(w.register_channel(topic=TOPIC_TELEMETRY, message_encoding="msgpack",
                                                           schema_id=0))
        return channels

    def _put(self, topic: str, step: int, obj: Mapping[str, Any]) -> None:
        self._add(topic, step, _dumps(obj))

    def _add(self, topic: str, step: int, data: bytes) -> None:
        t_ns = step * self._dt_ns
        self._writer.add_message(channel_id=self._channels[topic], log_time=t_ns, data=data, publish_time=t_ns,
                                 sequence=step)

    def _sync(self) -> None:
        assert self._file is not None
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def write_step(self, rec: StepRecord, telemetry_payload: bytes | None = None) -> None:
        """Append step ``rec.step`` on every channel and flush; on return the step survives a kill."""
        if self._file is None:
            raise ValueError(f"{self.path}: the recording is closed")
        k = int(rec.step)
        if not self._last_step < k <= _MAX_STEP:
            raise ValueError(f"StepRecord.step must increase (last {self._last_step}) and fit 32 bits, got {k}")
        truth = _rows(rec.truth_after, "truth_after", self._n)
        n = truth.shape[0]
        if self._groups is not None and len(self._groups) != n:
            raise ValueError(f"scenario_meta['groups'] has {len(self._groups)} entries, the step has {n} robots")
        measured, targets = _rows(rec.measured, "measured", n), _rows(rec.targets, "targets", n)
        u, u_nom = _rows(rec.u, "u", n), _rows(rec.u_nom, "u_nom", n)
        edges = [(int(i), int(j)) for i, j in rec.edges]
        stamp = {"step": k, "t_s": k * self.dt_s, "wall_time_s": time.time()}
        for topic, rows in ((TOPIC_TRUTH, truth), (TOPIC_MEASURED, measured), (TOPIC_TARGETS, targets)):
            self._put(topic, k, {**stamp, "frame_id": "world", "positions": _points(rows)})
        self._put(TOPIC_EDGES, k, {**stamp, "edges": [{"i": i, "j": j} for i, j in edges]})
        self._put(TOPIC_COMMANDS, k, {
            **stamp, "u": _points(u), "u_nom": _points(u_nom),
            "diagnostics": [{"rid": int(r), "values": dict(d)} for r, d in sorted(rec.diags.items())],
            "missing": [int(r) for r in rec.missing]})
        if self._scene:
            self._put(TOPIC_SCENE, k, self._scene_update(k, truth, targets, edges))
        if telemetry_payload is not None:
            self._add(TOPIC_TELEMETRY, k, bytes(telemetry_payload))
        self._put(TOPIC_METRICS, k, {**stamp, **_metrics_json(rec.metrics, rec.extras)})
        self._sync()
        self._last_step, self._n = k, n

    def _scene_update(self, k: int, truth: F, targets: F, edges: list[tuple[int, int]]) -> dict[str, object]:
        """Robots (spheres, subgroup colours), their targets (faint), obstacles (grey discs) and the enforced
        tree (a line list), in frame ``world`` at z = 0; coordinates rounded to 1 um (for viewing only)."""
        t_ns = k * self._dt_ns
        stamp = {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}
        groups = self._groups or [0] * truth.shape[0]
        identity = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}

        def color(g: int, a: float) -> dict[str, float]:
            r, gr, b = _PALETTE[g % len(_PALETTE)]
            return {"r": r, "g": gr, "b": b, "a": a}

        def xyz(x: float, y: float) -> dict[str, float]:
            return {"x": round(float(x), 6), "y": round(float(y), 6), "z": 0.0}

        def sphere(x: float, y: float, dx: float, dz: float, c: dict[str, float]) -> dict[str, object]:
            return {"pose": {"position": xyz(x, y), "orientation": identity}, "size": {"x": dx, "y": dx, "z": dz},
                    "color": c}

        def entity(eid: str, kind: str, primitives: list[dict[str, object]]) -> dict[str, object]:
            return {"timestamp": stamp, "frame_id": "world", "id": eid, "lifetime": {"sec": 0, "nsec": 0},
                    "frame_locked": False, kind: primitives}

        d = self._diameter_m
        robots = [sphere(x, y, d, d, color(g, 1.0)) for (x, y), g in zip(truth, groups, strict=True)]
        goals = [sphere(x, y, 0.6 * d, 0.6 * d, color(g, 0.3)) for (x, y), g in zip(targets, groups, strict=True)]
        grey = {"r": 0.5, "g": 0.5, "b": 0.5, "a": 0.5}
        obstacles = [sphere(x, y, 2 * self._obstacle_r_m, 0.01, grey) for x, y in self._obstacles]
        points = [xyz(truth[a, 0], truth[a, 1]) for e in edges for a in e]
        tree = [{"type": 2, "pose": {"position": xyz(0.0, 0.0), "orientation": identity}, "thickness": 0.004,
                 "scale_invariant": False, "points": points, "color": {"r": 0.1, "g": 0.1, "b": 0.1, "a": 0.9}}]
        return {"deletions": [], "entities": [entity("robots", "spheres", robots), entity("targets", "spheres", goals),
                                              entity("obstacles", "spheres", obstacles),
                                              entity("tree", "lines", tree if points else [])]}

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        if self._file is None:
            return
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]  # mcap leaves finish() unannotated
            self._sync()
        finally:
            self._file.close()
            self._file = None

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _metrics_json(m: StepMetrics, extras: StepExtras) -> dict[str, object]:
    out: dict[str, object] = {name: getattr(m, name) for name, _ in _METRIC_SCALARS}
    out["lambda2_groups"] = list(m.lambda2_groups)
    for name, (a, b) in _PAIR_FIELDS.items():
        out[name] = [{a: int(p), b: int(q)} for p, q in getattr(m, name)]
    out.update({name: getattr(extras, name) for name, _ in _EXTRA_SCALARS})
    return out


# ---------------------------------------------------------------------------------------------- reader


class RecordedStep(TypedDict):
    """One complete step read back. Arrays are (N, 2) float64 in robot order; non-finite metrics are nan."""

    step: int
    t_s: float
    wall_time_s: float
    truth: F
    measured: F
    targets: F
    edges: list[tuple[int, int]]
    u: F
    u_nom: F
    diags: dict[int, dict[str, float | int]]
    missing: tuple[int, ...]
    metrics: dict[str, Any]
    telemetry: bytes | None


@dataclass(frozen=True)
class Recording:
    """What a recording holds. ``finished``: the footer was read (``close`` ran); else the file was cut off
    (a killed run) and ``steps`` are the complete ones before the cut. ``meta``: the caller's scenario meta."""

    path: Path
    meta: dict[str, Any]
    dt_s: float | None
    steps: list[RecordedStep]
    finished: bool


class _Truncated(Exception):
    """The file ended inside a record (or where a record was due)."""


class _ExactReader(io.BufferedReader):
    """A buffered file reader whose ``read(n)`` returns n bytes or raises ``_Truncated``.

    The mcap streaming reader takes short reads at face value (a cut-off message would come back with cut-off
    data); this makes every cut-off record an error at the exact point of the cut.
    """

    def read(self, size: int | None = -1, /) -> bytes:
        data = super().read(size)
        if size is not None and size > 0 and len(data) < size:
            raise _Truncated(self.tell())
        return data


def recording_path(path: Path | str) -> Path:
    """``path`` itself, or ``path/recording.mcap`` when ``path`` is a run directory."""
    p = Path(path)
    return p / RECORDING_NAME if p.is_dir() else p


def _metrics_of(d: Mapping[str, Any]) -> dict[str, Any]:
    d = {OLD_CSV_COLUMNS.get(k, k): v for k, v in d.items()}  # an older recording's names (messages_dropped)
    out: dict[str, Any] = {}
    for name, kind in _METRIC_SCALARS + _EXTRA_SCALARS:
        v = d[name]
        out[name] = int(v) if kind == "int" else _num(v)
    out["lambda2_groups"] = [_num(v) for v in d["lambda2_groups"]]
    for name, (a, b) in _PAIR_FIELDS.items():
        out[name] = [(int(p[a]), int(p[b])) for p in d[name]]
    return out


def _step_of(k: int, parts: Mapping[str, Any]) -> RecordedStep:
    cmds, metrics = parts[TOPIC_COMMANDS], parts[TOPIC_METRICS]
    return RecordedStep(
        step=k, t_s=_num(metrics["t_s"]), wall_time_s=_num(metrics["wall_time_s"]),
        truth=_rows_of(parts[TOPIC_TRUTH]["positions"]), measured=_rows_of(parts[TOPIC_MEASURED]["positions"]),
        targets=_rows_of(parts[TOPIC_TARGETS]["positions"]),
        edges=[(int(e["i"]), int(e["j"])) for e in parts[TOPIC_EDGES]["edges"]],
        u=_rows_of(cmds["u"]), u_nom=_rows_of(cmds["u_nom"]),
        diags={int(d["rid"]): dict(d["values"]) for d in cmds["diagnostics"]},
        missing=tuple(int(r) for r in cmds["missing"]), metrics=_metrics_of(metrics),
        telemetry=parts.get(TOPIC_TELEMETRY))


def read_recording(path: Path | str) -> Recording:
    """Read a recording (closed, or cut off by a kill) through its last complete step.

    ``path``: the ``.mcap`` file or a run directory holding ``recording.mcap``. Raises ``RecordingError``
    if the file is missing, is not MCAP, or holds something that does not parse.
    """
    p = recording_path(path)
    try:
        raw = io.FileIO(p, "rb")
    except OSError as exc:
        raise RecordingError(f"{p}: cannot open the recording ({exc.strerror or exc})") from None
    topics: dict[int, str] = {}
    meta: dict[str, Any] = {}
    dt_s: float | None = None
    partial: dict[int, dict[str, Any]] = {}
    steps: list[RecordedStep] = []
    finished = False
    with _ExactReader(raw) as stream:
        records = StreamReader(stream, skip_magic=False).records
        try:
            for record in records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = topics.get(record.channel_id)
                    if topic is None:
                        raise RecordingError(f"{p}: message on unknown channel {record.channel_id}; file is corrupt")
                    if topic == TOPIC_TELEMETRY:
                        partial.setdefault(int(record.sequence), {})[topic] = bytes(record.data)
                    elif topic == TOPIC_META:
                        doc = json.loads(record.data)
                        meta, dt_s = dict(doc.get("scenario", {})), _num(doc.get("dt_s"))
                        dt_s = dt_s if math.isfinite(dt_s) else None
                    elif topic in STEP_TOPICS:
                        doc = json.loads(record.data)
                        k = int(doc["step"])
                        parts = partial.setdefault(k, {})
                        parts[topic] = doc
                        if topic == TOPIC_METRICS and all(t in parts for t in STEP_TOPICS):
                            steps.append(_step_of(k, partial.pop(k)))
                elif isinstance(record, Footer):
                    finished = True
        except (_Truncated, EndOfFile):
            if stream.tell() <= 8 and not topics:
                raise RecordingError(f"{p}: too short to be an MCAP recording ({stream.tell()} bytes)") from None
        except RecordingError:
            raise
        except McapError as exc:
            raise RecordingError(f"{p}: not a readable MCAP recording ({exc})") from None
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(f"{p}: corrupt record near byte {stream.tell()} ({type(exc).__name__}: {exc})") \
                from None
    return Recording(path=p, meta=meta, dt_s=dt_s, steps=steps, finished=finished)


def read_steps(path: Path | str) -> list[RecordedStep]:
    """Every complete step of a recording, in order (see ``read_recording``)."""
    return read_recording(path).steps


def read_telemetry(path: Path | str) -> list[bytes]:
    """The recorded ``StepTelemetry`` payloads of the complete steps, in order, byte for byte."""
    return [s["telemetry"] for s in read_recording(path).steps if s["telemetry"] is not None]
