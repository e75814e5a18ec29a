"""Robots without the sim, in memory: poses in on the robot's pose key, commands out on its command key.

A bad pose (not finite, covariance not PSD, another robot's id) is a counted drop with one log line, and the
robot runs that step on its last estimate moved by its last command, with the covariance grown by one step of
possible motion error, never on the bad values. Reference: that arithmetic done here from the previous
command's reported estimate and control.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

import msgpack
import numpy as np
import pytest

from swarm_agents.core.agent import AgentCore, AgentTiming
from swarm_agents.runtime.host import AgentHost, RobotIO
from swarm_agents.runtime.run import RunOptions, load
from swarm_agents.runtime.vclock import run_virtual
from transport import codec
from transport import messages as wire
from transport.memory import MemoryBus, MemoryTransport

NS = "swarm/robot-io"
POSE = "robots/{id}/pose"
CMD = "robots/{id}/cmd"
TARGET = np.array([1.0, 0.5])


def _pose(rid: int, step: int, x: list[float], cov: list[list[float]]) -> bytes:
    return msgpack.packb({"type": "pose", "v": 5, "rid": rid, "step": step, "x_hat": x, "cov": cov})


def _run(second: bytes) -> tuple[list[wire.Command], AgentHost]:
    async def go() -> tuple[list[wire.Command], AgentHost]:
        p = load(RunOptions(scenario="small8", steps=3))
        bus = MemoryBus()
        driver = MemoryTransport(bus, "driver")
        timing = AgentTiming(round_timeout_ns=50_000_000, early_close=True)
        core = AgentCore(2, p.groups[2], len(p.groups), p.cfg, "dec-lct", timing)
        io = RobotIO(POSE, CMD, lambda rid, step: TARGET)
        host = AgentHost([core], MemoryTransport(bus, "robot"), NS, radio=False, close_rounds=False, robot_io=io)
        cmds = await driver.subscribe("robots/2/cmd")
        await host.start()
        worker = asyncio.create_task(host.run(2))
        await driver.publish("robots/2/pose", _pose(2, 0, [0.1, 0.2], [[0.003, 0.0], [0.0, 0.004]]))
        first = codec.decode((await cmds.get()).payload, wire.Command)
        await driver.publish("robots/2/pose", second)
        got = codec.decode((await cmds.get()).payload, wire.Command)
        await worker
        await host.close()
        return [first, got], host

    return run_virtual(go())


@pytest.mark.parametrize(("payload", "reason"), [
    (_pose(2, 1, [float("nan"), 0.2], [[0.003, 0.0], [0.0, 0.004]]), "not_finite"),
    (_pose(2, 1, [0.1, 0.2], [[0.003, 0.01], [0.01, 0.004]]), "not_psd"),
    (_pose(5, 1, [0.1, 0.2], [[0.003, 0.0], [0.0, 0.004]]), "sender_mismatch"),
])
def test_a_bad_pose_is_dropped_and_the_robot_carries_its_estimate(payload: bytes, reason: str,
                                                                  caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="transport.drop"):
        (first, second), host = _run(payload)
    assert host.drops.by_reason == {reason: 1}
    assert sum(1 for r in caplog.records if r.name == "transport.drop") == 1
    cfg = host.cores[2].cfg
    d0: dict[str, Any] = dict(first.diag)
    d1: dict[str, Any] = dict(second.diag)
    assert (d0["est_x"], d0["est_y"]) == (0.1, 0.2)  # raw estimator: the measurement itself
    expect = np.array([0.1, 0.2]) + cfg.dt_s * np.asarray(first.u)
    assert np.allclose([d1["est_x"], d1["est_y"]], expect, rtol=0, atol=1e-15)
    grow = (cfg.alpha_mps * cfg.dt_s) ** 2
    assert np.isclose(d1["est_cxx"], 0.003 + grow, rtol=0, atol=1e-15)
    assert np.isclose(d1["est_cyy"], 0.004 + grow, rtol=0, atol=1e-15)
    assert d1["bad_measurements"] == 1.0 and np.all(np.isfinite(second.u))


def test_a_good_pose_moves_the_robot_towards_its_target() -> None:
    (first, second), host = _run(_pose(2, 1, [0.12, 0.21], [[0.003, 0.0], [0.0, 0.004]]))
    assert host.drops.total == 0 and dict(second.diag)["bad_measurements"] == 0.0
    assert (dict(second.diag)["est_x"], dict(second.diag)["est_y"]) == (0.12, 0.21)
    heading = TARGET - np.array([0.1, 0.2])
    assert float(np.dot(np.asarray(first.u), heading)) > 0  # alone: it heads for its target
