"""In-memory runs with faults: per-reason drop counters from the host to summary.json, kills, partitions."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from sim_server.recording import read_steps
from swarm_agents.core.agent import EstimateDiag, SendCommand, StepDiag
from swarm_agents.runtime import wire as conv
from swarm_agents.runtime.host import DROP_DIAG_PREFIX, AgentHost
from swarm_agents.runtime.run import (
    RunError,
    RunOptions,
    agent_drops_by_reason,
    load,
    make_cores,
    run_memory,
)
from swarm_agents.runtime.sim_node import agent_counters
from swarm_agents.runtime.vclock import run_virtual
from transport import codec, keyexpr
from transport import messages as wire
from transport.base import Sample
from transport.fault import FaultPlan, Partition
from transport.memory import MemoryBus, MemoryTransport

NS = "swarm/run-faults"
DIAG = StepDiag(admm_iterations=1, admm_rounds=2, admm_residual=0.0, admm_status="converged", tree_rounds=1,
                tree_rebased=0, gifts_rejected=0, step_rounds=4, tree_fallback=False, tree_edges_incident=1,
                half_split_partners=0, static_bodies=0, silent_neighbours=0, applied="certified",
                deadline_answer=False, timeouts=0, rounds_closed_by_shell=1, bad_measurements=0, stale_dropped=0,
                estimate=EstimateDiag(0.0, 0.0, 1e-3, 0.0, 1e-3))


def test_host_reports_its_drops_per_reason_in_a_valid_command_diag() -> None:
    async def go() -> dict[str, float]:
        p = load(RunOptions(scenario="small8", steps=3))
        host = AgentHost(make_cores(p, [0, 1]), MemoryTransport(MemoryBus()), NS)
        host._route("beacon", Sample(keyexpr.beacon(NS, 3), b"\xc1"))  # not msgpack
        host._route("beacon", Sample(f"{NS}/agent/x/beacon", b"\x80"))  # a key naming no robot
        host._route("tree", Sample(keyexpr.tree(NS, 3), b"\x80"))  # an empty map: no version
        eff = SendCommand(0, np.zeros(2), np.zeros(2), DIAG)
        diag = host._host_diag(0)
        other = host._host_diag(1)
        conv.command_to_wire(0, eff, (), host._host_diag(0))  # the wire message accepts the keys
        assert not any(k.startswith(DROP_DIAG_PREFIX) for k in other)  # only the host's lead robot reports
        return diag

    diag = asyncio.run(go())
    assert diag["host_bad_dropped"] == 3.0
    assert {k: v for k, v in diag.items() if k.startswith(DROP_DIAG_PREFIX)} == {
        "host_drop_bad_key": 1.0, "host_drop_bad_version": 1.0, "host_drop_not_msgpack": 1.0}


def test_agent_counters_sum_the_latest_per_reason_value_of_each_robot() -> None:
    recs: Any = [SimpleNamespace(diags={0: {"host_bad_dropped": 2.0, "host_drop_not_msgpack": 2.0},
                                        4: {"host_bad_dropped": 1.0, "host_drop_too_large": 1.0}}),
                 SimpleNamespace(diags={0: {"host_bad_dropped": 5.0, "host_drop_not_msgpack": 4.0,
                                            "host_drop_bad_key": 1.0}})]
    assert agent_drops_by_reason(recs) == {"bad_key": 1, "not_msgpack": 4, "too_large": 1}
    c = agent_counters(recs)
    assert c["host_bad_dropped"] == 6 and c["host_published"] == 0
    assert c["host_drop_not_msgpack"] == 4 and c["host_drop_too_large"] == 1


@pytest.mark.parametrize(("changes", "match"), [
    ({"kills": ((8, 1),)}, "no robot 8"), ({"kills": ((1, 99),)}, "step must lie"),
    ({"faults": FaultPlan(partitions=(Partition.parse("0|9@1-2"),))}, "do not exist"),
])
def test_bad_kills_and_partitions_are_run_errors(changes: dict[str, Any], match: str) -> None:
    with pytest.raises(RunError, match=match):
        load(RunOptions(scenario="small8", steps=10, **changes))


def test_a_killed_robot_is_frozen_and_lost_and_a_partition_drops_across_the_cut(tmp_path: Path) -> None:
    s = run_memory(RunOptions(scenario="small8", steps=8, out=tmp_path / "k", progress=False, kills=((3, 4),)))
    assert s["steps_completed"] == 8 and s["killed_robots"] == [3] and s["peers_lost"] == 1
    assert s["missing_commands"] == 0 and s["kills"] == [[3, 4]]
    truth = {int(r["step"]): np.asarray(r["truth"]) for r in read_steps(tmp_path / "k")}
    assert all(np.array_equal(truth[k][3], truth[3][3]) for k in range(4, 8))  # frozen from step 4 on
    assert not np.array_equal(truth[7][2], truth[3][2])  # the others move on
    p = run_memory(RunOptions(scenario="small8", steps=8, out=tmp_path / "p", progress=False,
                              faults=FaultPlan(partitions=(Partition.parse("0,1,2,3|4,5,6,7@2-5"),))))
    assert p["steps_completed"] == 8 and p["agent_hosts"] == 1 and p["messages_dropped_by_fault"] > 0
    assert p["faults"]["partitions"] == ["0,1,2,3|4,5,6,7@2-5"]
    assert json.loads((tmp_path / "p" / "summary.json").read_text())["bad_messages_by_reason"] == {}


def test_a_cut_off_robot_rejoins_at_the_sims_step_but_a_live_one_is_not_hijacked() -> None:
    async def go() -> tuple[list[int], int, int]:
        p = load(RunOptions(scenario="small8", steps=3))
        host = AgentHost(make_cores(p, [0]), MemoryTransport(MemoryBus()), NS, resync_after_s=2.0)
        steps: list[int] = []

        async def give(step: int) -> None:
            obs = wire.Observation(0, step, np.zeros(2), np.eye(2) * 1e-3, np.ones(2), 8)
            host._route("obs", Sample(keyexpr.obs(NS, 0), codec.encode(obs)))
            await host._flush()
            step = host.cores[0].step
            steps.append(-1 if step is None else step)

        await give(0)
        await asyncio.sleep(0.5)
        await give(10)  # far ahead while the robot is being fed: dropped (a spoofed future step)
        await asyncio.sleep(2.5)  # nothing for 2.5 s: the robot was cut off
        await give(10)  # the sim's current step: the robot jumps there
        await give(3)  # never back
        return steps, host.drops.by_reason["stale_step"], host.stats.resyncs

    steps, stale, resyncs = run_virtual(go())
    assert steps == [0, 0, 10, 10]
    assert stale == 1 + 1 and resyncs == 1  # the obs of step 10 early, then of step 3


def test_a_lossy_in_memory_run_is_reproducible(tmp_path: Path) -> None:
    """Two runs of one lossy command (each with its own fresh namespace) agree bit for bit: drops, delays and
    the virtual clock are functions of the seed alone."""
    opts = {"scenario": "small8", "steps": 15, "progress": False,
            "faults": FaultPlan(drop=0.2, delay_ms=20.0, jitter_ms=10.0), "round_timeout_ms": 60.0}
    a = run_memory(RunOptions(out=tmp_path / "a", **opts))  # type: ignore[arg-type]
    b = run_memory(RunOptions(out=tmp_path / "b", **opts))  # type: ignore[arg-type]
    assert a["messages_dropped_by_fault"] > 0 and a["messages_dropped_by_fault"] == b["messages_dropped_by_fault"]
    assert a["final_positions"] == b["final_positions"]
    rows = [(tmp_path / d / "metrics.csv").read_text().splitlines() for d in ("a", "b")]
    strip = [[",".join(c for i, c in enumerate(r.split(",")) if i != 11) for r in rs] for rs in rows]  # step_wall_s
    assert strip[0] == strip[1]


def test_an_agent_that_raises_stops_the_run_with_its_exception(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """Before, a failing agent host was swallowed at shutdown and the sim went on applying u = 0 to every robot
    it held (a closed-loop run once lost its last 30 steps that way, silently). Reference: the step the fault
    was injected at, and the rows written before it."""
    from swarm_agents.core import agent as core_agent
    from swarm_agents.runtime.run import AgentCrashed

    real = core_agent.AgentCore.handle_many

    def failing(self: core_agent.AgentCore, events: Any, now_ns: int | None = None) -> Any:
        if self.rid == 3 and any(getattr(e, "step", -1) == 2 for e in events):
            raise RuntimeError("injected failure of robot 3 at step 2")
        return real(self, events, now_ns)

    monkeypatch.setattr(core_agent.AgentCore, "handle_many", failing)
    out = tmp_path / "run"
    with pytest.raises(AgentCrashed, match="injected failure of robot 3 at step 2") as info:
        run_memory(RunOptions(scenario="small8", steps=6, out=out, progress=False, transport="memory"))
    assert isinstance(info.value.__cause__, RuntimeError)
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2  # header, steps 0 and 1


def test_an_agent_host_failing_at_shutdown_is_reported_not_swallowed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """A host that raises once the sim is done and it is told to stop: the run is complete (every step
    recorded), and the failure is a warning on stderr naming the host (before, it vanished in a catch-all)."""
    real = AgentHost.run

    async def failing(self: AgentHost, steps: int | None = None) -> None:
        await real(self, steps)
        raise RuntimeError("injected failure on the way out")

    monkeypatch.setattr(AgentHost, "run", failing)
    out = tmp_path / "run"
    summary = run_memory(RunOptions(scenario="small8", steps=3, out=out, progress=False, transport="memory"))
    assert summary["steps_completed"] == 3
    err = capsys.readouterr().err
    assert "agent host (robots 0..7) failed at shutdown: RuntimeError: injected failure on the way out" in err
