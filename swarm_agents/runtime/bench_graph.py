"""``swarm bench graph``: the communication graph of a scenario at step 0 under each reading.

For every seed the sim's world draws step 0's measurements (at step 0 both estimators return the measurement)
and its radio (true range, and line of sight with ``radio.los``). Counted, with the core's own functions
(the ones the central planner and the agents call): the pairs measured within R_c (``graph = "measured"``), those
of them that are radio links (``"measured-and-heard"``), the radio links, and how many pairs of each reading line
of sight takes out of the tree (a measured segment blocked by an obstacle disc, docs/algorithms.md "Line of
sight"; 0 unless the scenario's radio has line of sight). Nothing is run: this is the graph before any control.
"""

from __future__ import annotations

import argparse

from sim_server.scenario import ScenarioError, check_initial_connectivity, load_scenario
from sim_server.world import World
from swarm_agents.core import problem
from swarm_agents.core.config import ConfigError

from . import benches
from .setup import control_config


def graph_counts(scenario: str, seed: int) -> dict[str, int]:
    """Edge counts of step 0 (see the module docstring)."""
    sc = load_scenario(scenario)
    check_initial_connectivity(sc)
    cfg = control_config(sc)
    world = World(sc, seed)
    x_hat = world.observe().measured
    heard = world.radio_links()
    measured = problem.candidate_edges(x_hat, cfg.r_comm_m, None)
    both = problem.candidate_edges(x_hat, cfg.r_comm_m, heard)
    return {"robots": sc.n_robots, "radio_links": len(heard), "measured": len(measured),
            "measured_and_heard": len(both),
            "measured_los_blocked": len(measured) - len(problem.tree_eligible(cfg, x_hat, measured)),
            "measured_and_heard_los_blocked": len(both) - len(problem.tree_eligible(cfg, x_hat, both))}


def bench_graph(scenario: str = "paper48", seeds: int = 1) -> str:
    """A markdown table of :func:`graph_counts` for seeds 0..seeds-1."""
    lines = [f"{scenario}, step 0 (line of sight {'on' if load_scenario(scenario).radio.los else 'off'}):", "",
             "| seed | robots | radio links | measured | measured-and-heard | measured, not heard | "
             "LOS-blocked of measured | LOS-blocked of measured-and-heard |",
             "|---|---|---|---|---|---|---|---|"]
    for seed in range(seeds):
        c = graph_counts(scenario, seed)
        lines.append(f"| {seed} | {c['robots']} | {c['radio_links']} | {c['measured']} | {c['measured_and_heard']} | "
                     f"{c['measured'] - c['measured_and_heard']} | {c['measured_los_blocked']} | "
                     f"{c['measured_and_heard_los_blocked']} |")
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``swarm bench graph [--scenario NAME] [--seeds N]``."""
    p = benches.add_bench_parser(sub, "graph", __doc__, _command)
    benches.add_seeds(p)
    benches.add_scenario(p)


def _command(args: argparse.Namespace) -> int:
    if args.seeds is not None and args.seeds < 1:
        return benches.error(f"--seeds must be >= 1, got {args.seeds}")
    try:
        print(bench_graph(args.scenario or "paper48", args.seeds or 1))
    except (ScenarioError, ConfigError) as exc:
        return benches.error(str(exc))
    return 0
