"""Finding this machine's processes by what their command line names (Linux ``/proc``).

Every process of a run names the run's endpoint or namespace on its command line, so a supervisor or a test
can find what a run left behind, wait for it to go, or kill it, without touching anyone else's processes.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path


def processes_with(text: str) -> dict[int, str]:
    """Live (not zombie) processes other than this one whose command line contains ``text``: pid -> line."""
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
