"""The option groups several ``swarm`` commands share, and the helpers their handlers use.

Each ``add_*`` function adds a fixed list of options in a fixed order (the order ``--help`` shows them in).
Only argparse and the plain dataclasses of :mod:`swarm_agents.core.config` are imported at module level.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from swarm_agents.core.config import METHODS  # plain dataclasses: no numpy before the thread settings

if TYPE_CHECKING:
    from transport.fault import FaultPlan

METHODS_HELP = ("dec-lct (the paper, decentralised agents; default), central-lct (same tree and QP solved "
                "centrally: the reference), mccst (LCT without uncertainty, deterministic safety rows), "
                "mccst-uncertain (the same with uncertainty-aware safety rows), fixed-lct (initial LCT frozen), "
                "fixed-graph (initial communication graph frozen), nominal (no constraints)")

BUNDLE_HELP = ("send the peer messages an agent process publishes in one loop turn as one Zenoh publication "
               "(<ns>/bundle/<ids>); on by default for processes hosting several robots. --no-bundle: one "
               "publication per message, for outside sessions that listen on <ns>/agent/*/admm")

PARTITION_HELP = ("cut agent-to-agent traffic between groups of robots during steps START..END-1, e.g. "
                  "0,1,2|3,4,5@100-130 (repeatable; robots in no group are not cut)")

RUN_DIR_HELP = "run directory (default runs/<scenario>-<method>-s<seed>-<time>)"


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """Which experiment: scenario, method, size, length, seed."""
    p.add_argument("--scenario", default="paper48", help="scenario name in deploy/scenarios or a TOML path")
    p.add_argument("--method", default="dec-lct", choices=METHODS, help=METHODS_HELP)
    p.add_argument("--robots", type=int, default=None, help="override the number of robots")
    p.add_argument("--steps", type=int, default=None, help="override the number of steps")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise generators (default 0)")


def add_estimate_args(p: argparse.ArgumentParser) -> None:
    """Overrides of the scenario's estimator, confidence levels and sensor noise."""
    p.add_argument("--estimator", choices=("raw", "kalman"), default=None, help="override the scenario's estimator")
    p.add_argument("--sigma", type=float, default=None, help="override every confidence level sigma_s/o/c")
    p.add_argument("--cov-scale", type=float, default=None, help="override the sensor covariance scale")


def add_control_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--control", action="append", default=[], metavar="KEY=VALUE",
                   help="override one [control] value of the scenario (VALUE is JSON), repeatable")


def add_experiment_args(p: argparse.ArgumentParser) -> None:
    """What every role process of one run must agree on (the launcher passes the same values to all)."""
    add_scenario_args(p)
    add_estimate_args(p)
    p.add_argument("--round-timeout-ms", type=float, default=30000.0,
                   help="per-round deadline of the agents (default 30000: never fires in lockstep)")
    add_control_arg(p)
    add_budget_arg(p)


def add_pacing_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--realtime", type=float, default=None, metavar="HZ",
                   help="run steps on a wall-clock period of 1/HZ (default: lockstep, deterministic)")
    p.add_argument("--step-deadline-s", type=float, default=60.0,
                   help="lockstep: how long the sim waits for every command before applying u = 0 (default 60)")


def add_budget_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--step-budget-ms", type=float, default=None, metavar="MS",
                   help="real-time budget of a step from the measurement's arrival: when it runs out each robot "
                   "answers with its certified deadline answer (docs/algorithms.md); the lockstep budget in "
                   "rounds is --control step_round_budget=R")


def add_net_args(p: argparse.ArgumentParser, mode: bool = True) -> None:
    """The Zenoh session of a role process (``mode``: also --mode, --namespace and --connect-wait-s)."""
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7448 (repeatable)")
    if mode:
        p.add_argument("--mode", choices=("peer", "client"), default="peer",
                       help="peer (default): mesh with the other peers; client: talk only through the router "
                       "given with --connect")
        p.add_argument("--namespace", default="swarm/default",
                       help="the run's key namespace, the same for every process of the run (default swarm/default)")
        p.add_argument("--connect-wait-s", type=float, default=60.0,
                       help="how long to wait for a --connect endpoint to answer (default 60)")
    p.add_argument("--lease-ms", type=int, default=10000,
                   help="a hung process is declared gone after this many ms (default 10000, Zenoh's)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="a Zenoh JSON5 config loaded first (user/password, TLS, ACL: see deploy/zenoh/README.md); "
                   "the options above are set over it")


def add_fault_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--drop", type=float, default=0.0, help="agent-to-agent message drop probability")
    p.add_argument("--delay-ms", type=float, default=0.0, help="agent-to-agent message delay (ms)")
    p.add_argument("--jitter-ms", type=float, default=0.0,
                   help="extra delay per message copy, uniform in [0, JITTER_MS) ms, added to --delay-ms")
    p.add_argument("--duplicate", type=float, default=0.0, help="message duplication probability")
    p.add_argument("--partition", action="append", default=[], metavar="A,B|C,D@START-END", help=PARTITION_HELP)


def add_fault_plan_arg(p: argparse.ArgumentParser) -> None:
    """``--fault-plan JSON``: the launcher's message fault plan for a role process (hidden: not for users)."""
    p.add_argument("--fault-plan", default=None, metavar="JSON", help=argparse.SUPPRESS)


def payload_fault_plan(args: argparse.Namespace) -> FaultPlan:
    """The plan of ``--fault-plan`` (``FaultPlan.from_json``: exactly the launcher's plan), or, without it, of
    the fault options (:func:`fault_plan`) if the role has them, or no faults. ``RunError`` (one line) for a bad
    payload, or a payload together with fault options."""
    from swarm_agents.runtime.run import RunError
    from transport.fault import FaultPlan

    given = fault_plan(args) if hasattr(args, "drop") else FaultPlan()
    if args.fault_plan is None:
        return given
    if not given.is_noop:
        raise RunError("--fault-plan: leave out --drop/--delay-ms/--jitter-ms/--duplicate/--partition (the "
                       "payload is the whole plan)")
    try:
        return FaultPlan.from_json(args.fault_plan)
    except ValueError as exc:
        raise RunError(f"--fault-plan: {str(exc).removeprefix('fault plan: ')}") from None


def fault_plan(args: argparse.Namespace) -> FaultPlan:
    """The message fault plan of ``add_fault_args``'s options; ``RunError`` (one line) for a bad value."""
    from swarm_agents.runtime.run import RunError
    from transport.fault import FaultPlan, Partition

    try:
        return FaultPlan(drop=args.drop, delay_ms=args.delay_ms, jitter_ms=args.jitter_ms, duplicate=args.duplicate,
                         partitions=tuple(Partition.parse(sp) for sp in args.partition))
    except ValueError as exc:
        raise RunError(f"fault options: {exc}") from None


def add_bundle_arg(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    p.add_argument("--bundle", action=argparse.BooleanOptionalAction, default=True, help=BUNDLE_HELP)


def add_out_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None, help=RUN_DIR_HELP)


def user_errors() -> tuple[type[Exception], ...]:
    """The exceptions that are a user's mistake: one line ``swarm <cmd>: error: ...`` and exit code 2."""
    from sim_server.report import ReportError
    from sim_server.scenario import ScenarioError
    from swarm_agents.core.config import ConfigError
    from swarm_agents.runtime.run import RunError

    return (ScenarioError, ConfigError, RunError, ReportError)


def one_line(s: dict[str, object]) -> str:
    """A run's summary as the one line ``swarm run`` prints."""
    def f(k: str) -> str:
        v = s.get(k)
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    return (f"{s['method']} {s['scenario']} seed {s['seed']}: steps {f('steps_completed')}, collisions "
            f"{f('collisions')}, min margin {f('min_safety_margin')}, min lambda2 {f('min_lambda2')} "
            f"(subgroups {f('min_lambda2_subgroup')}), final task distance {f('final_task_distance')}, mean "
            f"perturbation {f('mean_perturbation')}, infeasible steps {f('infeasible_steps')}")
