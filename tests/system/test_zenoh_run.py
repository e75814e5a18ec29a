"""``swarm run --transport zenoh`` end to end: real router, sim and agent processes on loopback.

- small8, sim + 8 single-agent processes, 60 steps: exit 0, every step in metrics.csv and in recording.mcap
  (read back with the project reader and with the ``mcap`` library), lambda2 > 0 at every step, no round
  deadline fired, run.json written with what an outside session needs;
- lockstep determinism: small8, 30 steps, robots packed 3 to a process, against the in-memory bus with the
  same seed: the same final positions (within 1e-9) and the same per-step metrics;
- the central reference over Zenoh (a planner process) equals its in-memory run;
- Ctrl-C (SIGINT to the launcher) stops every process of the run;
- user mistakes (unknown scenario, bad endpoint, missing agents, unreachable router) are one line, exit 2;
- slow: paper48 with 48 single-agent processes, STEPS_48 steps: completes, lambda2 > 0 at every step.

Every test cleans up its processes by pid (found by the run's unique endpoint or namespace in their command
lines), also on failure.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from sim_server.recording import read_steps
from swarm_agents.runtime.launcher import free_port
from swarm_agents.runtime.processes import processes_with, wait_gone
from transport.keyexpr import fresh_namespace

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
STEPS_48 = 10
"""paper48 over 48 agent processes runs 5-17 s per step on 2 cores (13-17 s on 2026-12-17: 60 steps ran out of
the 850 s budget). The property is that 48 single-robot processes find each other and keep the graph connected
step after step; 10 of the 250 steps show it (20 took 225 s of CI's time, 2026-12-18)."""
METRIC_COLUMNS = ("safety_margin", "robot_margin", "obstacle_margin", "lambda2", "lambda2_min_subgroup",
                  "perturbation", "task_distance", "tree_edges", "infeasible_robots", "admm_iterations_max",
                  "missing_commands")  # every column but the wall time


@contextlib.contextmanager
def reaped(marker: str) -> Iterator[None]:
    """On the way out, SIGKILL whatever process still names ``marker`` (this test's processes only)."""
    try:
        yield
    finally:
        for pid in processes_with(marker):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def swarm(*args: str, timeout_s: float = 600.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "swarm_agents.cli", *args], cwd=ROOT, env=ENV, text=True,
                          capture_output=True, timeout=timeout_s)


def run_zenoh(out: Path, *args: str, timeout_s: float = 600.0) -> subprocess.CompletedProcess[str]:
    """``swarm run`` over Zenoh with a unique endpoint (to find and reap its processes)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with reaped(endpoint):
        done = swarm("run", "--transport", "zenoh", "--out", str(out), "--listen", endpoint, "--quiet", *args,
                     timeout_s=timeout_s)
        left = wait_gone(endpoint, 15.0)
    assert not left, f"processes left after the run: {left}"
    return done


def metrics_rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_sim_and_8_agent_processes_run_60_steps_recorded_and_connected(tmp_path: Path) -> None:
    out = tmp_path / "run"
    done = run_zenoh(out, "--scenario", "small8", "--steps", "60", "--agents-per-process", "1")
    assert done.returncode == 0, done.stderr
    rows = metrics_rows(out)
    assert [int(r["step"]) for r in rows] == list(range(60))
    assert all(float(r["lambda2"]) > 0 for r in rows)
    steps = read_steps(out)
    assert [s["step"] for s in steps] == list(range(60))
    assert all(s["metrics"]["lambda2"] > 0 and s["missing"] == () for s in steps)
    assert all(len(s["diags"]) == 8 for s in steps)
    with open(out / "recording.mcap", "rb") as fh:  # the official reader, independently of ours
        metric_steps = sorted(json.loads(m.data)["step"] for _, _, m in make_reader(fh).iter_messages(
            topics=["/sim/metrics"]))
    assert metric_steps == list(range(60))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["transport"] == "zenoh" and summary["steps_completed"] == 60
    assert summary["round_deadlines_fired"] == 0 and summary["missing_commands"] == 0
    assert summary["agent_processes"] == 8 and summary["messages_sent"] > 0
    info = json.loads((out / "run.json").read_text())
    assert info["robot_ids"] == list(range(8)) and info["scenario"] == "small8"
    assert info["endpoints"] and info["namespace"].startswith("swarm/run-")
    assert sorted(p.name for p in (out / "logs").iterdir()) == sorted(
        [f"agent-{i}.log" for i in range(8)] + ["router.log", "sim.log"])


_BUNDLES_RE = re.compile(r"sent (\d+) messages in (\d+) bundles.*, unpacked (\d+) from")


@pytest.mark.parametrize(("seed", "layout"), [
    (3, ("--agents-per-process", "3")),  # processes of 3, 3 and 2 robots, bundling
    (3, ("--agents-per-process", "7")),  # a bundling 7-robot process and a single robot (unpacks only)
    (3, ("--agents-per-process", "3", "--no-bundle")),
    (3, ("--agents-per-process", "3", "--control", "tree_overlap=true")),  # the tree inside the C-ADMM rounds
], ids=["packed-3", "mixed-7-1", "no-bundle", "packed-3-overlap"])
def test_lockstep_over_zenoh_equals_the_in_memory_run(tmp_path: Path, seed: int, layout: tuple[str, ...]) -> None:
    zen = tmp_path / "zenoh"
    done = run_zenoh(zen, "--scenario", "small8", "--steps", "30", "--seed", str(seed), *layout)
    assert done.returncode == 0, done.stderr
    bundles = {log.name: [int(v) for v in m.groups()] for log in (zen / "logs").glob("agent-*.log")
               if (m := _BUNDLES_RE.search(log.read_text()))}
    assert len(bundles) == len(list((zen / "logs").glob("agent-*.log"))), bundles
    sent, unpacked = sum(b[0] for b in bundles.values()), sum(b[2] for b in bundles.values())
    if "--no-bundle" in layout:
        assert sent == 0 and unpacked == 0, bundles
    else:  # bursts did form (fewer bundles than messages), and every bundled message was unpacked somewhere
        assert 0 < sum(b[1] for b in bundles.values()) < sent <= unpacked, bundles
    mem = tmp_path / "memory"
    control = [a for k, v in itertools.pairwise(layout) if k == "--control" for a in (k, v)]
    mdone = swarm("run", "--transport", "memory", "--scenario", "small8", "--steps", "30", "--seed", str(seed),
                  "--out", str(mem), "--quiet", *control)
    assert mdone.returncode == 0, mdone.stderr
    sz, sm = (json.loads((d / "summary.json").read_text()) for d in (zen, mem))
    np.testing.assert_allclose(np.array(sz["final_positions"]), np.array(sm["final_positions"]), rtol=0, atol=1e-9)
    rz, rm = metrics_rows(zen), metrics_rows(mem)
    assert len(rz) == len(rm) == 30
    for a, b in zip(rz, rm, strict=True):
        assert {k: a[k] for k in METRIC_COLUMNS} == {k: b[k] for k in METRIC_COLUMNS}, a["step"]
    assert sz["round_deadlines_fired"] == sm["round_deadlines_fired"] == 0


def test_central_planner_process_equals_its_in_memory_run(tmp_path: Path) -> None:
    zen, mem = tmp_path / "zenoh", tmp_path / "memory"
    done = run_zenoh(zen, "--scenario", "small8", "--steps", "15", "--method", "central-lct")
    assert done.returncode == 0, done.stderr
    assert (zen / "logs" / "planner.log").exists()
    mdone = swarm("run", "--transport", "memory", "--scenario", "small8", "--steps", "15", "--method",
                  "central-lct", "--out", str(mem), "--quiet")
    assert mdone.returncode == 0, mdone.stderr
    sz, sm = (json.loads((d / "summary.json").read_text()) for d in (zen, mem))
    np.testing.assert_allclose(np.array(sz["final_positions"]), np.array(sm["final_positions"]), rtol=0, atol=1e-9)


def _sigint_as_at_a_terminal() -> None:
    """A suite started in the background (``make test &`` in a script) runs with SIGINT ignored, which every
    child inherits, and Python then installs no KeyboardInterrupt handler; Ctrl-C at a terminal reaches a
    foreground launcher with the default disposition, the case this test is about."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_to_the_launcher_leaves_no_process(tmp_path: Path) -> None:
    out = tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    argv = [sys.executable, "-m", "swarm_agents.cli", "run", "--scenario", "small8", "--steps", "500", "--out",
            str(out), "--listen", endpoint, "--quiet", "--agents-per-process", "2"]
    with reaped(endpoint), open(tmp_path / "launcher.log", "wb") as log:
        launcher = subprocess.Popen(argv, cwd=ROOT, env=ENV, stdout=log, stderr=subprocess.STDOUT,
                                    preexec_fn=_sigint_as_at_a_terminal)
        try:
            deadline = time.monotonic() + 120.0
            while not (out / "run.json").exists():  # the swarm is up
                assert launcher.poll() is None, (tmp_path / "launcher.log").read_text()
                assert time.monotonic() < deadline, "the swarm did not come up within 120 s"
                time.sleep(0.1)
            children = processes_with(endpoint)
            assert len(children) == 1 + 1 + 1 + 4, children  # launcher, router, sim, 4 agent processes
            launcher.send_signal(signal.SIGINT)
            assert launcher.wait(30) == 130
            left = wait_gone(endpoint, 15.0)
            assert not left, f"still running after Ctrl-C: {left}"
        finally:
            if launcher.poll() is None:
                launcher.kill()
                launcher.wait(10)
    assert "interrupted" in (tmp_path / "launcher.log").read_text()


@pytest.mark.parametrize(("args", "needle"), [
    (["run", "--scenario", "no-such-scenario", "--steps", "2"], "no-such-scenario"),
    (["run", "--scenario", "small8", "--listen", "127.0.0.1:7447"], "endpoint"),
    (["run", "--scenario", "small8", "--agents-per-process", "0"], "--agents-per-process"),
    (["agent", "--ids", "0-99", "--scenario", "small8"], "do not exist"),
    (["agent", "--id", "0", "--scenario", "small8", "--mode", "client"], "--connect"),
])
def test_bad_user_input_is_one_line_and_exit_2(tmp_path: Path, args: list[str], needle: str) -> None:
    done = swarm(*args, "--out", str(tmp_path / "r")) if args[0] == "run" else swarm(*args)
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in done.stderr, done.stderr


def test_sim_alone_names_the_robots_that_never_came_up(tmp_path: Path) -> None:
    ns = fresh_namespace(prefix="test")
    with reaped(ns):
        done = swarm("sim", "--scenario", "small8", "--steps", "2", "--namespace", ns, "--listen",
                     f"tcp/127.0.0.1:{free_port()}", "--wait-agents-s", "2", "--out", str(tmp_path / "r"))
    assert done.returncode == 2, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert "robots 0-7 did not come up" in last and ns in last


def test_an_unreachable_router_is_an_error_not_a_hang(tmp_path: Path) -> None:
    done = swarm("agent", "--id", "0", "--scenario", "small8", "--mode", "client", "--connect",
                 f"tcp/127.0.0.1:{free_port()}", "--connect-wait-s", "1", timeout_s=60)
    assert done.returncode == 2
    assert "could not reach" in done.stderr.strip().splitlines()[-1]


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_paper48_with_48_agent_processes_stays_connected(tmp_path: Path) -> None:
    out = tmp_path / "run"
    done = run_zenoh(out, "--scenario", "paper48", "--steps", str(STEPS_48), "--agents-per-process", "1",
                     timeout_s=1700)
    assert done.returncode == 0, done.stderr
    rows = metrics_rows(out)
    assert len(rows) == STEPS_48 and all(float(r["lambda2"]) > 0 for r in rows)
    assert [s["step"] for s in read_steps(out)] == list(range(STEPS_48))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["agent_processes"] == 48 and summary["missing_commands"] == 0
