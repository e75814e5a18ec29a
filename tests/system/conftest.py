"""Fixtures shared by the system tests (real processes on loopback).

Test modules are imported with ``--import-mode=importlib``, so they cannot import helpers from here by name;
what is shared is offered as fixtures:

- ``endpoint``: a ``tcp/127.0.0.1:PORT`` on a port that was free a moment ago, unique to the test. Every
  process of a run names it on its command line, so on teardown whatever process still names it is killed
  (by pid: this test's processes only, also when the test failed);
- ``leftovers``: ``leftovers(marker, timeout_s)`` polls until no process names ``marker`` and returns the
  survivors (pid -> command line), to assert that a run left nothing behind.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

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
