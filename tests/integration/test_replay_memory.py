"""Replay over the in-memory bus: a subscriber receives the recorded StepTelemetry payloads byte for byte, in
order, as fast as possible or at the recorded step period; a killed run replays its finished steps; a missing
or unusable recording is a ReplayError that says what to do."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import pytest

from sim_server.metrics import MetricSpec, evaluate
from sim_server.recording import McapRecorder, scenario_meta
from sim_server.replay import ReplayError, replay
from sim_server.rundir import StepExtras
from sim_server.scenario import load_scenario
from sim_server.server import StepRecord
from sim_server.world import World
from transport import codec, keyexpr
from transport.base import Sample, Subscription
from transport.memory import MemoryBus, MemoryTransport
from transport.messages import StepTelemetry

NS = "swarm/run-replay1"
STEPS = 10


def record_run(path: Path, seed: int, steps: int = STEPS, telemetry: bool = True) -> tuple[list[bytes], list[int]]:
    """Record ``steps`` of small8 under random commands; the telemetry payloads and the file size after each."""
    s = load_scenario("small8")
    world, spec, rng = World(s, seed), MetricSpec.from_scenario(s), np.random.default_rng(seed)
    payloads, ends = [], []
    with McapRecorder(path, scenario_meta(s, seed, "test")) as rec:
        for k in range(steps):
            obs, before = world.observe(), world.positions
            u = rng.uniform(-0.5, 0.5, (world.n_robots, 2))
            world.advance(u)
            after = world.positions
            m = evaluate(spec, k, after, obs.targets, u, u, world.live)
            edges = tuple((i, i + 1) for i in range(world.n_robots - 1))
            tel = codec.encode(StepTelemetry(step=k, truth=after, measured=obs.measured,
                                             groups=tuple(int(g) for g in world.group), edges=edges,
                                             targets=obs.targets, metrics={"lambda2": float(m.lambda2)}))
            rec.write_step(StepRecord(k, before, after, obs.measured, obs.targets, u, u, m, StepExtras(), edges, {},
                                      ()), tel if telemetry else None)
            payloads.append(tel)
            ends.append(path.stat().st_size)
    return payloads, ends


def drain(sub: Subscription) -> list[Sample]:
    out = []
    while (sample := sub.get_nowait()) is not None:
        out.append(sample)
    return out


@pytest.mark.asyncio
@pytest.mark.parametrize("seed", [0, 11])
async def test_replay_as_fast_as_possible_republishes_the_recorded_bytes(seed: int, tmp_path: Path) -> None:
    payloads, _ = record_run(tmp_path / "recording.mcap", seed)
    bus = MemoryBus()
    viewer = MemoryTransport(bus, "viewer")
    step_sub = await viewer.subscribe(keyexpr.telemetry_step(NS))
    dashboard_sub = await viewer.subscribe(keyexpr.all_telemetry(NS))
    seen: list[int] = []
    count = await replay(tmp_path, MemoryTransport(bus, "replayer"), NS, rate=math.inf,
                        on_step=lambda k, p: seen.append(k))
    assert count == STEPS and seen == list(range(STEPS))
    for sub in (step_sub, dashboard_sub):
        samples = drain(sub)
        assert [s.payload for s in samples] == payloads
        assert {s.key for s in samples} == {keyexpr.telemetry_step(NS)}
    assert [codec.decode(p, StepTelemetry).step for p in payloads] == list(range(STEPS))


@pytest.mark.asyncio
async def test_replay_at_the_recorded_rate_keeps_order_and_content(tmp_path: Path) -> None:
    """Paced by dt_s = 0.033 s from /meta; spacing is printed, not asserted (timing belongs to benchmarks)."""
    payloads, _ = record_run(tmp_path / "recording.mcap", seed=3)
    bus = MemoryBus()
    sub = await MemoryTransport(bus, "viewer").subscribe(keyexpr.telemetry_step(NS))
    loop = asyncio.get_running_loop()
    received: list[tuple[float, bytes]] = []

    async def watch() -> None:
        for _ in range(STEPS):
            sample = await sub.get()
            received.append((loop.time(), sample.payload))

    watcher = asyncio.create_task(watch())
    count = await replay(tmp_path / "recording.mcap", MemoryTransport(bus, "replayer"), NS, rate=1.0)
    await asyncio.wait_for(watcher, timeout=30)
    assert count == STEPS
    assert [p for _, p in received] == payloads
    gaps = np.diff([t for t, _ in received])
    print(f"replay at rate 1: mean spacing {gaps.mean() * 1e3:.1f} ms for dt 33.0 ms")


@pytest.mark.asyncio
async def test_replay_of_a_killed_run_republishes_its_finished_steps(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    payloads, ends = record_run(full, seed=5)
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(full.read_bytes()[: ends[5] + 100])  # killed while writing step 6
    bus = MemoryBus()
    sub = await MemoryTransport(bus, "viewer").subscribe(keyexpr.telemetry_step(NS))
    count = await replay(cut, MemoryTransport(bus, "replayer"), NS, rate=0)
    assert count == 6
    assert [s.payload for s in drain(sub)] == payloads[:6]


async def replay_error(path: Path, transport: MemoryTransport) -> str:
    with pytest.raises(ReplayError) as info:
        await replay(path, transport, NS)
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.mark.asyncio
async def test_replay_errors_are_one_line_and_say_what_to_do(tmp_path: Path) -> None:
    t = MemoryTransport(MemoryBus(), "replayer")
    assert "pass a run directory" in await replay_error(tmp_path / "nowhere", t)
    assert "pass a run directory" in await replay_error(tmp_path, t)  # a directory without recording.mcap
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x00" * 64)
    assert "not a readable MCAP" in await replay_error(garbage, t)
    record_run(tmp_path / "quiet.mcap", seed=1, steps=2, telemetry=False)
    assert "no /telemetry/step payloads" in await replay_error(tmp_path / "quiet.mcap", t)
    with pytest.raises(ValueError, match="rate"):
        await replay(tmp_path / "quiet.mcap", t, NS, rate=math.nan)
