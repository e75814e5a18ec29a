"""``swarm bench runtime``'s arithmetic on a real (small, in-memory) run directory, against a second computation
from the recording with numpy, and the invariants that the host's CPU counters fit inside its busy time and its
loop thread's CPU inside the process's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_server.recording import read_steps
from swarm_agents.runtime.bench_runtime import breakdown, cpu_per_robot_round, process_breakdown
from swarm_agents.runtime.run import RunOptions, run_memory, step_rounds


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bench") / "run"
    run_memory(RunOptions(scenario="small8", steps=8, out=out, progress=False))
    return out


def test_breakdown_is_the_median_over_steps_of_the_slowest_robot(run_dir: Path) -> None:
    steps = [s for s in read_steps(run_dir) if s["diags"]]
    phases = ("t_beacon_s", "t_tree_s", "t_admm_s")
    per_step = []
    for s in steps:
        robots = sorted(s["diags"])
        total = np.array([[float(s["diags"][r].get(p, 0.0)) for p in phases] for r in robots])
        k = int(np.argmax(total.sum(axis=1)))
        slow = s["diags"][robots[k]]
        rounds = float(slow["step_rounds"])  # the beacon, the tree rounds before C-ADMM and C-ADMM's
        assert rounds <= 1 + float(slow["tree_rounds"]) + float(slow["admm_rounds"])
        per_step.append([*total[k], rounds, total[k].sum() / rounds,
                         sum(float(d["t_compute_s"]) for d in s["diags"].values())])
    ref = np.median(np.array(per_step), axis=0)
    b = breakdown(run_dir)
    got = [b["beacon"], b["tree"], b["admm"], b["rounds"], b["per_round"], b["compute_all"]]
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    assert b["rounds"] > 10  # beacons, tree rounds and ADMM rounds were counted


def test_process_breakdown_is_the_median_step_increment_and_fits_in_the_busy_time(run_dir: Path) -> None:
    keys = ("host_core_cpu_s", "host_decode_cpu_s", "host_encode_cpu_s", "host_busy_s")
    rows = np.array([[float(s["diags"][0][k]) for k in keys] for s in read_steps(run_dir) if 0 in s["diags"]])
    inc = np.diff(rows, axis=0)
    assert (inc >= 0).all()  # cumulative counters
    pb = process_breakdown(run_dir)
    np.testing.assert_allclose([pb[k] for k in keys], np.median(inc, axis=0), rtol=1e-12)
    # CPU of one thread inside the loop's busy intervals can never exceed their wall time (1 ms of clock slack)
    assert (inc[:, :3].sum(axis=1) <= inc[:, 3] + 1e-3).all(), inc
    assert (inc[:, 0] > 0).all()  # the cores did work every step


def test_cpu_per_robot_round_is_the_process_cpu_over_every_robots_rounds(run_dir: Path) -> None:
    steps = [s for s in read_steps(run_dir) if 0 in s["diags"]]
    cpu = np.array([float(s["diags"][0]["host_cpu_s"]) for s in steps])
    core = np.array([float(s["diags"][0]["host_core_cpu_s"]) for s in steps])
    robot_rounds = np.array([sum(step_rounds(d) for d in s["diags"].values()) for s in steps])
    assert all(len(s["diags"]) == 8 for s in steps)
    assert [rid for rid, d in steps[0]["diags"].items() if "host_cpu_s" in d] == [0]  # one process, one lead
    # the process's CPU (every thread) holds the loop thread's time inside the cores (1 ms of clock slack)
    assert (np.diff(core) <= np.diff(cpu) + 1e-3).all()
    ref = float(np.median(np.diff(cpu) / robot_rounds[1:]))
    assert cpu_per_robot_round(run_dir) == pytest.approx(ref, rel=1e-12)
    assert 1e-6 < ref < 1e-1  # a robot-round costs microseconds to milliseconds, not nothing
