"""Robots without the sim: 8 `swarm agent --pose-key/--cmd-key` processes against a toy driver process.

The driver (examples/toy_driver.py) is not the sim server: plain zenoh + msgpack, it integrates commands and
publishes each robot's noisy pose on that robot's key only; no radio model, no links, no telemetry. The agents
close their rounds on a slot clock, know their neighbours from the beacons they hear, and their obstacles and
targets from the scenario file. Reference: the driver's own truth, judged here with networkx (connectivity of
the R_c graph, globally and per subgroup) and plain distances (collisions), independently of the project's
metrics; and the robots' progress towards their targets (they did move).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import IO

import networkx as nx
import numpy as np
import pytest

from sim_server.scenario import load_scenario, targets
from transport.keyexpr import fresh_namespace

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
       "PYTHONUNBUFFERED": "1"}
STEPS = 100
N = 8


def _graph(x: np.ndarray, nodes: list[int], range_m: float) -> nx.Graph:
    g = nx.Graph()
    g.add_nodes_from(nodes)
    for a in nodes:
        for b in nodes:
            if a < b and float(np.hypot(*(x[a] - x[b]))) <= range_m:
                g.add_edge(a, b)
    return g


def test_eight_agents_and_a_toy_driver_stay_safe_and_connected_for_100_steps(tmp_path: Path, endpoint: str) -> None:
    ns = fresh_namespace()
    logs = tmp_path / "logs"
    logs.mkdir()
    procs: list[subprocess.Popen[str]] = []
    files: list[IO[str]] = []

    def start(name: str, *argv: str) -> subprocess.Popen[str]:
        fh = open(logs / f"{name}.log", "w")  # noqa: SIM115 (closed with the processes below)
        files.append(fh)
        p = subprocess.Popen([sys.executable, *argv], cwd=ROOT, env=ENV, text=True, stdout=fh, stderr=fh)
        procs.append(p)
        return p

    try:
        start("router", "-m", "swarm_agents.cli", "router", "--listen", endpoint)
        for i in range(N):
            start(f"agent-{i}", "-m", "swarm_agents.cli", "agent", "--id", str(i), "--scenario", "small8",
                  "--mode", "client", "--connect", endpoint, "--namespace", ns, "--lease-ms", "2000",
                  "--pose-key", f"{ns}/robot/{{id}}/pose", "--cmd-key", f"{ns}/robot/{{id}}/cmd",
                  "--slot-ms", "300")
        out = tmp_path / "truth.json"
        driver = start("driver", "examples/toy_driver.py", "--scenario", "small8", "--connect", endpoint,
                       "--pose-key", f"{ns}/robot/{{id}}/pose", "--cmd-key", f"{ns}/robot/{{id}}/cmd",
                       "--steps", str(STEPS), "--out", str(out))
        assert driver.wait(timeout=900) == 0, (logs / "driver.log").read_text()[-2000:]
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=15)
        for fh in files:
            fh.close()
    agent_log = (logs / "agent-0.log").read_text()
    assert "without the sim" in agent_log, agent_log[-2000:]
    run = json.loads(out.read_text())
    truth = np.asarray(run["truth"])
    assert truth.shape == (STEPS + 1, N, 2)
    missed = sum(len(m) for m in run["missing"])
    assert missed == 0, f"the driver missed {missed} commands: {run['missing']}"
    groups = run["groups"]
    diameter = run["robot_diameter_m"]
    for k, x in enumerate(truth):
        d = np.hypot(*(x[:, None, :] - x[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        assert d.min() > diameter, f"step {k}: robots collided ({d.min():.4f} m)"
        for o in run["obstacles"]:
            assert np.hypot(*(x - np.asarray(o)).T).min() > run["obstacle_radius_m"], f"step {k}: obstacle hit"
        assert nx.is_connected(_graph(x, list(range(N)), run["range_m"])), f"step {k}: swarm disconnected"
        for g in set(groups):
            members = [i for i in range(N) if groups[i] == g]
            assert nx.is_connected(_graph(x, members, run["range_m"])), f"step {k}: subgroup {g} disconnected"
    closest = min(float(np.min(np.hypot(*(x[:, None, :] - x[None, :, :]).transpose(2, 0, 1)) + 9 * np.eye(N)))
                  for x in truth)
    lam2 = min(float(nx.algebraic_connectivity(_graph(x, list(range(N)), run["range_m"]), method="tracemin_lu"))
               for x in truth)
    print(f"\nno-sim run: {STEPS} steps, closest pair {closest:.4f} m, min lambda2 {lam2:.4f}, "
          f"{(logs / 'driver.log').read_text().strip().splitlines()[-1]}")
    scenario = load_scenario("small8")
    goal = targets(scenario, STEPS)
    start_d = np.hypot(*(truth[0] - targets(scenario, 0)).T).mean()
    end_d = np.hypot(*(truth[-1] - goal).T).mean()
    assert end_d < start_d, f"the robots did not make progress towards their targets ({start_d} -> {end_d})"
