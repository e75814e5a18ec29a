"""The per-role commands of a (possibly multi-machine) run: ``sim``, ``agent``, ``planner``, ``router``, ``faults``.

Each is one process on its own Zenoh session; ``swarm run --transport zenoh`` starts them for a run on this
machine (:mod:`swarm_agents.runtime.launcher`).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from .options import (
    RUN_DIR_HELP,
    add_bundle_arg,
    add_experiment_args,
    add_fault_args,
    add_fault_plan_arg,
    add_net_args,
    add_pacing_args,
    fault_plan,
    one_line,
    payload_fault_plan,
    user_errors,
)

if TYPE_CHECKING:
    from swarm_agents.runtime.node import NetOptions
    from swarm_agents.runtime.run import RunOptions

Handler = Callable[[argparse.Namespace], int]


def _one_line_errors(fn: Handler) -> Handler:
    """A role handler whose user errors are one line, ``swarm <role>: error: ...``, and exit code 2."""
    @functools.wraps(fn)
    def handler(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except user_errors() as exc:
            print(f"swarm {args.cmd}: error: {exc}", file=sys.stderr)
            return 2
    return handler


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``sim``, ``agent``, ``planner``, ``router`` and ``faults``."""
    sim = sub.add_parser("sim", help="the sim server process alone (multi-machine runs)",
                         description="The sim server on a Zenoh session: waits for every robot's liveliness "
                         "token, runs the steps (lockstep unless --realtime), writes the run directory.")
    add_experiment_args(sim)
    add_net_args(sim)
    add_pacing_args(sim)
    sim.add_argument("--out", type=Path, default=None, help=RUN_DIR_HELP)
    sim.add_argument("--wait-agents-s", type=float, default=180.0,
                     help="how long to wait for every robot's liveliness token before step 0 (default 180)")
    sim.add_argument("--figures", action="store_true", help="render figures into the run directory at the end")
    sim.add_argument("--quiet", action="store_true", help="no progress output")
    sim.add_argument("--run-info", default="{}", help=argparse.SUPPRESS)
    add_fault_plan_arg(sim)
    sim.set_defaults(func=_one_line_errors(_sim))
    agent = sub.add_parser("agent", help="one agent process: one robot (--id) or several (--ids)",
                           description="Robot agents (Dec-LCT) on one Zenoh session, serving until the sim "
                           "stops the run. With --pose-key and --cmd-key the robots run without the sim: each "
                           "takes its pose from its own localization and hands its command to its own driver, "
                           "rounds close on a slot clock (--slot-ms), obstacles and targets come from the "
                           "scenario file.")
    who = agent.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", type=int, default=None, help="the robot id")
    who.add_argument("--ids", default=None, help="several robots in this process: 0-11 or 0,1,2 or 0-3,8")
    add_experiment_args(agent)
    add_net_args(agent)
    add_fault_args(agent)
    add_fault_plan_arg(agent)
    add_bundle_arg(agent)
    agent.add_argument("--realtime", type=float, default=None, metavar="HZ",
                       help="the sim runs in real time (its --realtime): rounds end on the round deadline or once "
                       "every robot heard before has answered, not when the channel knows they are over")
    real = agent.add_argument_group("robots without the sim")
    real.add_argument("--pose-key", default=None, metavar="KEY",
                      help="Zenoh key of the robot's pose estimate, a msgpack map {type: pose, v: 4, rid, step, "
                      "x_hat: [x, y], cov: [[..], [..]]} ({id} is replaced by the robot id); no sim is used")
    real.add_argument("--cmd-key", default=None, metavar="KEY",
                      help="Zenoh key the robot's command goes to (a cmd message: rid, step, u, ...; {id} allowed)")
    real.add_argument("--slot-ms", type=float, default=200.0,
                      help="round slot without the sim: a round ends after this long, or once every robot heard "
                      "before has answered (default 200)")
    agent.set_defaults(func=_one_line_errors(_agent))
    planner = sub.add_parser("planner", help="the central planner process (centralised methods over Zenoh)")
    add_experiment_args(planner)
    add_net_args(planner)
    add_fault_plan_arg(planner)
    planner.set_defaults(func=_one_line_errors(_planner))
    router = sub.add_parser("router", help="a Zenoh router (a Python session in router mode)",
                            description="A Zenoh router until Ctrl-C or SIGTERM. Sims, agents and dashboards "
                            "connect to it with --connect (as --mode client or peer).")
    add_net_args(router, mode=False)
    router.set_defaults(func=_one_line_errors(_router))
    faults = sub.add_parser("faults", help="change the agents' message faults of a running swarm",
                            description="Publish a fault plan on <ns>/ctl/faults: every agent's fault layer takes "
                            "it for the messages it receives from then on. The plan replaces the one in force "
                            "(options left out are off); --clear switches faults off. Join the swarm with the "
                            "namespace and an endpoint from its run.json.")
    add_net_args(faults)
    add_fault_args(faults)
    faults.add_argument("--clear", action="store_true", help="no faults (the other fault options must be unset)")
    faults.set_defaults(func=_one_line_errors(_faults))


def _router(args: argparse.Namespace) -> int:
    from swarm_agents.runtime.node import serve_router

    listen = tuple(args.listen) if args.listen or args.config else ("tcp/127.0.0.1:7447",)
    return serve_router(listen, tuple(args.connect), args.lease_ms, args.config)


def _net(args: argparse.Namespace) -> NetOptions:
    """The role's Zenoh session options (after checking ``--namespace``)."""
    from swarm_agents.runtime.node import NetOptions
    from swarm_agents.runtime.run import RunError
    from transport.keyexpr import validate_namespace

    try:
        validate_namespace(args.namespace)
    except ValueError as exc:
        raise RunError(f"--namespace: {exc}") from None
    return NetOptions(mode=args.mode, listen=tuple(args.listen), connect=tuple(args.connect),
                      lease_ms=args.lease_ms, connect_wait_s=args.connect_wait_s, config_file=args.config)


def _experiment(args: argparse.Namespace) -> RunOptions:
    """The run options every role process of the run shares (the fault plan: :func:`payload_fault_plan`)."""
    from swarm_agents.runtime.run import RunOptions, parse_control

    return RunOptions(scenario=args.scenario, method=args.method, robots=args.robots, steps=args.steps,
                      seed=args.seed, estimator=args.estimator, cov_scale=args.cov_scale, sigma=args.sigma,
                      transport="zenoh", round_timeout_ms=args.round_timeout_ms,
                      control_overrides=parse_control(args.control), realtime_hz=getattr(args, "realtime", None),
                      step_budget_ms=args.step_budget_ms, faults=payload_fault_plan(args))


def _sim(args: argparse.Namespace) -> int:
    import json

    from swarm_agents.runtime.node import run_main
    from swarm_agents.runtime.run import RunError
    from swarm_agents.runtime.sim_node import run_sim_node

    net = _net(args)
    opts = dataclasses.replace(_experiment(args), out=args.out, figures=args.figures, progress=not args.quiet,
                               realtime_hz=args.realtime, step_deadline_s=args.step_deadline_s)
    try:
        info = json.loads(args.run_info)
    except ValueError as exc:
        raise RunError(f"--run-info: not JSON ({exc})") from None
    if not isinstance(info, dict):
        raise RunError(f"--run-info: expected a JSON object, got {type(info).__name__}")

    async def sim_main() -> int:
        summary = await run_sim_node(opts, net, args.namespace, args.wait_agents_s, info)
        print(one_line(summary))
        return 0

    return run_main(sim_main(), "sim")


def _agent(args: argparse.Namespace) -> int:
    from swarm_agents.runtime.agent_node import run_agent_node, run_robot_node
    from swarm_agents.runtime.node import parse_ids, run_main
    from swarm_agents.runtime.run import RunError

    net = _net(args)
    opts = _experiment(args)
    ids = (args.id,) if args.id is not None else parse_ids(args.ids)
    if (args.pose_key is None) != (args.cmd_key is None):
        raise RunError("--pose-key and --cmd-key go together (a robot without the sim needs both)")
    if args.pose_key is not None:
        return run_main(run_robot_node(opts, ids, net, args.namespace, args.pose_key, args.cmd_key,
                                       args.slot_ms, args.steps), "agent")
    return run_main(run_agent_node(opts, ids, net, args.namespace, bundle=args.bundle), "agent")


def _planner(args: argparse.Namespace) -> int:
    from swarm_agents.runtime.agent_node import run_planner_node
    from swarm_agents.runtime.node import run_main

    net = _net(args)
    return run_main(run_planner_node(_experiment(args), net, args.namespace), "planner")


def _faults(args: argparse.Namespace) -> int:
    from swarm_agents.runtime.ctl import run_faults_command
    from swarm_agents.runtime.node import run_main
    from swarm_agents.runtime.run import RunError

    net = _net(args)
    given = args.drop or args.delay_ms or args.jitter_ms or args.duplicate or args.partition
    if args.clear and given:
        raise RunError("--clear: leave out the other fault options (the plan it sends is empty)")
    if not args.clear and not given:
        raise RunError("no fault given: pass --drop/--delay-ms/--jitter-ms/--duplicate/--partition, or --clear")
    if not net.connect:
        raise RunError("--connect: give the swarm's endpoint (see the run's run.json)")
    return run_main(run_faults_command(net, args.namespace, fault_plan(args)), "faults")
