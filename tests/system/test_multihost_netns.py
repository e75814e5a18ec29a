"""Across machines: two network namespaces joined by a veth pair stand in for two hosts.

Host A (10.77.0.1): ``swarm router``, ``swarm sim`` and ``swarm agent --ids 0-3``; host B (10.77.0.2):
``swarm agent --ids 4-7``, whose only way to the swarm is ``--connect tcp/10.77.0.1:7447`` over the veth link.
The run completes and, lockstep being deterministic, ends where the in-memory run with the same seed does.
The namespaces are created and removed by the test (root needed); where ``ip netns add`` fails the test is
skipped and says why.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
ADDR_A, ADDR_B = "10.77.0.1", "10.77.0.2"
STEPS = 20
VethPair = Callable[[str, str], contextlib.AbstractContextManager[tuple[str, str]]]


def test_agents_on_two_hosts_run_the_swarm_over_the_veth_link(veth_pair: VethPair, netns_processes: Any,
                                                              tmp_path: Path) -> None:
    with veth_pair(ADDR_A, ADDR_B) as (ns_a, ns_b):
        try:
            _run_on_two_hosts(ns_a, ns_b, netns_processes.start, tmp_path)
        finally:
            netns_processes.kill()  # before the namespaces go


def _run_on_two_hosts(ns_a: str, ns_b: str, start: Any, tmp_path: Path) -> None:
    router = f"tcp/{ADDR_A}:7447"
    exp = ["--scenario", "small8", "--steps", str(STEPS), "--seed", "5", "--namespace", "swarm/netns-test"]
    net = ["--mode", "client", "--connect", router]
    out = tmp_path / "run"
    start(ns_a, tmp_path / "router.log", "router", "--listen", router)
    sim = start(ns_a, tmp_path / "sim.log", "sim", *exp, *net, "--out", str(out), "--quiet")
    start(ns_a, tmp_path / "agents-a.log", "agent", "--ids", "0-3", *exp, *net)
    agent_b = start(ns_b, tmp_path / "agents-b.log", "agent", "--ids", "4-7", *exp, *net)
    try:
        rc = sim.wait(300)
    except subprocess.TimeoutExpired:
        pytest.fail("the sim did not finish within 300 s: " + (tmp_path / "sim.log").read_text()[-2000:])
    assert rc == 0, (tmp_path / "sim.log").read_text()[-2000:]
    assert agent_b.wait(60) == 0, (tmp_path / "agents-b.log").read_text()[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps_completed"] == STEPS and summary["missing_commands"] == 0
    assert json.loads((out / "run.json").read_text())["endpoints"] == [router]
    mem = tmp_path / "memory"
    done = subprocess.run([sys.executable, "-m", "swarm_agents.cli", "run", "--transport", "memory", *exp[:6],
                           "--out", str(mem), "--quiet"], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    reference = json.loads((mem / "summary.json").read_text())
    np.testing.assert_allclose(np.array(summary["final_positions"]), np.array(reference["final_positions"]),
                               rtol=0, atol=1e-9)
    assert "robots 4-7 up" in (tmp_path / "agents-b.log").read_text()
