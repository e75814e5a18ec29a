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

import contextlib
import os
import signal
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def processes_with(text: str) -> dict[int, str]:
    """Live (not zombie) processes other than this one whose command line contains ``text``."""
    found: dict[int, str] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().rpartition(")")[2].split()[0]
        except OSError:
            continue  # exited meanwhile
        if text in cmdline and state != "Z":
            found[int(entry.name)] = cmdline
    return found


def wait_gone(marker: str, timeout_s: float) -> dict[int, str]:
    """Poll until no process names ``marker``; return those still alive after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while (left := processes_with(marker)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def kill_all(marker: str) -> None:
    """SIGCONT then SIGKILL every process naming ``marker`` (a stopped process is killed as well)."""
    for pid in processes_with(marker):
        for sig in (signal.SIGCONT, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)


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
