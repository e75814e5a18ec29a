"""Two hosts, two routers: the router mesh carries a 100-robot swarm between two network namespaces.

Two network namespaces joined by a veth pair stand in for two hosts (as in ``test_multihost_netns``, the
one-router version). Host A (10.77.1.1): ``swarm router`` on ``tcp/10.77.1.1:7447``, ``swarm sim`` (a client of
that router) and ``swarm agent --ids 0-24`` and ``--ids 25-49``; host B (10.77.1.2): a second ``swarm router`` on
``tcp/10.77.1.2:7447`` that ``--connect``s to router A, and ``swarm agent --ids 50-74`` and ``--ids 75-99``.
Every agent is a client of its own host's router only: B's robots reach the sim and A's robots only through
router B forwarding to router A (client sessions do not forward for each other; routers do). The scenario is
the generated ``grid`` at 100 robots, dec-lct, 30 steps.

Pinned: the run completes (every step, no missing command); lockstep being deterministic, it ends where the
in-memory run with the same seed and options does (final positions within 1e-9); the swarm stays connected at
every step (``lambda2`` and ``lambda2_min_subgroup`` of metrics.csv > 0); B's agents came up, their command
lines name router B's endpoint only, and while the run goes every TCP connection of B's namespace to host A
is router B's.

Every process (and the in-memory reference) runs with ``--control step_round_budget=20``. Without a budget a
step of this swarm takes about 53 message rounds (the beacon, ~12 tree rounds, C-ADMM's 40 iterations) and the
test took ~170 s on two cores (the Zenoh run ~105 s, the in-memory reference ~90 s on its own), beyond what the
system suite can spend on it. With 20 rounds the tree agreement is not cut (it needs ~12) and C-ADMM gets what
is left; the test takes ~75 s. A budgeted lockstep run is still the same function of the seed in memory and
over Zenoh (docs/algorithms.md, "The step budget"), and what this test pins is the router mesh carrying the
swarm between hosts, not how close C-ADMM gets to its optimum in a step. The in-memory reference (~40 s alone) runs
alongside the Zenoh run in a process of its own and ends ~25 s after it.

The namespaces are created and removed by the test (root needed); where ``ip netns add`` fails the test is
skipped and says why.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
ADDR_A, ADDR_B = "10.77.1.1", "10.77.1.2"
ROUTER_A, ROUTER_B = f"tcp/{ADDR_A}:7447", f"tcp/{ADDR_B}:7447"
ROBOTS, STEPS = 100, 30
IDS_A, IDS_B = ("0-24", "25-49"), ("50-74", "75-99")
EXP = ["--scenario", "grid", "--robots", str(ROBOTS), "--method", "dec-lct", "--steps", str(STEPS), "--seed", "5",
       "--control", "step_round_budget=20"]
VethPair = Callable[[str, str], contextlib.AbstractContextManager[tuple[str, str]]]


def test_two_routers_carry_the_swarm_between_two_hosts(veth_pair: VethPair, netns_processes: Any,
                                                       tmp_path: Path) -> None:
    with veth_pair(ADDR_A, ADDR_B) as (ns_a, ns_b):
        try:
            _run_on_two_routers(ns_a, ns_b, netns_processes.start, tmp_path)
        finally:
            netns_processes.kill()  # before the namespaces go


def _wait_for_line(log: Path, text: str, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in log.read_text(errors="replace"):
        if proc.poll() is not None or time.monotonic() > deadline:
            pytest.fail(f"no {text!r} in {log.name} (exit {proc.poll()}): {log.read_text(errors='replace')[-2000:]}")
        time.sleep(0.1)


def _endpoints(args: list[str]) -> set[str]:
    return {a for a in args if re.match(r"^[a-z0-9-]+/\S+:\d+$", a)}


def _tcp_to(netns: str, addr: str) -> dict[int, list[str]]:
    """Established TCP connections in ``netns`` whose peer is ``addr``, by owning pid."""
    done = subprocess.run(["ip", "netns", "exec", netns, "ss", "-tnpH", "state", "established"],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    owners: dict[int, list[str]] = {}
    for line in done.stdout.splitlines():
        fields = line.split()  # Recv-Q Send-Q Local Peer Process (state is filtered, so not shown)
        if len(fields) >= 4 and fields[3].rsplit(":", 1)[0] == addr:
            for pid in re.findall(r"pid=(\d+)", line):
                owners.setdefault(int(pid), []).append(line)
    return owners


def _run_on_two_routers(ns_a: str, ns_b: str, start: Any, tmp_path: Path) -> None:
    exp = [*EXP, "--namespace", "swarm/router-mesh-test"]
    out, mem = tmp_path / "run", tmp_path / "memory"
    # the in-memory reference, alongside the Zenoh run (one process on its own; lockstep does not race it)
    reference_run = subprocess.Popen([sys.executable, "-m", "swarm_agents.cli", "run", "--transport", "memory",
                                      *EXP, "--out", str(mem), "--quiet"], cwd=ROOT, env=ENV,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        router_a = start(ns_a, tmp_path / "router-a.log", "router", "--listen", ROUTER_A)
        _wait_for_line(tmp_path / "router-a.log", "listening on", router_a, 60)
        router_b = start(ns_b, tmp_path / "router-b.log", "router", "--listen", ROUTER_B, "--connect", ROUTER_A)
        _wait_for_line(tmp_path / "router-b.log", "listening on", router_b, 60)
        net_a, net_b = ["--mode", "client", "--connect", ROUTER_A], ["--mode", "client", "--connect", ROUTER_B]
        sim = start(ns_a, tmp_path / "sim.log", "sim", *exp, *net_a, "--out", str(out), "--quiet")
        for ids in IDS_A:
            start(ns_a, tmp_path / f"agents-{ids}.log", "agent", "--ids", ids, *exp, *net_a)
        agents_b = [start(ns_b, tmp_path / f"agents-{ids}.log", "agent", "--ids", ids, *exp, *net_b)
                    for ids in IDS_B]
        for p in agents_b:
            assert _endpoints(p.args) == {ROUTER_B}, p.args  # B's agents are told of router B only
        deadline = time.monotonic() + 300
        while not (out / "run.json").exists():  # written once every robot's token is up: the swarm is joined
            if sim.poll() is not None or time.monotonic() > deadline:
                pytest.fail("the sim never saw every robot: " + (tmp_path / "sim.log").read_text()[-2000:])
            time.sleep(0.2)
        to_a = _tcp_to(ns_b, ADDR_A)  # B's traffic to host A goes over router B's link, nobody else's
        assert set(to_a) == {router_b.pid}, to_a
        try:
            rc = sim.wait(300)
        except subprocess.TimeoutExpired:
            pytest.fail("the sim did not finish within 300 s: " + (tmp_path / "sim.log").read_text()[-2000:])
        assert rc == 0, (tmp_path / "sim.log").read_text()[-2000:]
        for p, ids in zip(agents_b, IDS_B, strict=True):
            log_b = (tmp_path / f"agents-{ids}.log").read_text()
            assert p.wait(60) == 0, log_b[-2000:]
            assert f"robots {ids} up" in log_b, log_b[-2000:]
        summary = json.loads((out / "summary.json").read_text())
        assert summary["steps_completed"] == STEPS and summary["missing_commands"] == 0
        assert summary["n_robots"] == ROBOTS
        assert json.loads((out / "run.json").read_text())["endpoints"] == [ROUTER_A]
        with open(out / "metrics.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert [int(r["step"]) for r in rows] == list(range(STEPS))
        for column in ("lambda2", "lambda2_min_subgroup"):
            low = [(int(r["step"]), r[column]) for r in rows if not float(r[column]) > 0]
            assert not low, f"{column} not > 0 at steps {low}"
        _, err = reference_run.communicate(timeout=300)
        assert reference_run.returncode == 0, err.decode(errors="replace")[-2000:]
    finally:
        if reference_run.poll() is None:
            reference_run.kill()
            reference_run.wait(10)
    reference = json.loads((mem / "summary.json").read_text())
    np.testing.assert_allclose(np.array(summary["final_positions"]), np.array(reference["final_positions"]),
                               rtol=0, atol=1e-9)
