"""Process faults over Zenoh (docs/architecture.md, "Failures"): a killed agent, a hung agent, a restarted agent.

paper48 cut to 12 robots (4 subgroups of 3), Dec-LCT, one agent process per robot unless said otherwise:

- ``--kill 5@20``, 60 steps: the launcher SIGKILLs robot 5's process once 20 steps are recorded; the sim,
  told the schedule, starts step 20 once robot 5's liveliness token is gone and freezes it (so the kill falls
  between two steps: the run is the same every time, and ends where the in-memory run with the same
  ``--kill`` does). The run exits 0, every step is in metrics.csv and in
  recording.mcap (read with the ``mcap`` library), lambda2 over the live robots stays > 0, nobody collides,
  robot 5 sends no command after it died and its true position stays where it stopped;
- ``--pause 3@10-20``, 30 steps, ``--step-deadline-s 3``: robot 3's process is stopped (SIGSTOP), so its token
  stays up until the lease runs out and the step deadline is what lets each step end. The run completes with
  every step recorded, missing commands counted, no collision, and robot 3 commands again after SIGCONT;
- rejoin: ``swarm router``, ``swarm sim`` and three ``swarm agent`` processes started one by one, 50 steps;
  robot 5's process is SIGKILLed at step 10 and, once the sim has frozen robot 5, restarted with the same id.
  The sim unfreezes it when its token is back, robot 5's commands move it again, and the run completes (no
  lambda2 check here: an unannounced death in the middle of a step can leave that step's tree relying on the
  dead robot, and the live graph may come out of it disconnected);
- small8 with 4 robots per process, ``--kill 1@5``: the whole process goes (robots 0-3, as the launcher says)
  and robots 4-7 go on;
- bad ``--kill`` / ``--pause`` / ``--lease-ms`` values: one line, exit 2, before any process starts.

Every process is found by the test's unique endpoint (``endpoint`` fixture) and killed on the way out.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from sim_server.recording import read_steps
from transport.keyexpr import fresh_namespace

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
SWARM12 = ("--scenario", "paper48", "--robots", "12")
Leftovers = Callable[[str, float], dict[int, str]]


def swarm(*args: str, timeout_s: float = 600.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "swarm_agents.cli", *args], cwd=ROOT, env=ENV, text=True,
                          capture_output=True, timeout=timeout_s)


def swarm_run(out: Path, endpoint: str, leftovers: Leftovers, *args: str,
              timeout_s: float = 600.0) -> subprocess.CompletedProcess[str]:
    """``swarm run --transport zenoh ARGS`` on ``endpoint``; asserts that no process of the run is left after it."""
    done = swarm("run", "--transport", "zenoh", "--out", str(out), "--listen", endpoint, "--quiet", *args,
                 timeout_s=timeout_s)
    left = leftovers(endpoint, 15.0)
    assert not left, f"processes left after the run: {left}"
    return done


def metric_rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def mcap_topic(run_dir: Path, topic: str) -> dict[int, dict[str, Any]]:
    """Step -> message of one JSON channel of recording.mcap, read with the ``mcap`` library."""
    with open(run_dir / "recording.mcap", "rb") as fh:
        msgs = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages(topics=[topic])]
    out = {int(m["step"]): m for m in msgs}
    assert len(out) == len(msgs), f"{topic}: a step recorded twice"
    return out


def mcap_truth(run_dir: Path) -> dict[int, np.ndarray]:
    """Step -> true positions (N, 2) after the step, from ``/sim/truth``."""
    return {k: np.array([[p["x"], p["y"]] for p in m["positions"]])
            for k, m in mcap_topic(run_dir, "/sim/truth").items()}


def assert_every_step_recorded(run_dir: Path, steps: int) -> None:
    assert [int(r["step"]) for r in metric_rows(run_dir)] == list(range(steps))
    for topic in ("/sim/truth", "/sim/commands", "/sim/metrics"):
        assert sorted(mcap_topic(run_dir, topic)) == list(range(steps)), topic


def events_of(summary: dict[str, Any], robot: int) -> list[tuple[str, int]]:
    return [(e["event"], int(e["step"])) for e in summary["robot_events"] if e["robot"] == robot]


def test_a_killed_agent_is_frozen_and_the_live_swarm_stays_connected(tmp_path: Path, endpoint: str,
                                                                      leftovers: Leftovers) -> None:
    out, steps, victim = tmp_path / "run", 40, 5
    done = swarm_run(out, endpoint, leftovers, *SWARM12, "--steps", str(steps), "--agents-per-process", "1",
                     "--kill", f"{victim}@20")
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"--kill {victim}@20: SIGKILL at step 20 to the agent process of robots {victim}" in done.stderr
    assert_every_step_recorded(out, steps)
    rows = metric_rows(out)
    assert all(float(r["lambda2"]) > 0 for r in rows), [r["lambda2"] for r in rows]
    metrics = mcap_topic(out, "/sim/metrics")
    assert all(m["collisions"] == 0 for m in metrics.values())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps_completed"] == steps and summary["collisions"] == 0
    assert summary["min_lambda2"] > 0
    [fault] = summary["process_faults"]
    assert fault["signal"] == "SIGKILL" and fault["robots"] == [victim], fault
    assert fault["sent_with_steps_recorded"] == 20, fault  # the sim holds step 20 until the robot is gone
    assert events_of(summary, victim) == [("died", 20)], summary["robot_events"]  # and it never came back
    died = 20
    assert [e["robot"] for e in summary["robot_events"]] == [victim]
    truth = mcap_truth(out)
    assert not np.array_equal(truth[0][victim], truth[18][victim])  # it moved while alive
    stopped = truth[died - 1][victim]
    assert all(np.array_equal(truth[k][victim], stopped) for k in range(died - 1, steps)), "the dead robot moved"
    others = [r for r in range(12) if r != victim]
    assert not np.array_equal(truth[steps - 1][others], truth[died][others])  # the live robots go on
    recorded = read_steps(out)
    assert all(victim not in s["diags"] and victim not in s["missing"] for s in recorded[died:])
    assert all(set(s["diags"]) == set(others) for s in recorded[died:])  # every live robot commanded
    mem = tmp_path / "memory"  # the same kill in one process, on the in-memory bus: the same run
    mdone = swarm("run", "--transport", "memory", *SWARM12, "--steps", str(steps), "--kill", f"{victim}@20",
                  "--out", str(mem), "--quiet")
    assert mdone.returncode == 0, mdone.stderr[-3000:]
    reference = json.loads((mem / "summary.json").read_text())
    np.testing.assert_allclose(np.array(summary["final_positions"]), np.array(reference["final_positions"]),
                               rtol=0, atol=1e-9)


def test_a_paused_agent_is_outlasted_by_the_step_deadline(tmp_path: Path, endpoint: str,
                                                          leftovers: Leftovers) -> None:
    out, steps, victim = tmp_path / "run", 30, 3
    done = swarm_run(out, endpoint, leftovers, *SWARM12, "--steps", str(steps), "--agents-per-process", "1",
                     "--pause", f"{victim}@10-20", "--step-deadline-s", "3", "--round-timeout-ms", "500")
    assert done.returncode == 0, done.stderr[-3000:]
    assert_every_step_recorded(out, steps)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps_completed"] == steps and summary["collisions"] == 0
    assert summary["missing_commands"] > 0
    assert [f["signal"] for f in summary["process_faults"]] == ["SIGSTOP", "SIGCONT"]
    assert [f["sent_with_steps_recorded"] >= f["step"] for f in summary["process_faults"]] == [True, True]
    recorded = read_steps(out)
    assert all(victim in s["diags"] for s in recorded[:10])  # before the pause it commanded every step
    assert any(victim in s["missing"] for s in recorded[10:21])  # hung: waited for until the deadline
    events = events_of(summary, victim)  # past the lease its token went too (frozen), and SIGCONT brings it back
    assert events == [] or ([e for e, _ in events] == ["died", "rejoined"] and 10 <= events[0][1] <= 20
                            and events[1][1] >= 20), summary["robot_events"]
    assert any(victim in s["diags"] for s in recorded[22:]), "robot 3 never commanded again after SIGCONT"


def rows_recorded(run_dir: Path) -> int:
    path = run_dir / "metrics.csv"
    return max(0, path.read_text().count("\n") - 1) if path.exists() else 0


def wait_rows(run_dir: Path, count: int, sim: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while rows_recorded(run_dir) < count:
        assert sim.poll() is None, f"the sim exited with {sim.returncode} before {count} steps"
        assert time.monotonic() < deadline, f"fewer than {count} steps recorded after {timeout_s} s"
        time.sleep(0.05)


def test_a_restarted_agent_rejoins_the_run(tmp_path: Path, endpoint: str, leftovers: Leftovers) -> None:
    out, steps, victim = tmp_path / "run", 50, 5
    exp = [*SWARM12, "--steps", str(steps), "--namespace", fresh_namespace(prefix="test")]
    net = ["--mode", "client", "--connect", endpoint]
    procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(name: str, *args: str) -> subprocess.Popen[bytes]:
        with open(tmp_path / f"{name}.log", "wb") as log:
            procs[name] = subprocess.Popen([sys.executable, "-m", "swarm_agents.cli", *args], cwd=ROOT, env=ENV,
                                           stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        return procs[name]

    def log(name: str) -> str:
        return (tmp_path / f"{name}.log").read_text()[-2000:]

    start("router", "router", "--listen", endpoint)
    sim = start("sim", "sim", *exp, *net, "--out", str(out), "--quiet")
    start("agents-a", "agent", "--ids", "0-4", *exp, *net)
    first = start("agent-5", "agent", "--id", str(victim), *exp, *net)
    start("agents-b", "agent", "--ids", "6-11", *exp, *net)
    wait_rows(out, 10, sim, 300.0)
    os.killpg(first.pid, signal.SIGKILL)
    killed_at = rows_recorded(out)
    assert first.wait(10) == -signal.SIGKILL
    deadline = time.monotonic() + 60.0
    while f"robot {victim} is gone" not in log("sim"):  # the sim froze it: now bring it back
        assert sim.poll() is None and time.monotonic() < deadline, log("sim")
        time.sleep(0.05)
    start("agent-5-again", "agent", "--id", str(victim), *exp, *net)
    try:
        rc = sim.wait(400)
    except subprocess.TimeoutExpired:
        pytest.fail("the sim did not finish within 400 s: " + log("sim"))
    assert rc == 0, log("sim")
    for name in ("agents-a", "agents-b", "agent-5-again"):
        assert procs[name].wait(60) == 0, log(name)
    procs["router"].send_signal(signal.SIGTERM)
    procs["router"].wait(30)
    assert not leftovers(endpoint, 15.0)

    assert_every_step_recorded(out, steps)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps_completed"] == steps
    [(died_kind, died), (back_kind, back)] = events_of(summary, victim)
    assert (died_kind, back_kind) == ("died", "rejoined"), summary["robot_events"]
    assert killed_at <= died <= killed_at + 2 and died < back < steps - 10, (killed_at, summary["robot_events"])
    truth = mcap_truth(out)
    stopped = truth[died - 1][victim]
    assert all(np.array_equal(truth[k][victim], stopped) for k in range(died - 1, back)), "moved while dead"
    assert not np.array_equal(truth[steps - 1][victim], stopped), "robot 5 did not move after rejoining"
    recorded = read_steps(out)
    assert all(victim not in s["diags"] for s in recorded[died:back])
    commanded = [s["step"] for s in recorded[back:] if victim in s["diags"]]
    assert len(commanded) >= (steps - back) // 2, commanded  # its commands are applied again
    assert "robots 5 up" in log("agent-5-again")


def test_a_kill_takes_down_every_robot_of_the_agent_process(tmp_path: Path, endpoint: str,
                                                             leftovers: Leftovers) -> None:
    out, steps = tmp_path / "run", 15
    done = swarm_run(out, endpoint, leftovers, "--scenario", "small8", "--steps", str(steps), "--agents-per-process",
                     "4", "--kill", "1@5")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "--kill 1@5: SIGKILL at step 5 to the agent process of robots 0-3" in done.stderr
    assert_every_step_recorded(out, steps)
    summary = json.loads((out / "summary.json").read_text())
    died = {e["robot"]: e["step"] for e in summary["robot_events"] if e["event"] == "died"}
    assert sorted(died) == [0, 1, 2, 3] and len(summary["robot_events"]) == 4, summary["robot_events"]
    [fault] = summary["process_faults"]
    assert fault["robots"] == [0, 1, 2, 3] and fault["sent_with_steps_recorded"] == 5, fault
    assert set(died.values()) == {5}, summary["robot_events"]  # all four at the step boundary
    recorded = read_steps(out)
    assert all(set(s["diags"]) == {4, 5, 6, 7} for s in recorded[5:])
    assert all(set(s["diags"]) == set(range(8)) for s in recorded[:5])


@pytest.mark.parametrize(("args", "needle"), [
    (["--kill", "5"], "--kill: expected ID@STEP"),
    (["--kill", "99@3"], "no robot 99"),
    (["--kill", "1@999"], "--kill 1@999"),
    (["--pause", "3@10"], "--pause: expected ID@START-END"),
    (["--pause", "3@5-5"], "--pause 3@5-5"),
    (["--pause", "99@1-2"], "--pause 99@1-2"),
    (["--pause", "1@1-4", "--pause", "1@3-6", "--agents-per-process", "1"], "overlaps"),
    (["--pause", "1@2-3", "--transport", "memory"], "--pause: needs --transport zenoh"),
    (["--kill", "1@2", "--method", "central-lct"], "--kill/--pause"),
    (["--lease-ms", "0"], "--lease-ms"),
])
def test_bad_fault_specs_are_one_line_and_exit_2(tmp_path: Path, args: list[str], needle: str) -> None:
    done = swarm("run", "--scenario", "small8", "--steps", "30", "--out", str(tmp_path / "r"), *args, timeout_s=120)
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in done.stderr, done.stderr
