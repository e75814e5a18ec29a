"""``swarm run --dashboard``: the live dashboard as a child process for the length of one run.

``check_port(host, port)`` fails fast (``DashboardChildError``, one line) when the web port is taken, before
anything of the run starts. ``RunDashboard(run_dir, port)`` starts ``swarm dashboard RUN_DIR --wait-run-s S``
at once, so the child's imports overlap the swarm's start; the child waits for ``run.json`` (written by the
sim when every robot is up, just before step 0), joins the run's namespace at the endpoints it names, and
serves the page. Its output goes to ``RUN_DIR/logs/dashboard.log``; the page's URL is printed on stderr as
soon as it serves. ``stop()`` ends it (SIGTERM to its process group, SIGKILL after a grace period) and reaps
it; the kernel also sends it SIGTERM if the run's process dies first (``PR_SET_PDEATHSIG``), so it never
outlives the run. A dashboard that fails (e.g. the port was taken meanwhile) is reported in one line; the run
goes on without it.

``with_dashboard(run, opts, port)`` wraps a run function (``run_zenoh``) with all of that.
Kept out: the run itself (``swarm_agents.runtime``), the dashboard (:mod:`.service`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, Final, TypeVar

__all__ = ["DashboardChildError", "RunDashboard", "check_port", "with_dashboard"]

GRACE_S: Final = 10.0
"""How long the child has to exit after SIGTERM before SIGKILL."""
SERVING: Final = "dashboard: serving "
"""The line the child prints once the page is served (``service.run_dashboard``)."""

T = TypeVar("T")


class DashboardChildError(RuntimeError):
    """``--dashboard`` cannot be honoured; the message is one line that says what to do."""


def check_port(host: str, port: int) -> None:
    """Raise ``DashboardChildError`` if ``host:port`` cannot be bound now (0: any free port, always fine)."""
    if not 0 <= port <= 65535:
        raise DashboardChildError(f"--dashboard-port: must be 0..65535, got {port}")
    if port == 0:
        return
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((host, port))
        except OSError as exc:
            raise DashboardChildError(f"--dashboard-port {port}: cannot serve on {host}:{port} "
                                      f"({exc.strerror or exc}); pass another port, or 0 for any free one") from None


class RunDashboard:
    """``swarm dashboard RUN_DIR`` as a child process (see the module docstring)."""

    def __init__(self, run_dir: Path, port: int, host: str = "127.0.0.1", wait_s: float = 600.0,
                 python: str = sys.executable, stream: IO[str] | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.port = port
        self.host = host
        self.wait_s = wait_s
        self.python = python
        self.stream = stream if stream is not None else sys.stderr
        self.proc: subprocess.Popen[bytes] | None = None
        self.url: str | None = None
        self.log_path = self.run_dir / "logs" / "dashboard.log"
        self.last_line = ""
        self._reader: threading.Thread | None = None
        self._stopping = False

    @property
    def planned_url(self) -> str:
        """Where the page will be (known before the child serves unless the port is 0)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> None:
        """Start the child; returns at once (the page comes up when the swarm is)."""
        from swarm_agents.runtime.logs import child_flags
        from swarm_agents.runtime.node import CHILD_ENV, set_parent_death_signal

        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        argv = [self.python, "-m", "swarm_agents.cli", *child_flags(), "dashboard", str(self.run_dir),
                "--host", self.host, "--port", str(self.port), "--wait-run-s", repr(self.wait_s)]
        self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, env={**os.environ, **CHILD_ENV},
                                     start_new_session=True, preexec_fn=set_parent_death_signal)
        self._reader = threading.Thread(target=self._pump, name="dashboard-log", daemon=True)
        self._reader.start()
        where = "any free port" if self.port == 0 else self.planned_url
        self._say(f"dashboard on {where} once the swarm is up (log {self.log_path})")

    def _say(self, text: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            print(f"swarm run: {text}", file=self.stream, flush=True)

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        with open(self.log_path, "ab") as log:
            for raw in self.proc.stdout:
                log.write(raw)
                log.flush()
                line = raw.decode("utf-8", "replace").strip()
                if line:
                    self.last_line = line
                if line.startswith(SERVING):
                    self.url = line[len(SERVING):].split(" ", 1)[0]
                    self._say(f"dashboard serving {self.url} (it stops when the run ends)")
        code = self.proc.wait()
        if not self._stopping and code != 0:
            self._say(f"warning: the dashboard exited with code {code} ({self.last_line or 'no output'}); "
                      "the run goes on without it")

    def stop(self) -> int | None:
        """End the child and reap it; its exit code (None if it never started)."""
        proc = self.proc
        if proc is None:
            return None
        self._stopping = True
        if proc.poll() is None:
            _signal_group(proc, signal.SIGTERM)
            try:
                proc.wait(GRACE_S)
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait(GRACE_S)
        if self._reader is not None:
            self._reader.join(GRACE_S)
        if proc.stdout is not None:
            proc.stdout.close()
        return proc.returncode

    def __enter__(self) -> RunDashboard:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _signal_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


def with_dashboard(run: Callable[[Any], T], opts: Any, port: int, host: str = "127.0.0.1",
                   wait_s: float = 600.0) -> T:
    """``run(opts)`` with a dashboard child serving it on ``host:port`` (``opts``: a ``RunOptions``).

    Resolves the run directory first (``opts.out`` or the default one ``prepare`` picks) so the child knows
    where ``run.json`` will appear. Raises ``DashboardChildError`` if the port is taken; ``run``'s own errors
    pass through after the child is stopped."""
    from swarm_agents.runtime.run import prepare

    check_port(host, port)
    if opts.out is None:
        opts = dataclasses.replace(opts, out=prepare(opts).out)
    with RunDashboard(Path(opts.out), port, host, wait_s):
        return run(opts)
