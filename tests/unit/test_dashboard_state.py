"""The dashboard state: a late joiner is caught up from one snapshot, a restart of the run clears the history,
malformed telemetry is counted per reason and dropped (never raised), the run status follows the stream, and
the scene helpers read run directories and covariances right."""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_agents.dashboard.scene import (
    RunDirError,
    SceneInfo,
    ellipse_axes,
    load_run_info,
    read_recording_meta,
    scene_from_scenario,
)
from swarm_agents.dashboard.state import ROW_KEYS, DashboardState, StateLimits
from transport import codec, keyexpr
from transport.messages import AgentTelemetry, StepTelemetry

NS = "swarm/run-dash0001"
STEP_KEY = keyexpr.telemetry_step(NS)


def telemetry(step: int, n: int = 4, seed: int = 0, status: str = "running",
              metrics: dict[str, float] | None = None) -> bytes:
    rng = np.random.default_rng(seed * 1000 + step)
    truth = rng.uniform(-1, 1, (n, 2))
    return codec.encode(StepTelemetry(
        step=step, truth=truth, measured=truth + rng.normal(0, 0.05, (n, 2)), groups=[i % 2 for i in range(n)],
        edges=[(i, i + 1) for i in range(n - 1)], targets=rng.uniform(-1, 1, (n, 2)),
        metrics=metrics if metrics is not None else {"safety_margin": 0.1 + step, "lambda2": 0.5,
                                                     "lambda2_min_subgroup": 0.25, "perturbation": 0.01 * step,
                                                     "task_distance": 1.0 / (1 + step), "collisions": 0.0},
        status=status))


def feed(state: DashboardState, steps: range, t0: float = 0.0, dt: float = 0.1, **kw: object) -> float:
    t = t0
    for k in steps:
        assert state.on_sample(STEP_KEY, telemetry(k, **kw), t) == "step"  # type: ignore[arg-type]
        t += dt
    return t


def test_late_joiner_gets_everything_so_far_in_one_snapshot() -> None:
    state = DashboardState(NS)
    t = feed(state, range(50))
    snap = state.snapshot(t)
    assert snap["kind"] == "snapshot"
    assert snap["frame"]["step"] == 49
    assert [r["step"] for r in snap["rows"]] == list(range(50))
    assert snap["rows"][7]["safety_margin"] == pytest.approx(7.1)
    assert snap["rows"][7]["perturbation"] == pytest.approx(0.07)
    assert len(snap["trail"]) == StateLimits().trail_steps
    assert [s for s, _ in snap["trail"]] == list(range(10, 50))
    msg = codec.decode(telemetry(49), StepTelemetry)
    np.testing.assert_allclose(snap["frame"]["truth"], msg.truth, atol=1e-5)
    assert snap["frame"]["edges"] == [[0, 1], [1, 2], [2, 3]]
    assert snap["info"]["status"] == "running"
    json.dumps(snap, allow_nan=False)  # what the page receives is strict JSON


def test_update_since_sends_exactly_what_a_page_missed() -> None:
    state = DashboardState(NS)
    t = feed(state, range(5))
    seen = state.seq
    t = feed(state, range(5, 9), t0=t)
    doc = state.update_since(seen, state.epoch, t)
    assert doc["kind"] == "update"
    assert [r["step"] for r in doc["rows"]] == [5, 6, 7, 8]
    assert [s for s, _ in doc["trail"]] == [5, 6, 7, 8]
    assert doc["frame"]["step"] == 8
    nothing = state.update_since(state.seq, state.epoch, t)
    assert nothing["frame"] is None and nothing["rows"] == [] and nothing["trail"] == []


def test_a_repeated_step_replaces_its_row() -> None:
    state = DashboardState(NS)
    feed(state, range(3))
    seen = state.seq
    state.on_sample(STEP_KEY, telemetry(2, metrics={"safety_margin": -5.0}), 1.0)
    assert state.history_len == 3 and state.restarts == 0
    doc = state.update_since(seen, state.epoch, 1.0)
    assert [(r["step"], r["safety_margin"]) for r in doc["rows"]] == [(2, -5.0)]


def test_restart_from_step_zero_clears_history_and_bumps_epoch() -> None:
    state = DashboardState(NS)
    t = feed(state, range(20))
    old_epoch, old_seq = state.epoch, state.seq
    t = feed(state, range(5), t0=t, seed=1)
    assert state.restarts == 1 and state.epoch == old_epoch + 1
    assert state.history_len == 5 and state.latest_step == 4
    snap = state.snapshot(t)
    assert [r["step"] for r in snap["rows"]] == [0, 1, 2, 3, 4]
    assert [s for s, _ in snap["trail"]] == [0, 1, 2, 3, 4]
    # a page still on the old epoch is sent a whole new snapshot, not an update
    assert state.update_since(old_seq, old_epoch, t)["kind"] == "snapshot"


def test_a_different_robot_count_is_a_restart() -> None:
    state = DashboardState(NS)
    feed(state, range(3), n=4)
    state.on_sample(STEP_KEY, telemetry(3, n=6), 1.0)
    assert state.restarts == 1 and state.history_len == 1
    assert state.snapshot(1.0)["frame"]["n"] == 6


def test_history_is_bounded_and_a_page_behind_it_gets_a_snapshot() -> None:
    state = DashboardState(NS, limits=StateLimits(history_steps=10, trail_steps=3))
    feed(state, range(25))
    assert state.history_len == 10
    snap = state.snapshot(3.0)
    assert [r["step"] for r in snap["rows"]] == list(range(15, 25))
    assert len(snap["trail"]) == 3
    assert state.update_since(2, state.epoch, 3.0)["kind"] == "snapshot"
    assert state.update_since(state.seq - 4, state.epoch, 3.0)["kind"] == "update"


def _bad_payloads() -> dict[str, bytes]:
    good = msgpack.unpackb(telemetry(3))
    nan_truth = dict(good, truth=[[math.nan, 0.0], *good["truth"][1:]])
    short = dict(good, measured=good["measured"][:2])
    edge_out = dict(good, edges=[[0, 99]])
    return {
        "not_msgpack": b"\xc1\xff garbage",
        "not_a_map": msgpack.packb([1, 2, 3]),
        "bad_version": msgpack.packb(dict(good, v=99)),
        "unexpected_type": codec.encode(AgentTelemetry(rid=1, step=3, diag={"x": 1})),
        "not_finite": msgpack.packb(nan_truth),
        "bad_shape": msgpack.packb(short),
        "out_of_range": msgpack.packb(edge_out),
        "too_large": b"\x00" * (codec.DEFAULT_MAX_BYTES + 1),
    }


def test_malformed_step_telemetry_is_counted_per_reason_and_dropped() -> None:
    state = DashboardState(NS)
    feed(state, range(3))
    before = state.snapshot(1.0)
    bad = _bad_payloads()
    for payload in bad.values():
        assert state.on_sample(STEP_KEY, payload, 1.0) == "dropped"
    assert dict(state.drops.by_reason) == {reason: 1 for reason in bad}
    after = state.snapshot(1.0)
    assert after["frame"] == before["frame"] and after["rows"] == before["rows"]
    assert after["info"]["dropped"] == len(bad)
    assert after["info"]["dropped_by_reason"] == {reason: 1 for reason in bad}
    assert state.last_row()["bad_telemetry"] == 0
    state.on_sample(STEP_KEY, telemetry(3), 1.1)  # the next step's row counts the drops since the previous one
    assert state.last_row()["bad_telemetry"] == len(bad)
    state.on_sample(STEP_KEY, telemetry(4), 1.2)
    assert state.last_row()["bad_telemetry"] == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_on_any_telemetry_key_never_raise(payload: bytes) -> None:
    state = DashboardState(NS)
    for key in (STEP_KEY, keyexpr.telemetry_agent(NS, 3)):
        assert state.on_sample(key, payload, 0.0) in ("step", "agent", "dropped")
    json.dumps(state.snapshot(0.0), allow_nan=False)


def test_agent_telemetry_with_a_spoofed_sender_is_dropped() -> None:
    state = DashboardState(NS)
    payload = codec.encode(AgentTelemetry(rid=2, step=0, diag={"admm_iterations": 4}))
    assert state.on_sample(keyexpr.telemetry_agent(NS, 5), payload, 0.0) == "dropped"
    assert state.drops.by_reason["sender_mismatch"] == 1
    assert state.on_sample(f"{NS}/telemetry/other", payload, 0.0) == "dropped"
    assert state.drops.by_reason["unknown_key"] == 1


def test_missing_metrics_are_none_and_known_aliases_are_read() -> None:
    state = DashboardState(NS)
    state.on_sample(STEP_KEY, telemetry(0, metrics={}), 0.0)
    row = state.snapshot(0.0)["rows"][0]
    assert set(ROW_KEYS) <= set(row)
    assert all(row[k] is None for k in ROW_KEYS if k != "tree_edges")
    assert row["tree_edges"] == 3  # counted from the edges when the sim does not say
    state.on_sample(STEP_KEY, telemetry(1, metrics={"admm_iterations_max": 17.0, "tree_rounds": 3.0,
                                                    "messages_dropped": 2.0}), 0.1)
    row = state.snapshot(0.1)["rows"][1]
    assert (row["admm_iterations"], row["tree_rounds"], row["missing_commands"]) == (17.0, 3.0, 2.0)


def test_agent_telemetry_fills_iterations_and_rounds_of_its_step() -> None:
    state = DashboardState(NS)
    for rid, iters, rounds in ((0, 5, 2), (1, 9, 3), (2, 7, 1)):
        payload = codec.encode(AgentTelemetry(rid=rid, step=0, diag={"admm_iterations": iters, "tree_rounds": rounds,
                                                                     "messages_dropped": 1}))
        assert state.on_sample(keyexpr.telemetry_agent(NS, rid), payload, 0.0) == "agent"
    state.on_sample(STEP_KEY, telemetry(0, metrics={}), 0.0)
    late = codec.encode(AgentTelemetry(rid=3, step=0, diag={"admm_iterations": 12}))
    state.on_sample(keyexpr.telemetry_agent(NS, 3), late, 0.0)  # after its step's telemetry: still folded in
    row = state.last_row()
    assert (row["admm_iterations"], row["tree_rounds"], row["missing_commands"]) == (12.0, 3.0, 3.0)
    assert state.info(0.0)["agents_reporting"] == 4


def test_status_follows_the_stream() -> None:
    state = DashboardState(NS, SceneInfo(steps=100), StateLimits(idle_s=1.0, idle_periods=8.0))
    assert state.status(0.0) == "no data"
    state.set_links(0)
    assert state.status(0.0) == "disconnected"
    state.set_links(1)
    t = feed(state, range(10), dt=0.05)
    assert state.status(t) == "running"
    assert state.idle_s() == pytest.approx(1.0)  # 8 x 0.05 s is below the floor
    assert state.status(t + 0.9) == "running"
    assert state.status(t + 1.2) == "finished"  # silent while still linked: the run ended
    state.set_links(0)
    assert state.status(t + 1.2) == "disconnected"  # silent, no link, step 9 of 100: lost, not ended
    feed(state, range(10, 100), t0=t + 1.3, dt=0.05)
    assert state.status(t + 100) == "finished"  # the last step arrived: ended even without a link


def test_idle_time_scales_with_a_slow_step_period() -> None:
    state = DashboardState(NS, limits=StateLimits(idle_s=1.0, idle_periods=8.0))
    t = feed(state, range(6), dt=0.5)
    assert state.idle_s() == pytest.approx(4.0)
    assert state.status(t + 3.0) == "running"


def test_a_finished_status_word_ends_the_run_at_once() -> None:
    state = DashboardState(NS)
    state.on_sample(STEP_KEY, telemetry(0, status="finished"), 0.0)
    assert state.status(0.0) == "finished"


def test_liveliness_tokens_are_tracked() -> None:
    state = DashboardState(NS)
    assert state.info(0.0)["alive"] is None
    for rid in (0, 1, 2):
        state.on_liveliness(keyexpr.alive(NS, rid), True)
    state.on_liveliness(keyexpr.alive(NS, 1), False)
    state.on_liveliness(f"{NS}/alive/not-a-robot", True)
    assert state.info(0.0)["alive"] == [0, 2]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ellipse_axes_match_an_eigendecomposition(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(2, 2))
    cov = a @ a.T
    major, minor, theta = ellipse_axes(((cov[0, 0], cov[0, 1]), (cov[1, 0], cov[1, 1])), 0.9)
    values, vectors = np.linalg.eigh(cov)
    k = math.sqrt(-2 * math.log(0.1))
    assert (major, minor) == pytest.approx((k * math.sqrt(values[1]), k * math.sqrt(values[0])))
    direction = np.array([math.cos(theta), math.sin(theta)])
    assert abs(direction @ vectors[:, 1]) == pytest.approx(1.0)
    # Monte Carlo: about 90 % of Gaussian samples fall inside
    x = rng.multivariate_normal([0, 0], cov, size=20000)
    inside = np.einsum("ij,jk,ik->i", x, np.linalg.inv(cov), x) <= k * k
    assert inside.mean() == pytest.approx(0.9, abs=0.01)


def test_run_info_errors_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(RunDirError, match="not a directory"):
        load_run_info(tmp_path / "nope")
    with pytest.raises(RunDirError, match="missing"):
        load_run_info(tmp_path)
    (tmp_path / "run.json").write_text("{not json")
    with pytest.raises(RunDirError, match="unreadable"):
        load_run_info(tmp_path)
    (tmp_path / "run.json").write_text(json.dumps({"endpoints": []}))
    with pytest.raises(RunDirError, match="namespace"):
        load_run_info(tmp_path)
    (tmp_path / "run.json").write_text(json.dumps({"namespace": NS, "endpoints": ["tcp/127.0.0.1:7447"],
                                                   "scenario": "small8", "seed": 3}))
    info = load_run_info(tmp_path)
    assert (info.namespace, info.endpoints, info.scenario, info.seed) == (NS, ("tcp/127.0.0.1:7447",), "small8", 3)
    assert read_recording_meta(tmp_path) is None
    (tmp_path / "recording.mcap").write_bytes(b"not an mcap file at all")
    assert read_recording_meta(tmp_path) is None


def test_scene_from_a_shipped_scenario() -> None:
    scene = scene_from_scenario(SceneInfo(), "small8")
    assert scene.group_names == ("magenta", "blue")
    assert scene.obstacles == ((0.6, 0.3),)
    assert scene.sensor_cov == ((0.003, 0.0), (0.0, 0.004))
    assert scene.confidence == pytest.approx(0.9)
    assert scene.steps == 60
    missing = scene_from_scenario(SceneInfo(), "no-such-scenario")
    assert missing.sensor_cov is None and "not found" in missing.sources[-1]


# ---------------------------------------------------------------------------------------------- estimates


def _with_estimates(n: int = 5, seed: int = 3, missing: tuple[int, ...] = (2,)) -> StepTelemetry:
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-1, 1, (n, 2))
    a = rng.normal(0, 0.05, (n, 2, 2))
    cov = a @ a.transpose(0, 2, 1)
    est = truth + rng.normal(0, 0.02, (n, 2))
    est[list(missing)] = np.nan
    cov[list(missing)] = np.nan
    return StepTelemetry(step=4, truth=truth, measured=truth, groups=[i % 2 for i in range(n)], edges=[(0, 1)],
                         targets=truth, metrics={"lambda2": 0.5}, estimates=est, est_cov=cov)


def test_step_telemetry_round_trips_with_and_without_estimates() -> None:
    msg = _with_estimates()
    back = codec.decode(codec.encode(msg), StepTelemetry)
    assert back == msg and back.estimates is not None and back.est_cov is not None
    assert np.isnan(back.estimates[2]).all() and np.isfinite(back.estimates[[0, 1, 3, 4]]).all()
    assert np.array_equal(back.est_cov, msg.est_cov, equal_nan=True)
    plain = StepTelemetry(step=1, truth=[[0.0, 0.0]], measured=[[0.0, 0.0]], groups=[0], edges=[],
                          targets=[[1.0, 1.0]])
    wire = msgpack.unpackb(codec.encode(plain))
    assert "estimates" not in wire and "est_cov" not in wire  # the wire of a recording made before them
    back_plain = codec.decode(codec.encode(plain), StepTelemetry)
    assert back_plain == plain and back_plain.estimates is None and back_plain.est_cov is None
    assert back != plain


@pytest.mark.parametrize(("change", "reason"), [
    (lambda w: w.pop("est_cov"), "missing_field"),
    (lambda w: w.update(estimates=w["estimates"][:-1]), "bad_shape"),
    (lambda w: w.update(est_cov=[[1.0, 0.0, 0.0, 1.0]] * len(w["estimates"])), "bad_shape"),
    (lambda w: w["estimates"][0].__setitem__(0, math.inf), "not_finite"),
    (lambda w: w["estimates"][0].__setitem__(0, math.nan), "not_finite"),  # a partial row
    (lambda w: w["est_cov"][0][0].__setitem__(0, -1.0), "not_psd"),
    (lambda w: w["est_cov"][0].__setitem__(0, [1.0, 0.5]), "not_symmetric"),
    (lambda w: w["estimates"][0].__setitem__(0, "x"), "bad_type"),
    (lambda w: w.update(estimates=None), "missing_field"),
])
def test_bad_estimates_are_refused_with_a_reason(change: object, reason: str) -> None:
    wire = msgpack.unpackb(codec.encode(_with_estimates()))
    change(wire)  # type: ignore[operator]
    with pytest.raises(codec.DecodeError) as err:
        codec.decode(msgpack.packb(wire), StepTelemetry)
    assert err.value.reason == reason, err.value
    state = DashboardState(NS)
    assert state.on_sample(STEP_KEY, msgpack.packb(wire), 0.0) == "dropped"
    assert state.drops.by_reason == {reason: 1}


@pytest.mark.parametrize("confidence", [0.9, 0.999, 1 - 1e-5])
def test_frame_ellipses_of_the_posterior_match_an_eigendecomposition(confidence: float) -> None:
    msg = _with_estimates(n=6, missing=(1, 4))
    state = DashboardState(NS, SceneInfo(namespace=NS, confidence=confidence))
    state.on_sample(STEP_KEY, codec.encode(msg), 0.0)
    frame = json.loads(json.dumps(state.snapshot(0.0)["frame"], allow_nan=False))  # what the page gets
    assert frame["estimates"][1] is None and frame["est_ellipses"][4] is None
    k = math.sqrt(-2 * math.log(1 - confidence))
    assert msg.estimates is not None and msg.est_cov is not None
    for i in (0, 2, 3, 5):
        assert frame["estimates"][i] == pytest.approx(msg.estimates[i].tolist(), abs=1e-5)
        major, minor, theta = frame["est_ellipses"][i]
        values, vectors = np.linalg.eigh(msg.est_cov[i])  # the independent reference
        assert (major, minor) == pytest.approx((k * math.sqrt(values[1]), k * math.sqrt(values[0])), rel=1e-5)
        assert abs(np.array([math.cos(theta), math.sin(theta)]) @ vectors[:, 1]) == pytest.approx(1.0, abs=1e-5)
    # the sensor ellipse of the scene, for runs without estimates
    cov = ((0.003, 0.001), (0.001, 0.004))
    doc = SceneInfo(sensor_cov=cov, confidence=confidence).to_json()
    values, _ = np.linalg.eigh(np.array(cov))
    assert doc["sensor_ellipse"][:2] == pytest.approx([k * math.sqrt(values[1]), k * math.sqrt(values[0])], rel=1e-5)
    no_est = DashboardState(NS)
    feed(no_est, range(1))
    assert no_est.snapshot(0.0)["frame"]["estimates"] is None
