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
import secrets
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
ADDR_A, ADDR_B = "10.77.0.1", "10.77.0.2"
STEPS = 20


def ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str]]:
    tag = secrets.token_hex(3)
    ns_a, ns_b, veth_a, veth_b = f"swt-a{tag}", f"swt-b{tag}", f"swa{tag}", f"swb{tag}"
    made: list[str] = []
    try:
        first = ip("netns", "add", ns_a)
        if first.returncode != 0:
            pytest.skip(f"cannot create network namespaces here (`ip netns add` failed: {first.stderr.strip()})")
        made.append(ns_a)
        for cmd in (["netns", "add", ns_b], ["link", "add", veth_a, "type", "veth", "peer", "name", veth_b],
                    ["link", "set", veth_a, "netns", ns_a], ["link", "set", veth_b, "netns", ns_b],
                    ["-n", ns_a, "addr", "add", f"{ADDR_A}/24", "dev", veth_a],
                    ["-n", ns_b, "addr", "add", f"{ADDR_B}/24", "dev", veth_b],
                    ["-n", ns_a, "link", "set", veth_a, "up"], ["-n", ns_b, "link", "set", veth_b, "up"],
                    ["-n", ns_a, "link", "set", "lo", "up"], ["-n", ns_b, "link", "set", "lo", "up"]):
            done = ip(*cmd)
            assert done.returncode == 0, f"ip {' '.join(cmd)}: {done.stderr}"
            if cmd[:2] == ["netns", "add"]:
                made.append(cmd[2])
        yield ns_a, ns_b
    finally:
        for ns in made:  # removes the veth pair with it
            ip("netns", "del", ns)


@contextlib.contextmanager
def processes() -> Iterator[list[subprocess.Popen[bytes]]]:
    procs: list[subprocess.Popen[bytes]] = []
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


def start(procs: list[subprocess.Popen[bytes]], netns: str, log: Path, *args: str) -> subprocess.Popen[bytes]:
    fh = open(log, "wb")  # noqa: SIM115 (owned by the process for its lifetime)
    p = subprocess.Popen(["ip", "netns", "exec", netns, sys.executable, "-m", "swarm_agents.cli", *args], cwd=ROOT,
                         env=ENV, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    fh.close()
    procs.append(p)
    return p


def test_agents_on_two_hosts_run_the_swarm_over_the_veth_link(two_hosts: tuple[str, str], tmp_path: Path) -> None:
    ns_a, ns_b = two_hosts
    router = f"tcp/{ADDR_A}:7447"
    exp = ["--scenario", "small8", "--steps", str(STEPS), "--seed", "5", "--namespace", "swarm/netns-test"]
    net = ["--mode", "client", "--connect", router]
    out = tmp_path / "run"
    with processes() as procs:
        start(procs, ns_a, tmp_path / "router.log", "router", "--listen", router)
        sim = start(procs, ns_a, tmp_path / "sim.log", "sim", *exp, *net, "--out", str(out), "--quiet")
        start(procs, ns_a, tmp_path / "agents-a.log", "agent", "--ids", "0-3", *exp, *net)
        agent_b = start(procs, ns_b, tmp_path / "agents-b.log", "agent", "--ids", "4-7", *exp, *net)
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
