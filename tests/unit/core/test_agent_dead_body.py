"""A dead robot is a static body: the others keep clear of where it stopped (docs/architecture.md, "What a
robot knows").

Two robots; robot 1 stands between robot 0 and robot 0's target and dies after the first step (its
liveliness token goes: ``PeerLost``). The sim would freeze it there; robot 0 only has robot 1's last beacon.
Reference: the geometry of the closed loop
(true distance between robot 0 and the frozen robot 1 at every step), and the same loop with robot 1
still alive and standing still, which the ordinary safety rows handle.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sim_server.scenario import load_scenario
from swarm_agents.core import agent as core
from swarm_agents.runtime.setup import control_config

from ._lockstep import event_of, run_step

X0 = np.array([0.0, 0.0])
X1 = np.array([0.3, 0.02])  # in robot 0's way, within R_c
TARGET0 = np.array([1.2, 0.0])
STEPS = 80


def _publishes(effects: list[core.Effect], sender: int, step: int) -> list[core.Event]:
    return [event_of(step, sender, e) for e in effects if isinstance(e, core.Publish)]


def _command(effects: list[core.Effect]) -> np.ndarray | None:
    return next((e.u for e in effects if isinstance(e, core.SendCommand)), None)


def _closed_loop(robot1_dies: bool) -> float:
    """Smallest true distance from robot 0 to robot 1 over the run (measurements exact, covariance given)."""
    cfg = dataclasses.replace(control_config(load_scenario("paper48")), obstacles=())
    cov = np.diag([0.003, 0.004]) * 0.05
    cores = {r: core.AgentCore(r, 0, 2, cfg, "dec-lct") for r in (0, 1)}
    x = {0: X0.copy(), 1: X1.copy()}
    targets = {0: TARGET0, 1: X1}
    closest = np.inf
    for k in range(STEPS):
        live = (0, 1) if (k == 0 or not robot1_dies) else (0,)
        first: dict[int, list[core.Event]] = {r: [core.ObsIn(k, x[r].copy(), cov, targets[r])] for r in live}
        if robot1_dies and k == 1:
            first[0].insert(0, core.PeerLost(1))  # robot 1's liveliness token went away
        step_cores = {r: cores[r] for r in live}
        cmds, _ = run_step(step_cores, k, first, {r: [j for j in live if j != r] for r in live})
        u = {r: c.u for r, c in cmds.items()}
        assert set(u) == set(live), f"step {k}: robots {set(live) - set(u)} did not finish"
        for r in live:
            x[r] = x[r] + cfg.dt_s * u[r]
        closest = min(closest, float(np.linalg.norm(x[0] - x[1])))
    assert np.linalg.norm(x[0] - X0) > 0.1  # robot 0 did travel
    return closest


def test_robots_keep_clear_of_a_dead_robot_where_it_stopped() -> None:
    dead = _closed_loop(robot1_dies=True)
    alive = _closed_loop(robot1_dies=False)
    diameter = 2 * 0.03
    assert dead > diameter, f"robot 0 came within {dead:.3f} m of the dead robot"
    assert alive > diameter
