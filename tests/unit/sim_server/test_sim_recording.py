"""recording.mcap: every step on every channel (read back with the mcap library's own reader), the schemas the
messages claim, and crash safety: copies cut at many byte offsets and a writer killed with SIGKILL keep
exactly the steps that were flushed."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from sim_server.metrics import MetricSpec, evaluate
from sim_server.recording import (
    STEP_TOPICS,
    McapRecorder,
    RecordingError,
    read_recording,
    read_steps,
    read_telemetry,
    scenario_meta,
)
from sim_server.rundir import StepExtras
from sim_server.scenario import group_of, load_scenario
from sim_server.server import StepRecord
from sim_server.world import World
from transport import codec
from transport.messages import StepTelemetry

STEPS = 10
DT_NS = 33_000_000  # small8: dt_s = 0.033
ALL_TOPICS = {"/meta", *STEP_TOPICS, "/scene", "/telemetry/step"}
PER_STEP_TOPICS = ALL_TOPICS - {"/meta"}


def simulate(steps: int, seed: int) -> list[tuple[StepRecord, bytes]]:
    """Steps of small8 under random commands: a random tree, one robot missing at step 3, one frozen from 6."""
    s = load_scenario("small8")
    world, spec, rng = World(s, seed), MetricSpec.from_scenario(s), np.random.default_rng(seed)
    n = world.n_robots
    out = []
    for k in range(steps):
        if k == 6:
            world.freeze(5)
        obs = world.observe()
        before = world.positions
        u_nom = rng.uniform(-0.5, 0.5, (n, 2))
        u = u_nom + rng.normal(0.0, 0.05, (n, 2))
        missing = (3,) if k == 3 else ()
        u[list(missing)] = 0.0
        edges = tuple(sorted((int(rng.integers(0, i)), i) for i in range(1, n)))
        diags: dict[int, dict[str, float | int]] = {
            rid: {"admm_iterations": int(rng.integers(1, 30)), "tree_rounds": int(rng.integers(1, 5)),
                  "residual": float(rng.random()), "infeasible": 0}
            for rid in range(n) if rid not in missing}
        world.advance(u)
        after = world.positions
        m = evaluate(spec, k, after, obs.targets, u, u_nom, world.live)
        extras = StepExtras(tree_edges=len(edges), admm_iterations_max=max(int(d["admm_iterations"])
                                                                          for d in diags.values()),
                            tree_rounds=max(int(d["tree_rounds"]) for d in diags.values()),
                            step_wall_s=float(rng.uniform(1e-3, 1e-2)), missing_commands=len(missing))
        rec = StepRecord(k, before, after, obs.measured, obs.targets, u, u_nom, m, extras, edges, diags, missing)
        tel = StepTelemetry(step=k, truth=after, measured=obs.measured, groups=tuple(int(g) for g in world.group),
                            edges=edges, targets=obs.targets, metrics={"lambda2": float(m.lambda2)})
        out.append((rec, codec.encode(tel)))
    return out


def meta(seed: int) -> dict[str, object]:
    return scenario_meta(load_scenario("small8"), seed, "test")


def record(path: Path, steps: list[tuple[StepRecord, bytes]], seed: int, **kw: Any) -> list[int]:
    """Record ``steps``; returns the file size after each step's write_step returned (what a kill keeps)."""
    ends = []
    with McapRecorder(path, meta(seed), **kw) as rec:
        for r, payload in steps:
            rec.write_step(r, payload)
            ends.append(os.path.getsize(path))
    return ends


def conforms(doc: object, schema: Mapping[str, Any], where: str = "$") -> list[str]:
    """A small JSON-schema check (type, properties, required, items): the errors, empty if ``doc`` conforms."""
    kind = schema.get("type")
    checks = {"object": lambda v: isinstance(v, dict), "array": lambda v: isinstance(v, list),
              "string": lambda v: isinstance(v, str), "boolean": lambda v: isinstance(v, bool),
              "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
              "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool)}
    if kind is not None and not checks[kind](doc):
        return [f"{where}: expected {kind}, got {type(doc).__name__}"]
    errors = []
    if isinstance(doc, dict):
        errors += [f"{where}: missing {r}" for r in schema.get("required", []) if r not in doc]
        for name, sub in schema.get("properties", {}).items():
            if name in doc:
                errors += conforms(doc[name], sub, f"{where}.{name}")
        errors += [f"{where}: {name} is not in the schema" for name in doc
                   if "properties" in schema and schema["properties"] and name not in schema["properties"]]
    if isinstance(doc, list) and "items" in schema:
        for i, item in enumerate(doc):
            errors += conforms(item, schema["items"], f"{where}[{i}]")
    return errors


def xy(points: list[dict[str, float]]) -> np.ndarray:
    return np.array([[p["x"], p["y"]] for p in points]).reshape(-1, 2)


@pytest.fixture(scope="module", params=[0, 7], ids=lambda s: f"seed{s}")
def recorded(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    seed = int(request.param)
    steps = simulate(STEPS, seed)
    path = tmp_path_factory.mktemp(f"rec{seed}") / "recording.mcap"
    ends = record(path, steps, seed)
    return {"seed": seed, "steps": steps, "path": path, "ends": ends}


# ---------------------------------------------------------------------------------------------- the closed file


def test_every_step_is_on_every_channel_with_the_values_written(recorded: dict[str, Any]) -> None:
    by_topic: dict[str, list[Any]] = defaultdict(list)
    with open(recorded["path"], "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            by_topic[channel.topic].append((schema, channel, message))
        summary = reader.get_summary()
    assert set(by_topic) == ALL_TOPICS
    assert len(by_topic["/meta"]) == 1
    for topic in PER_STEP_TOPICS:
        assert [m.sequence for _, _, m in by_topic[topic]] == list(range(STEPS)), topic
        assert [m.log_time for _, _, m in by_topic[topic]] == [k * DT_NS for k in range(STEPS)], topic
        assert [m.publish_time for _, _, m in by_topic[topic]] == [k * DT_NS for k in range(STEPS)], topic
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 1 + STEPS * len(PER_STEP_TOPICS)

    def doc(topic: str, k: int) -> Any:
        return json.loads(by_topic[topic][k][2].data)

    for k, (rec, payload) in enumerate(recorded["steps"]):
        np.testing.assert_allclose(xy(doc("/sim/truth", k)["positions"]), rec.truth_after, rtol=1e-12, atol=0)
        np.testing.assert_allclose(xy(doc("/sim/measured", k)["positions"]), rec.measured, rtol=1e-12, atol=0)
        np.testing.assert_allclose(xy(doc("/sim/targets", k)["positions"]), rec.targets, rtol=1e-12, atol=0)
        assert [(e["i"], e["j"]) for e in doc("/sim/edges", k)["edges"]] == list(rec.edges)
        cmds = doc("/sim/commands", k)
        np.testing.assert_allclose(xy(cmds["u"]), rec.u, rtol=1e-12, atol=0)
        np.testing.assert_allclose(xy(cmds["u_nom"]), rec.u_nom, rtol=1e-12, atol=0)
        assert {d["rid"]: d["values"] for d in cmds["diagnostics"]} == rec.diags
        assert tuple(cmds["missing"]) == rec.missing
        metrics = doc("/sim/metrics", k)
        for field in dataclasses.fields(rec.metrics):
            value = getattr(rec.metrics, field.name)
            if isinstance(value, int | float):
                assert metrics[field.name] == pytest.approx(value, rel=1e-12, abs=0), field.name
        assert metrics["lambda2_groups"] == pytest.approx(list(rec.metrics.lambda2_groups), rel=1e-12)
        assert [(p["i"], p["j"]) for p in metrics["collision_pairs"]] == list(rec.metrics.collision_pairs)
        for field in dataclasses.fields(rec.extras):
            assert metrics[field.name] == getattr(rec.extras, field.name), field.name
        for topic in ("/sim/truth", "/sim/commands", "/sim/metrics"):
            d = doc(topic, k)
            assert d["step"] == k and d["t_s"] == pytest.approx(k * 0.033) and d["wall_time_s"] > 1.6e9
        assert by_topic["/telemetry/step"][k][2].data == payload
        assert codec.decode(by_topic["/telemetry/step"][k][2].data, StepTelemetry).step == k


def test_channels_declare_encodings_and_messages_match_their_schemas(recorded: dict[str, Any]) -> None:
    with open(recorded["path"], "rb") as f:
        messages = list(make_reader(f).iter_messages())
    for schema, channel, message in messages:
        if channel.topic == "/telemetry/step":
            assert channel.message_encoding == "msgpack" and schema is None
            continue
        assert channel.message_encoding == "json"
        assert schema is not None and schema.encoding == "jsonschema"
        assert conforms(json.loads(message.data), json.loads(schema.data)) == [], channel.topic
    names = {c.topic: s.name for s, c, _ in messages if s is not None}
    assert names["/scene"] == "foxglove.SceneUpdate"


def test_meta_holds_the_scenario_and_the_step_period(recorded: dict[str, Any]) -> None:
    with open(recorded["path"], "rb") as f:
        [(_, _, message)] = list(make_reader(f).iter_messages(topics=["/meta"]))
    doc = json.loads(message.data)
    assert doc["dt_s"] == 0.033 and doc["format"] == "declct.recording" and doc["version"] == 1
    s = load_scenario("small8")
    assert doc["scenario"]["groups"] == [int(g) for g in group_of(s)]
    assert doc["scenario"]["seed"] == recorded["seed"] and doc["scenario"]["scenario"] == "small8"


def test_scene_draws_robots_at_the_truth_coloured_by_subgroup_and_the_tree(recorded: dict[str, Any]) -> None:
    with open(recorded["path"], "rb") as f:
        scenes = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/scene"])]
    groups = [int(g) for g in group_of(load_scenario("small8"))]
    for (rec, _), scene in zip(recorded["steps"], scenes, strict=True):
        entities = {e["id"]: e for e in scene["entities"]}
        robots = entities["robots"]["spheres"]
        pos = np.array([[s["pose"]["position"]["x"], s["pose"]["position"]["y"]] for s in robots])
        np.testing.assert_allclose(pos, rec.truth_after, atol=1e-6)
        colours = [tuple(s["color"][c] for c in "rgb") for s in robots]
        assert len({c for c, g in zip(colours, groups, strict=True) if g == 0}) == 1
        assert len(set(colours)) == len(set(groups))
        [line] = entities["tree"]["lines"]
        assert line["type"] == 2 and len(line["points"]) == 2 * len(rec.edges)
        assert len(entities["obstacles"]["spheres"]) == 1


def test_read_steps_returns_what_was_written(recorded: dict[str, Any]) -> None:
    got = read_recording(recorded["path"])
    assert got.finished and got.dt_s == 0.033 and got.meta["n_robots"] == 8
    assert [s["step"] for s in got.steps] == list(range(STEPS))
    for s, (rec, payload) in zip(got.steps, recorded["steps"], strict=True):
        assert np.array_equal(s["truth"], rec.truth_after) and np.array_equal(s["measured"], rec.measured)
        assert np.array_equal(s["targets"], rec.targets) and np.array_equal(s["u"], rec.u)
        assert np.array_equal(s["u_nom"], rec.u_nom)
        assert s["edges"] == list(rec.edges) and s["missing"] == rec.missing and s["diags"] == rec.diags
        assert s["metrics"]["lambda2"] == rec.metrics.lambda2
        assert s["metrics"]["safety_margin"] == rec.metrics.safety_margin
        assert s["metrics"]["collisions"] == rec.metrics.collisions
        assert s["metrics"]["step_wall_s"] == rec.extras.step_wall_s
        assert s["telemetry"] == payload
    assert read_telemetry(recorded["path"]) == [p for _, p in recorded["steps"]]
    assert read_recording(recorded["path"].parent).steps[-1]["step"] == STEPS - 1  # a run directory works too


# ---------------------------------------------------------------------------------------------- crash safety


def cut_offsets(ends: list[int], size: int, seed: int) -> list[int]:
    """Every offset within 24 bytes of the ends of steps 6, 7, 8 and of the footer's start, 40 random offsets
    inside step 8, and 40 anywhere after the magic."""
    rng = np.random.default_rng(seed)
    near = {o + d for o in (ends[6], ends[7], ends[8], ends[-1]) for d in range(-24, 25)}
    inside = set(rng.integers(ends[7] + 1, ends[8], 40).tolist())
    anywhere = set(rng.integers(8, size + 1, 40).tolist())
    return sorted(o for o in near | inside | anywhere if 8 <= o <= size)


def test_a_copy_cut_anywhere_keeps_exactly_the_steps_flushed_before_the_cut(recorded: dict[str, Any],
                                                                            tmp_path: Path) -> None:
    data = recorded["path"].read_bytes()
    ends: list[int] = recorded["ends"]
    truth = [rec.truth_after for rec, _ in recorded["steps"]]
    payloads = [p for _, p in recorded["steps"]]
    cut_path = tmp_path / "cut.mcap"
    for cut in cut_offsets(ends, len(data), recorded["seed"]):
        cut_path.write_bytes(data[:cut])
        got = read_recording(cut_path)
        expected = [k for k in range(STEPS) if ends[k] <= cut]
        assert [s["step"] for s in got.steps] == expected, cut
        assert got.finished == (cut == len(data)), cut
        for s in got.steps:
            assert np.array_equal(s["truth"], truth[s["step"]]), cut
        assert read_telemetry(cut_path) == payloads[: len(expected)], cut
    assert ends[7] < ends[8] < len(data)


def test_a_file_shorter_than_the_magic_or_not_mcap_is_an_error(recorded: dict[str, Any], tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(recorded["path"].read_bytes()[:5])
    with pytest.raises(RecordingError, match="too short"):
        read_steps(bad)
    bad.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(RecordingError, match="not a readable MCAP"):
        read_steps(bad)
    with pytest.raises(RecordingError, match="cannot open"):
        read_steps(tmp_path / "missing.mcap")


KILLER = """
import importlib.util, os, signal, sys
spec = importlib.util.spec_from_file_location("recording_test", sys.argv[1])
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
from sim_server.recording import McapRecorder
seed = int(sys.argv[3])
rec = McapRecorder(sys.argv[2], mod.meta(seed))
for r, payload in mod.simulate(10, seed):
    rec.write_step(r, payload)
    if r.step == 5:
        os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.parametrize("seed", [3])
def test_a_sigkilled_writer_leaves_every_step_it_finished(seed: int, tmp_path: Path) -> None:
    path = tmp_path / "recording.mcap"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", KILLER, __file__, str(path), str(seed)], env=env,
                          capture_output=True, timeout=300, check=False)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    expected = simulate(6, seed)
    got = read_recording(path)
    assert not got.finished and [s["step"] for s in got.steps] == list(range(6))
    for s, (rec, payload) in zip(got.steps, expected, strict=True):
        assert np.array_equal(s["truth"], rec.truth_after) and s["telemetry"] == payload
    # the mcap library's own streaming reader sees the same messages, then the missing footer
    seen: dict[str, int] = defaultdict(int)
    with open(path, "rb") as f, pytest.raises(McapError):
        for _, channel, _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            seen[channel.topic] += 1
    assert seen == {"/meta": 1, **{t: 6 for t in PER_STEP_TOPICS}}


# ---------------------------------------------------------------------------------------------- options, misuse


def test_without_scene_or_telemetry_the_steps_are_still_complete(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    steps = simulate(3, seed=1)
    with McapRecorder(path, meta(1), scene=False) as rec:
        for r, _ in steps:
            rec.write_step(r, None)
    with open(path, "rb") as f:
        topics = {c.topic for _, c, _ in make_reader(f).iter_messages()}
    assert topics == {"/meta", *STEP_TOPICS}
    assert [s["step"] for s in read_steps(path)] == [0, 1, 2]
    assert read_telemetry(path) == []


def test_non_finite_metrics_are_written_as_null_and_read_back_as_nan(tmp_path: Path) -> None:
    path = tmp_path / "nan.mcap"
    r, payload = simulate(1, seed=2)[0]
    r = dataclasses.replace(r, metrics=dataclasses.replace(r.metrics, safety_margin=math.inf, lambda2=math.nan))
    with McapRecorder(path, meta(2)) as rec:
        rec.write_step(r, payload)
    with open(path, "rb") as f:
        [(_, _, m)] = list(make_reader(f).iter_messages(topics=["/sim/metrics"]))
    doc = json.loads(m.data)
    assert doc["safety_margin"] is None and doc["lambda2"] is None
    [step] = read_steps(path)
    assert math.isnan(step["metrics"]["safety_margin"]) and math.isnan(step["metrics"]["lambda2"])


def test_an_old_recording_with_messages_dropped_reads_as_missing_commands(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """``/sim/metrics`` of a recording written before the rename names the count ``messages_dropped``."""
    import sim_server.recording as recording

    new_json = recording._metrics_json

    def old_json(m: Any, extras: StepExtras) -> dict[str, object]:
        doc = new_json(m, extras)
        doc["messages_dropped"] = doc.pop("missing_commands")
        return doc

    monkeypatch.setattr(recording, "_metrics_json", old_json)
    path, steps = tmp_path / "old.mcap", simulate(5, seed=3)
    record(path, steps, 3)
    with open(path, "rb") as f:
        assert all("messages_dropped" in json.loads(m.data)
                   for _, _, m in make_reader(f).iter_messages(topics=["/sim/metrics"]))
    got = [s["metrics"]["missing_commands"] for s in read_steps(path)]
    assert got == [r.extras.missing_commands for r, _ in steps] == [0, 0, 0, 1, 0]


def test_recorder_refuses_misuse(tmp_path: Path) -> None:
    (r0, p0), (r1, _) = simulate(2, seed=4)
    with pytest.raises(ValueError, match="dt_s"):
        McapRecorder(tmp_path / "a.mcap", {"scenario": "x"})
    rec = McapRecorder(tmp_path / "b.mcap", meta(4))
    rec.write_step(r1, None)
    with pytest.raises(ValueError, match="must increase"):
        rec.write_step(r0, p0)
    with pytest.raises(ValueError, match="shape"):
        rec.write_step(dataclasses.replace(r1, step=2, u=np.zeros((7, 2))), None)
    rec.close()
    rec.close()
    with pytest.raises(ValueError, match="closed"):
        rec.write_step(dataclasses.replace(r1, step=3), None)
    assert [s["step"] for s in read_steps(tmp_path / "b.mcap")] == [1]


def test_a_recording_in_a_run_directory_can_be_copied_mid_run(tmp_path: Path) -> None:
    """A reader (a dashboard, ``swarm replay``) may read the file while the run is still writing it."""
    path = tmp_path / "run" / "recording.mcap"
    steps = simulate(4, seed=5)
    with McapRecorder(path, meta(5)) as rec:
        for r, p in steps[:2]:
            rec.write_step(r, p)
        snapshot = tmp_path / "snapshot.mcap"
        shutil.copy(path, snapshot)
        assert [s["step"] for s in read_steps(tmp_path / "run")] == [0, 1]
        for r, p in steps[2:]:
            rec.write_step(r, p)
    assert [s["step"] for s in read_steps(snapshot)] == [0, 1]
    assert [s["step"] for s in read_steps(path)] == [0, 1, 2, 3]
