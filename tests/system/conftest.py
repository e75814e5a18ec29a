"""Fixtures shared by the system tests (real processes on loopback).

Test modules are imported with ``--import-mode=importlib``, so they cannot import helpers from here by name;
what is shared is offered as fixtures:

- ``endpoint``: a ``tcp/127.0.0.1:PORT`` on a port that was free a moment ago, unique to the test. Every
  process of a run names it on its command line, so on teardown whatever process still names it is killed
  (by pid: this test's processes only, also when the test failed);
- ``leftovers``: ``leftovers(marker, timeout_s)`` polls until no process names ``marker`` and returns the
  survivors (pid -> command line), to assert that a run left nothing behind;
- ``veth_pair``: ``with veth_pair(addr_a, addr_b) as (ns_a, ns_b)``, two network namespaces on one veth link
  (created and removed by the test; skipped where that is not allowed);
- ``netns_processes``: ``.start(netns, log, *swarm_args)`` runs a ``swarm`` role inside a namespace; every
  process is SIGKILLed on teardown.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from swarm_agents.runtime.launcher import free_port
from swarm_agents.runtime.processes import kill_all, wait_gone


@pytest.fixture
def endpoint() -> Iterator[str]:
    """A unique loopback endpoint; its processes are killed on teardown (see the module docstring)."""
    where = f"tcp/127.0.0.1:{free_port()}"
    try:
        yield where
    finally:
        kill_all(where)


@pytest.fixture
def leftovers() -> Callable[[str, float], dict[int, str]]:
    return wait_gone


# ------------------------------------------------------------------------------------- network namespaces

ROOT = Path(__file__).resolve().parents[2]
CHILD_ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


@contextlib.contextmanager
def _veth_pair(addr_a: str, addr_b: str) -> Iterator[tuple[str, str]]:
    """Two fresh network namespaces joined by a veth pair (``addr_a``/24 and ``addr_b``/24), removed on exit;
    skips the test where namespaces cannot be created (no root)."""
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
                    ["-n", ns_a, "addr", "add", f"{addr_a}/24", "dev", veth_a],
                    ["-n", ns_b, "addr", "add", f"{addr_b}/24", "dev", veth_b],
                    ["-n", ns_a, "link", "set", veth_a, "up"], ["-n", ns_b, "link", "set", veth_b, "up"],
                    ["-n", ns_a, "link", "set", "lo", "up"], ["-n", ns_b, "link", "set", "lo", "up"]):
            done = ip(*cmd)
            assert done.returncode == 0, f"ip {' '.join(cmd)}: {done.stderr}"
            if cmd[:2] == ["netns", "add"]:
                made.append(cmd[2])
        yield ns_a, ns_b
    finally:
        for ns in made:  # removes the veth pair (and any nftables table in it) with it
            ip("netns", "del", ns)


@pytest.fixture
def veth_pair() -> Callable[[str, str], contextlib.AbstractContextManager[tuple[str, str]]]:
    """``with veth_pair(addr_a, addr_b) as (ns_a, ns_b)``: two hosts on one link (see ``_veth_pair``)."""
    return _veth_pair


class NetnsProcesses:
    """``swarm`` role processes started inside network namespaces; all SIGKILLed (by process group) on exit."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, netns: str, log: Path, *args: str) -> subprocess.Popen[bytes]:
        fh = open(log, "wb")  # noqa: SIM115 (owned by the process for its lifetime)
        p = subprocess.Popen(["ip", "netns", "exec", netns, sys.executable, "-m", "swarm_agents.cli", *args],
                             cwd=ROOT, env=CHILD_ENV, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
        fh.close()
        self.procs.append(p)
        return p

    def kill(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


@pytest.fixture
def netns_processes() -> Iterator[NetnsProcesses]:
    procs = NetnsProcesses()
    try:
        yield procs
    finally:
        procs.kill()
