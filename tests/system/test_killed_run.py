"""A killed ``swarm run --transport zenoh`` keeps a readable recording of its finished steps, and leaves no
process behind.

The sim process (not the launcher) writes ``metrics.csv`` and ``recording.mcap``, a flushed row and a flushed
step at a time, the CSV row of a step just before its recording. Two kills, once ``metrics.csv`` has 20 rows:

- ``launcher``: SIGKILL of the ``swarm run`` process only. Its children (router, sim, agents, each in its own
  session) get SIGTERM from the kernel (``PR_SET_PDEATHSIG``), so the sim closes both files in order: the
  recording holds exactly the steps of ``metrics.csv``.
- ``sim``: SIGKILL of the sim process itself (the pid in ``run.json``). The launcher sees it die, exits with
  an error and stops the rest. The recording is cut off (no footer) and holds every step up to the last one
  whose recording was flushed: the steps of ``metrics.csv``, or all but its last row (killed between the two
  writes of one step).

Both: the recorded steps are 0..M-1 with no gap, their metrics equal the CSV rows, and within a bounded wait
no process of the run (found by the run's unique endpoint in its command line) is left.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_server.recording import read_recording
from sim_server.rundir import CSV_COLUMNS
from swarm_agents.runtime.launcher import free_port
from swarm_agents.runtime.processes import processes_with

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
ROWS_BEFORE_KILL = 20
EXIT_WAIT_S = 20.0


def csv_rows(path: Path) -> list[list[str]]:
    """The complete data rows of metrics.csv (a row cut off by a kill, without its newline, is left out)."""
    if not path.exists():
        return []
    lines = path.read_text().split("\n")
    assert lines[0] == ",".join(CSV_COLUMNS)
    return [line.split(",") for line in lines[1:-1]]  # the last item is "" or a cut-off row


def wait_for_rows(path: Path, count: int, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while len(csv_rows(path)) < count:
        assert proc.poll() is None, f"the run exited with {proc.returncode} before {count} steps"
        assert time.monotonic() < deadline, f"fewer than {count} rows in {path} after {timeout_s} s"
        time.sleep(0.1)


def wait_gone(pids: dict[int, str], endpoint: str, timeout_s: float) -> dict[int, str]:
    """Poll until none of ``pids`` nor any other process naming ``endpoint`` lives; return the survivors."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = processes_with(endpoint)
        left.update({p: c for p, c in pids.items() if Path(f"/proc/{p}").exists() and p in processes_with(c)})
        if not left or time.monotonic() >= deadline:
            return left
        time.sleep(0.1)


def same(csv_value: str, recorded: object) -> bool:
    """A CSV number against the recording's (which stores a non-finite float as null, read back as nan)."""
    value = float(csv_value)
    assert isinstance(recorded, int | float)
    if not math.isfinite(value):
        return math.isnan(recorded) or recorded == value
    return value == recorded


@pytest.mark.parametrize("victim", ["launcher", "sim"])
def test_a_killed_run_keeps_every_finished_step_and_no_process(tmp_path: Path, victim: str) -> None:
    out = tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # unique to this run: every child names it in its argv
    argv = [sys.executable, "-m", "swarm_agents.cli", "run", "--transport", "zenoh", "--scenario", "small8",
            "--steps", "200", "--seed", "0", "--out", str(out), "--quiet", "--listen", endpoint]
    with open(tmp_path / "launcher.log", "wb") as log:
        launcher = subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                    env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    children: dict[int, str] = {}
    try:
        wait_for_rows(out / "metrics.csv", ROWS_BEFORE_KILL, launcher, 180.0)
        children = {p: c for p, c in processes_with(endpoint).items() if p != launcher.pid}
        roles = sorted(c.split("swarm_agents.cli ")[1].split()[0] for c in children.values())
        assert roles == ["agent"] * 4 + ["router", "sim"], children
        if victim == "launcher":
            os.kill(launcher.pid, signal.SIGKILL)
            assert launcher.wait(10) == -signal.SIGKILL
        else:
            sim_pid = json.loads((out / "run.json").read_text())["sim_pid"]
            assert sim_pid in children
            os.kill(sim_pid, signal.SIGKILL)
            assert launcher.wait(60) != 0  # it reports the dead sim and stops the others
        left = wait_gone(children, endpoint, EXIT_WAIT_S)
        assert not left, f"still running {EXIT_WAIT_S} s after the kill of the {victim}: {left}"
    finally:  # this run's processes only, by pid
        if launcher.poll() is None:
            launcher.kill()
        for pid in processes_with(endpoint):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        launcher.wait(10)

    rows = csv_rows(out / "metrics.csv")
    recording = read_recording(out)
    steps = [s["step"] for s in recording.steps]
    assert len(rows) >= ROWS_BEFORE_KILL
    assert [int(r[0]) for r in rows] == list(range(len(rows)))
    assert steps == list(range(len(steps)))  # from step 0, no gap
    if victim == "launcher":
        assert len(steps) == len(rows)  # the sim stopped on SIGTERM and closed both files
    else:
        assert not recording.finished  # cut off: no footer
        assert len(rows) - 1 <= len(steps) <= len(rows)
    for row, rec in zip(rows, recording.steps, strict=False):
        for name, value in zip(CSV_COLUMNS[1:], row[1:], strict=True):
            assert same(value, rec["metrics"][name]), (rec["step"], name, value, rec["metrics"][name])
        assert rec["truth"].shape == (8, 2) and rec["missing"] == ()
