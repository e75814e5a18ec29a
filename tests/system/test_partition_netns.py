"""A network partition between two hosts, made with nftables, mid-run; the swarm heals back into one tree.

Two network namespaces joined by a veth pair stand in for two hosts (as in ``test_multihost_netns``). Host A
(10.78.0.1): ``swarm router``, ``swarm sim`` and ``swarm agent --ids 0-3``; host B (10.78.0.2): ``swarm agent
--ids 4-7``, a client of A's router. Every process runs with a 1 s Zenoh lease. Once the run is a few steps in,
an nftables table in B's namespace drops every packet to and from A (both directions, all protocols); after
``CUT_STEPS`` more steps (or ``CUT_MAX_S`` seconds) the table is deleted.

What happens meanwhile: the router's lease on B's client sessions expires, B's liveliness tokens disappear, the
sim freezes robots 4-7 (a body where they stopped) and robots 0-3 carry on among themselves (PeerLost). When the
rule goes, B's client sessions reconnect to the router (client mode retries its router for ever), the tokens
come back, the sim unfreezes 4-7 and sends them the current step, and their host lets them jump to it (they
heard nothing for longer than its ``resync_after_s``). Pinned: the run completes with every step recorded; at the
end every robot commands again, the recorded tree spans all eight robots in one component, lambda2 > 0, and
robots 4-7 moved after the heal.

Root, ``ip netns`` and ``nft`` are needed; where any is missing the test is skipped and says why.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_server.recording import read_steps

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
ADDR_A, ADDR_B = "10.78.0.1", "10.78.0.2"
STEPS = 250  # once B is frozen the four robots of A run ~20 steps/s: B has some seconds to reconnect
CUT_AT = 8  # insert the rule once this many steps are recorded
CUT_STEPS = 15  # keep it for this many more recorded steps ...
CUT_MAX_S = 25.0  # ... or at most this long
TAIL = 10  # the final steps that must be whole again
LEASE_MS = "1000"
VethPair = Callable[[str, str], contextlib.AbstractContextManager[tuple[str, str]]]


def nft(netns: str, script: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", "netns", "exec", netns, "nft", "-f", "-"], input=script, capture_output=True,
                          text=True, timeout=30)


CUT = f"""table inet swpart {{
    chain input {{ type filter hook input priority 0; policy accept; ip saddr {ADDR_A} drop; }}
    chain output {{ type filter hook output priority 0; policy accept; ip daddr {ADDR_A} drop; }}
}}
"""
HEAL = "delete table inet swpart\n"


@contextlib.contextmanager
def _hosts_with_nftables(veth_pair: VethPair) -> Iterator[tuple[str, str]]:
    """Two hosts on one link where nftables can filter host B's traffic (else the test is skipped)."""
    if shutil.which("nft") is None:
        pytest.skip("nftables is not installed (`apt-get install nftables`): no way to cut the link")
    with veth_pair(ADDR_A, ADDR_B) as (ns_a, ns_b):
        probe = nft(ns_b, CUT)
        if probe.returncode != 0:
            pytest.skip(f"nftables cannot filter in a network namespace here: {probe.stderr.strip()}")
        assert nft(ns_b, HEAL).returncode == 0
        yield ns_a, ns_b


def recorded(out: Path) -> int:
    """Steps in metrics.csv so far (the sim flushes a row per step)."""
    try:
        with open(out / "metrics.csv", newline="") as fh:
            return max(0, sum(1 for _ in csv.reader(fh)) - 1)
    except FileNotFoundError:
        return 0


def components(n: int, edges: list[tuple[int, int]]) -> int:
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in edges:
        parent[find(a)] = find(b)
    return len({find(i) for i in range(n)})


def wait_steps(out: Path, sim: subprocess.Popen[bytes], at_least: int, timeout_s: float, log: Path) -> int:
    deadline = time.monotonic() + timeout_s
    while (n := recorded(out)) < at_least:
        if sim.poll() is not None:
            pytest.fail(f"the sim exited ({sim.returncode}) at step {n}: " + log.read_text()[-2000:])
        if time.monotonic() > deadline:
            pytest.fail(f"only {n} steps after {timeout_s} s: " + log.read_text()[-2000:])
        time.sleep(0.05)
    return n


def test_a_partition_between_hosts_heals_back_into_one_tree(veth_pair: VethPair, netns_processes: Any,
                                                            tmp_path: Path) -> None:
    with _hosts_with_nftables(veth_pair) as (ns_a, ns_b):
        try:
            _partition_and_heal(ns_a, ns_b, netns_processes.start, tmp_path)
        finally:
            netns_processes.kill()  # before the namespaces go


def _partition_and_heal(ns_a: str, ns_b: str, start: Any, tmp_path: Path) -> None:
    router = f"tcp/{ADDR_A}:7447"
    exp = ["--scenario", "small8", "--steps", str(STEPS), "--seed", "3", "--namespace", "swarm/partition-test",
           "--round-timeout-ms", "3000"]
    net = ["--mode", "client", "--connect", router, "--lease-ms", LEASE_MS]
    out = tmp_path / "run"
    sim_log = tmp_path / "sim.log"
    start(ns_a, tmp_path / "router.log", "router", "--listen", router, "--lease-ms", LEASE_MS)
    sim = start(ns_a, sim_log, "sim", *exp, *net, "--out", str(out), "--quiet", "--step-deadline-s", "10")
    start(ns_a, tmp_path / "agents-a.log", "agent", "--ids", "0-3", *exp, *net)
    agent_b = start(ns_b, tmp_path / "agents-b.log", "agent", "--ids", "4-7", *exp, *net)
    cut_step = wait_steps(out, sim, CUT_AT, 240.0, sim_log)
    cut = nft(ns_b, CUT)
    assert cut.returncode == 0, cut.stderr
    t_cut = time.monotonic()
    try:
        while recorded(out) < cut_step + CUT_STEPS and time.monotonic() - t_cut < CUT_MAX_S:
            assert sim.poll() is None, sim_log.read_text()[-2000:]
            time.sleep(0.05)
    finally:
        healed = nft(ns_b, HEAL)
    assert healed.returncode == 0, healed.stderr
    heal_step, cut_s = recorded(out), time.monotonic() - t_cut
    try:
        rc = sim.wait(300)
    except subprocess.TimeoutExpired:
        pytest.fail("the sim did not finish within 300 s of the heal: " + sim_log.read_text()[-2000:])
    assert rc == 0, sim_log.read_text()[-2000:]
    assert agent_b.wait(60) == 0, (tmp_path / "agents-b.log").read_text()[-2000:]
    print(f"\ncut at step {cut_step}, healed at step {heal_step} after {cut_s:.1f} s")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps_completed"] == STEPS
    steps = read_steps(out)
    assert [s["step"] for s in steps] == list(range(STEPS))
    assert heal_step < STEPS - TAIL, f"the run was nearly over when the partition healed ({heal_step} of {STEPS})"
    with open(out / "metrics.csv", newline="") as fh:
        lam = [float(r["lambda2"]) for r in csv.DictReader(fh)]
    b_log = (tmp_path / "agents-b.log").read_text()
    # B's robots stood still (no command: u = 0, or frozen) for some steps of the cut
    still = [s["step"] for s in steps[cut_step:heal_step + 1]
             if np.array_equal(np.asarray(s["truth"])[4:], np.asarray(steps[s["step"] - 1]["truth"])[4:])]
    assert still, "the partition had no visible effect"
    assert all(f"robot {r} rejoins at step" in b_log for r in range(4, 8)), \
        f"robots 4-7 never rejoined after the heal at step {heal_step} (B's session did not reconnect in time?): " \
        + b_log[-2000:]
    events = summary.get("robot_events")  # the sim's liveliness view, where it keeps one
    if events is not None:
        for r in range(4, 8):
            mine = [(e["event"], e["step"]) for e in events if e["robot"] == r]
            assert [ev for ev, _ in mine] == ["died", "rejoined"], mine
            assert cut_step <= mine[0][1] <= heal_step < mine[1][1] < STEPS - TAIL, (mine, cut_step, heal_step)
    for s in steps[-TAIL:]:
        edges = [(int(a), int(b)) for a, b in s["edges"]]
        assert s["missing"] == (), (s["step"], s["missing"], b_log[-2000:])
        assert components(8, edges) == 1, (s["step"], edges)
        assert lam[s["step"]] > 0, (s["step"], lam[s["step"]])
    moved = np.linalg.norm(np.asarray(steps[-1]["truth"])[4:] - np.asarray(steps[heal_step]["truth"])[4:], axis=1)
    assert (moved > 1e-6).all(), f"robots 4-7 did not move after the heal: {moved}"
