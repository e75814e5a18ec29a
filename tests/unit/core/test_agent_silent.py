"""A neighbour whose messages are lost is kept clear of on our own (the silent-neighbour rows of AgentCore).

Two robots swap places head-on. From step 1 on, every message robot 1 sends to robot 0 is lost (robot 0's
reach robot 1): robot 1 hears robot 0 and takes its half of their safety row (3.5 half-split), robot 0 hears
nothing from robot 1 and, without a rule for it, would drive through it at full speed. With the rule robot 0
keeps clear of robot 1's last beacon grown by the motion it may have made since. Reference: the geometry of
the closed loop (true distances, exact measurements), and the same loop on a perfect network.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.stats import norm

from sim_server.scenario import load_scenario
from swarm_agents.core import agent as core
from swarm_agents.runtime.setup import control_config

from .test_agent_dead_body import _command, _publishes

X = {0: np.array([0.0, 0.0]), 1: np.array([0.4, 0.02])}
TARGETS = {0: np.array([1.2, 0.0]), 1: np.array([-0.8, 0.02])}
STEPS = 80
COV = np.diag([0.003, 0.004]) * 0.05


def _closed_loop(lossy: bool) -> tuple[float, float]:
    """(smallest true distance between the robots, robot 0's largest silent-neighbour count in a step)."""
    # remember a silent robot for the whole run (the default forgets it after cfg.silent_horizon_steps)
    cfg = dataclasses.replace(control_config(load_scenario("paper48")), obstacles=(), silent_horizon_steps=STEPS)
    cov = COV
    cores = {r: core.AgentCore(r, 0, 2, cfg, "dec-lct",
                               timing=core.AgentTiming(round_timeout_ns=1_000_000)) for r in (0, 1)}
    x = {r: v.copy() for r, v in X.items()}
    closest, silent = np.inf, 0.0
    now = 0
    for k in range(STEPS):
        inbox: dict[int, list[core.Event]] = {
            r: [core.ObsIn(k, x[r].copy(), cov, TARGETS[r])] for r in (0, 1)}
        cmds: dict[int, core.SendCommand] = {}
        while len(cmds) < 2:
            if not any(inbox.values()):  # nothing in flight: let the round deadlines pass
                now += 2_000_000
                inbox = {r: [core.Tick(now)] if r not in cmds else [] for r in (0, 1)}
            for r in (0, 1):
                batch, inbox[r] = inbox[r], []
                if not batch:
                    continue
                eff = cores[r].handle_many(batch, now_ns=now)
                if not (lossy and r == 1 and k >= 1):
                    inbox[1 - r] += _publishes(eff, r, k)
                for e in eff:
                    if isinstance(e, core.SendCommand):
                        cmds[r] = e
                assert _command(eff) is None or r in cmds
        for r in (0, 1):
            x[r] = x[r] + cfg.dt_s * cmds[r].u
        closest = min(closest, float(np.linalg.norm(x[0] - x[1])))
        silent = max(silent, cmds[0].diag.silent_neighbours)
    assert np.linalg.norm(x[0] - X[0]) > 0.1 and np.linalg.norm(x[1] - X[1]) > 0.1  # both did travel
    return closest, silent


def test_a_robot_keeps_clear_of_a_neighbour_it_no_longer_hears() -> None:
    """The certified separation: R_s plus z(sigma_s) standard deviations of the relative position along the
    line (scipy's normal quantile; both robots' covariance). Without the rule robot 0 came to 0.066 m (below
    it: 0.082 m); with it 0.121 m; on a perfect network 0.145 m."""
    cfg = control_config(load_scenario("paper48"))
    certified = cfg.r_safe_m + norm.ppf(cfg.sigma_s) * np.sqrt(2 * COV[0, 0])
    lossy, silent = _closed_loop(lossy=True)
    perfect, silent_perfect = _closed_loop(lossy=False)
    assert silent == 1.0 and silent_perfect == 0.0
    assert perfect > certified
    assert lossy > certified, f"robot 0 came within {lossy:.3f} m of the robot it did not hear ({certified:.3f})"
