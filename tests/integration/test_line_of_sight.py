"""Closed loop on wall16 (two subgroups either side of a row of posts, radio.los = true), in memory.

What is checked, step by step, from the recording (true positions, each robot's reported estimate, the enforced
tree edges, the tree-fallback diagnostics): an edge whose TRUE segment a post blocks (the radio cannot carry it)
or whose MEASURED segment one blocks (the estimates the robots broadcast, at the robots' line-of-sight radius)
is never a tree edge, except as a previous-tree edge kept on a fallback step (a split graph keeps the last
tree). Reference: the exact rational segment-to-disc distance (fractions.Fraction, tests/_shared/geometry.py), written
from the definition, not the code's. The runs are short (8 steps); the long figures are in docs/algorithms.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _shared.geometry import blocked_exact

from sim_server.recording import read_recording
from sim_server.scenario import initial_positions, load_scenario
from swarm_agents.core.problem import candidate_edges
from swarm_agents.runtime.run import RunOptions, run_memory
from swarm_agents.runtime.setup import control_config

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1200)]
STEPS = 8




def check_run(tmp: Path, method: str, control: tuple[tuple[str, Any], ...], radio_bound: bool) -> dict[str, int]:
    """Run, then check every step (module docstring); returns counts of what the obstacles blocked."""
    out = tmp / f"{method}-{'-'.join(f'{k}{v}' for k, v in control) or 'default'}"
    run_memory(RunOptions(scenario="wall16", method=method, steps=STEPS, out=out, progress=False,
                          transport="memory", control_overrides=control))
    sc = load_scenario("wall16")
    cfg = control_config(sc, dict(control))
    posts = sc.world.obstacle_array
    truth = initial_positions(sc)
    rec = read_recording(out)
    assert len(rec.steps) == STEPS
    n = truth.shape[0]
    prev: set[tuple[int, int]] = set()
    counts = {"true_blocked_in_range": 0, "measured_blocked_in_range": 0, "heard_but_measured_blocked": 0,
              "fallback_steps": 0, "kept_blocked": 0, "tree_edges": 0}
    for st in rec.steps:
        est = np.array([[st["diags"][r]["est_x"], st["diags"][r]["est_y"]] for r in range(n)])
        fallback = any(d.get("tree_fallback", 0) for d in st["diags"].values())
        counts["fallback_steps"] += fallback
        edges = {(min(a, b), max(a, b)) for a, b in st["edges"]}
        counts["tree_edges"] += len(edges)
        for i, j in candidate_edges(est, cfg.r_comm_m, None):
            true_b = blocked_exact(truth[i], truth[j], posts, sc.world.obstacle_radius_m)
            meas_b = blocked_exact(est[i], est[j], posts, cfg.los_radius_m)
            heard = not true_b and float(np.hypot(*(truth[i] - truth[j]))) <= sc.radio.range_m
            counts["true_blocked_in_range"] += true_b
            counts["measured_blocked_in_range"] += meas_b
            counts["heard_but_measured_blocked"] += heard and meas_b
        for i, j in sorted(edges):
            bad = blocked_exact(est[i], est[j], posts, cfg.los_radius_m) or \
                (radio_bound and blocked_exact(truth[i], truth[j], posts, sc.world.obstacle_radius_m))
            if bad:  # only a previous-tree edge kept by the fallback may be blocked
                assert fallback and (i, j) in prev, (method, control, st["step"], (i, j))
                counts["kept_blocked"] += 1
        prev = edges
        truth = st["truth"]
    assert counts["tree_edges"] > 0
    return counts


@pytest.mark.xdist_group("line-of-sight")
def test_dec_lct_never_uses_a_link_a_post_blocks(tmp_path: Path) -> None:
    """As shipped (agents' line-of-sight radius = the posts' 0.1 m): the two diagonals across the post at the
    origin are measured within range at every step but never a tree edge (the radio does not carry them); with
    a wider line-of-sight radius on the robots' side (0.15 m) pairs the radio does carry are taken out of the
    tree by their measured segments."""
    shipped = check_run(tmp_path, "dec-lct", (), radio_bound=True)
    print("dec-lct shipped", shipped)
    assert shipped["true_blocked_in_range"] >= STEPS
    wide = check_run(tmp_path, "dec-lct", (("los_radius_m", 0.15),), radio_bound=True)
    print("dec-lct los_radius_m=0.15", wide)
    assert wide["heard_but_measured_blocked"] > 0


@pytest.mark.xdist_group("line-of-sight")
@pytest.mark.parametrize("graph", ["measured-and-heard", "measured"])
def test_the_central_planner_never_uses_a_pair_a_post_blocks(tmp_path: Path, graph: str) -> None:
    """central-lct under both readings: no measured segment blocked (the central planner's rule); with the
    radio's graph also no true segment blocked. Under "measured" the radio plays no part, so a pair whose true
    segment is blocked may be a tree edge if its measured one is clear: not checked there."""
    counts = check_run(tmp_path, "central-lct", (("graph", graph),), radio_bound=graph == "measured-and-heard")
    print("central-lct", graph, counts)
    assert counts["measured_blocked_in_range"] > 0
