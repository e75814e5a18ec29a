"""Message faults on the real runtime, from the CLI and at run time (docs/architecture.md, "Failures").

- ``swarm run --partition 0,1,2,3|4,5,6,7@5-15`` over Zenoh (small8, 4 robots per process: the launcher keeps
  each process on one side): the run completes with every step recorded, the fault layer dropped messages,
  nobody collides, and after the cut heals the swarm is one tree again (the recorded tree edges of the last
  step span all 8 robots) with lambda2 > 0;
- ``swarm faults`` into a running swarm: a run starts without faults; once 5 steps are recorded a plan with
  30 % drops is published on ``<ns>/ctl/faults``, later ``--clear``. The agents' fault-layer counters
  (``host_fault_dropped`` in the recorded command diagnostics) are zero before, grow while the plan is in
  force, and stop growing after the clear. Reference: the counters themselves, compared across the phases.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import networkx as nx
import pytest

from sim_server.recording import read_steps
from transport.keyexpr import fresh_namespace

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
SMALL8 = ("--scenario", "deploy/scenarios/small8.toml")
Leftovers = Callable[[str, float], dict[int, str]]


def swarm(*args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "swarm_agents.cli", *args], cwd=ROOT, env=ENV, text=True,
                          capture_output=True, timeout=timeout_s)


def rows(out: Path) -> int:
    try:
        return max(0, len((out / "metrics.csv").read_text().splitlines()) - 1)
    except OSError:
        return 0


def wait_rows(out: Path, n: int, proc: subprocess.Popen[str], timeout_s: float = 240.0) -> None:
    deadline = time.monotonic() + timeout_s
    while rows(out) < n:
        assert proc.poll() is None, f"the run ended early: {proc.communicate()[1][-2000:]}"
        assert time.monotonic() < deadline, f"only {rows(out)} steps after {timeout_s} s"
        time.sleep(0.2)


def fault_drops(out: Path) -> list[float]:
    """Per step, the sum over agent processes of their cumulative fault-layer drop counters."""
    latest: dict[int, float] = {}
    per_step = []
    for s in read_steps(out):
        for rid, d in s["diags"].items():
            if "host_fault_dropped" in d:
                latest[rid] = float(d["host_fault_dropped"])
        per_step.append(sum(latest.values()))
    return per_step


def test_a_partition_from_the_cli_cuts_traffic_then_heals_to_one_tree(tmp_path: Path, endpoint: str,
                                                                       leftovers: Leftovers) -> None:
    out = tmp_path / "run"
    res = swarm("run", *SMALL8, "--steps", "30", "--out", str(out), "--listen", endpoint, "--quiet",
                "--agents-per-process", "4", "--round-timeout-ms", "300", "--partition", "0,1,2,3|4,5,6,7@5-15")
    assert res.returncode == 0, res.stderr[-3000:]
    assert not leftovers(endpoint, 20.0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps_completed"] == 30 and rows(out) == 30
    assert summary["messages_dropped_by_fault"] > 0
    assert summary["collisions"] == 0
    steps = list(read_steps(out))
    assert len(steps) == 30
    last = steps[-1]
    g = nx.Graph()
    g.add_nodes_from(range(8))
    g.add_edges_from(tuple(e) for e in last["edges"])
    assert nx.is_connected(g) and g.number_of_edges() == 7, f"last step's tree: {last['edges']}"
    assert last["metrics"]["lambda2"] > 0


def test_faults_change_at_run_time_over_ctl_faults(tmp_path: Path, endpoint: str, leftovers: Leftovers) -> None:
    out = tmp_path / "run"
    ns = fresh_namespace(prefix="test")
    # long enough that the plan can be switched on, held for 10 steps and cleared while the run goes on (a step of
    # 8 robots over loopback takes ~0.3 s; each `swarm faults` call opens a Zenoh session, ~1 s)
    steps = 90
    run = subprocess.Popen([sys.executable, "-m", "swarm_agents.cli", "run", *SMALL8, "--steps", str(steps), "--out",
                            str(out), "--listen", endpoint, "--namespace", ns, "--quiet", "--agents-per-process", "4",
                            "--round-timeout-ms", "100"],
                           cwd=ROOT, env=ENV, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_rows(out, 5, run)
        on = swarm("faults", "--namespace", ns, "--connect", endpoint, "--mode", "client", "--drop", "0.3")
        assert on.returncode == 0, on.stderr
        switched_on = rows(out)
        wait_rows(out, switched_on + 10, run)
        off = swarm("faults", "--namespace", ns, "--connect", endpoint, "--mode", "client", "--clear")
        assert off.returncode == 0, off.stderr
        switched_off = rows(out)
        _, err = run.communicate(timeout=600)
        assert run.returncode == 0, err[-3000:]
    finally:
        if run.poll() is None:
            run.kill()
    assert not leftovers(endpoint, 20.0)
    drops = fault_drops(out)
    assert len(drops) == steps
    assert switched_off + 2 < steps, "the run ended before the clear could be seen"
    assert drops[4] == 0, "faults before any plan was sent"
    assert drops[switched_on + 9] > drops[switched_on], f"no drops while the plan was on: {drops}"
    # after the clear (give the plan a step to arrive): no more drops
    assert drops[-1] == drops[switched_off + 2], f"drops after the clear: {drops}"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["messages_dropped_by_fault"] == drops[-1] > 0


def test_30_percent_drops_and_50ms_delays_over_zenoh_stay_safe_and_connected(tmp_path: Path, endpoint: str,
                                                                              leftovers: Leftovers) -> None:
    """12 robots of paper48 in 4 agent processes, 30 steps, 30 % of agent-to-agent messages lost and the rest
    50 +- 20 ms late (30 ms + uniform [0, 40) ms), round deadline 100 ms: no collision, lambda2 > 0 (global and
    every subgroup) at every step, every step recorded; the fault layer did drop messages."""
    out = tmp_path / "run"
    res = swarm("run", "--scenario", "paper48", "--robots", "12", "--steps", "30", "--out", str(out), "--listen",
                endpoint, "--quiet", "--agents-per-process", "3", "--drop", "0.3", "--delay-ms", "30",
                "--jitter-ms", "40", "--round-timeout-ms", "100", timeout_s=2400.0)
    assert res.returncode == 0, res.stderr[-3000:]
    assert not leftovers(endpoint, 20.0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps_completed"] == 30 and rows(out) == 30
    assert summary["collisions"] == 0
    assert summary["messages_dropped_by_fault"] > 0
    steps = list(read_steps(out))
    assert len(steps) == 30
    bad = [s["step"] for s in steps if not (s["metrics"]["lambda2"] > 0 and s["metrics"]["lambda2_min_subgroup"] > 0)]
    assert not bad, f"lambda2 = 0 at steps {bad}"
