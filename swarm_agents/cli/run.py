"""``swarm run`` (one experiment, in memory or as processes over Zenoh) and ``swarm demo`` (every method)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import (
    add_budget_arg,
    add_bundle_arg,
    add_control_arg,
    add_estimate_args,
    add_fault_args,
    add_out_arg,
    add_pacing_args,
    add_scenario_args,
    fault_plan,
    one_line,
    user_errors,
)


def add_run_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    run = sub.add_parser("run", help="run one experiment and write a run directory",
                         description="Run one experiment. Writes run.json, summary.json, metrics.csv "
                         "(and figures/ with --figures) into the run directory.")
    _add_run_args(run)
    run.set_defaults(func=cmd_run)


def add_demo_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    demo = sub.add_parser("demo", help="all methods on paper48, then the comparison table",
                          description="dec-lct as agent processes over Zenoh on loopback (4 processes of 12 robots by "
                          "default; or --transport memory), then every other method in memory, then the figures and "
                          "the comparison table (about 3-4 min for the default 100 steps).")
    demo.add_argument("--steps", type=int, default=100,
                      help="steps of every method (default 100: the crowded start and the spreading out; the "
                      "scenario's 250 with --steps 250)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.add_argument("--transport", choices=("zenoh", "memory"), default="zenoh",
                      help="how dec-lct runs (default zenoh: real processes)")
    demo.add_argument("--agents-per-process", type=int, default=12, metavar="P",
                      help="dec-lct robots per agent process over Zenoh (default 12: 4 processes; 1: 48)")
    demo.set_defaults(func=cmd_demo)


def _add_run_args(p: argparse.ArgumentParser) -> None:
    add_scenario_args(p)
    add_out_arg(p)
    p.add_argument("--transport", choices=("zenoh", "memory"), default="zenoh",
                   help="zenoh (default): a router, the sim and the agents as separate processes over Zenoh on "
                   "127.0.0.1; memory: sim and agents as asyncio tasks in one process over the in-memory bus")
    add_estimate_args(p)
    add_fault_args(p)
    p.add_argument("--kill", action="append", default=[], metavar="ID@STEP",
                   help="robot ID dies just before step STEP, repeatable (zenoh: SIGKILL of the agent process "
                   "holding it, with every robot that process holds; memory: its core stops); the sim freezes it "
                   "where it stopped and the others go on without it")
    p.add_argument("--round-timeout-ms", type=float, default=None,
                   help="per-round deadline after which an agent proceeds with what arrived (default: 2000 in "
                   "memory, 30000 over Zenoh in lockstep so a slow machine never changes the result; with "
                   "message faults twice the longest delay (memory: >= 50, Zenoh: + 300, >= 500); a quarter of "
                   "the period with --realtime)")
    p.add_argument("--figures", action="store_true", help="render Fig. 2 snapshots and Fig. 3 plots into figures/")
    p.add_argument("--dashboard", action="store_true",
                   help="serve the live dashboard (`swarm dashboard RUN_DIR`) for the length of the run; zenoh only")
    p.add_argument("--dashboard-port", type=int, default=8050, metavar="PORT",
                   help="web port of --dashboard on 127.0.0.1 (default 8050; 0: any free port)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    add_pacing_args(p)
    add_control_arg(p)
    add_budget_arg(p)
    z = p.add_argument_group("zenoh transport")
    z.add_argument("--agents-per-process", type=int, default=None, metavar="P",
                   help="robots per agent process (default: the swarm in max(4, CPU cores) processes; 1 = one "
                   "process per robot)")
    z.add_argument("--topology", choices=("router", "peer"), default="router",
                   help="router (default): a Zenoh router and client sessions; peer: a peer mesh seeded by the sim")
    z.add_argument("--namespace", default=None, help="the run's key namespace (default: a fresh swarm/run-XXXXXXXX)")
    z.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="where the swarm's entry point (router, or sim in the peer topology) listens, e.g. "
                   "tcp/0.0.0.0:7447 (default: a free port on 127.0.0.1)")
    z.add_argument("--wait-agents-s", type=float, default=180.0,
                   help="how long the sim waits for every robot's liveliness token (default 180)")
    z.add_argument("--pause", action="append", default=[], metavar="ID@START-END",
                   help="SIGSTOP the agent process holding robot ID (and every robot it holds) when the sim "
                   "reaches step START, SIGCONT at step END, repeatable: a hung process; --step-deadline-s "
                   "bounds each step it misses")
    z.add_argument("--lease-ms", type=int, default=10000,
                   help="Zenoh lease of every process of the run: a hung process is declared gone (its robots "
                   "frozen) after this many ms (default 10000)")
    add_bundle_arg(z)


def cmd_run(args: argparse.Namespace) -> int:
    from swarm_agents.runtime.launcher import LaunchError, LaunchOptions, parse_kill, parse_pause, run_zenoh
    from swarm_agents.runtime.run import RunError, RunOptions, parse_control, run_memory

    try:
        round_timeout_ms = args.round_timeout_ms
        if round_timeout_ms is None:
            round_timeout_ms = default_round_timeout_ms(args)
        kills = tuple(parse_kill(k) for k in args.kill)
        pauses = tuple(parse_pause(x) for x in args.pause)
        if pauses and args.transport == "memory":
            raise RunError("--pause: needs --transport zenoh (it stops an agent process)")
        if args.dashboard and args.transport == "memory":
            raise RunError("--dashboard: needs --transport zenoh (the in-memory bus is not reachable from the "
                           "dashboard); or run it, then `swarm replay RUN_DIR` and `swarm dashboard RUN_DIR`")
        opts = RunOptions(scenario=args.scenario, method=args.method, robots=args.robots, steps=args.steps,
                          seed=args.seed, out=args.out, transport=args.transport, estimator=args.estimator,
                          cov_scale=args.cov_scale, sigma=args.sigma, faults=fault_plan(args),
                          figures=args.figures, progress=not args.quiet, round_timeout_ms=round_timeout_ms,
                          control_overrides=parse_control(args.control), realtime_hz=args.realtime,
                          step_deadline_s=args.step_deadline_s, kills=kills, step_budget_ms=args.step_budget_ms)
        if args.transport == "memory":
            summary = run_memory(opts)
        else:
            launch = LaunchOptions(topology=args.topology, agents_per_process=args.agents_per_process,
                                   namespace=args.namespace, listen=tuple(args.listen),
                                   wait_agents_s=args.wait_agents_s, lease_ms=args.lease_ms, pauses=pauses,
                                   bundle=args.bundle)
            if args.dashboard:
                from swarm_agents.dashboard.child import DashboardChildError, with_dashboard

                try:
                    summary = with_dashboard(lambda o: run_zenoh(o, launch), opts, args.dashboard_port,
                                             wait_s=args.wait_agents_s + 120.0)
                except DashboardChildError as exc:
                    raise RunError(str(exc)) from None
            else:
                summary = run_zenoh(opts, launch)
    except user_errors() as exc:
        print(f"swarm run: error: {exc}", file=sys.stderr)
        return 2
    except LaunchError as exc:
        print(f"swarm run: error: {exc}", file=sys.stderr)
        return exc.code
    print(one_line(summary))
    return 0


def default_round_timeout_ms(args: argparse.Namespace) -> float:
    """The per-round deadline when ``--round-timeout-ms`` is not given.

    Lockstep without message faults: long (2 s in memory, 30 s over Zenoh), so that a slow machine never
    changes the result. With message faults a lost message is waited for until the deadline, round after
    round, so the deadline is what a late message needs: twice the longest delay (in memory, at least 50 ms of
    virtual time; over Zenoh 300 ms more for scheduling, at least 500 ms). With ``--realtime HZ``: a quarter
    of the period."""
    if args.realtime is not None and args.realtime > 0:
        return 250.0 / float(args.realtime)
    faulty = args.drop > 0 or args.delay_ms > 0 or args.jitter_ms > 0 or args.partition
    if not faulty:
        return 2000.0 if args.transport == "memory" else 30000.0
    late_ms = 2.0 * (float(args.delay_ms) + float(args.jitter_ms))
    return max(50.0, late_ms) if args.transport == "memory" else max(500.0, late_ms + 300.0)


def cmd_demo(args: argparse.Namespace) -> int:
    from sim_server.report import report
    from swarm_agents.core.config import DEMO_METHODS
    from swarm_agents.runtime.launcher import LaunchError, LaunchOptions, run_zenoh
    from swarm_agents.runtime.run import RunOptions, load, run_memory

    dirs = []
    try:
        for method in DEMO_METHODS:
            out = args.out / method
            opts = RunOptions(method=method, steps=args.steps, seed=args.seed, out=out, figures=True)
            if args.transport == "zenoh" and load(opts).spec.decentralized:  # agent processes over Zenoh
                opts = RunOptions(method=method, steps=args.steps, seed=args.seed, out=out, figures=True,
                                  transport="zenoh", round_timeout_ms=30000.0)
                s = run_zenoh(opts, LaunchOptions(agents_per_process=args.agents_per_process))
            else:
                s = run_memory(opts)
            print(one_line(s))
            dirs.append(out)
        print(report(dirs, args.out / "report"))
    except user_errors() as exc:
        print(f"swarm demo: error: {exc}", file=sys.stderr)
        return 2
    except LaunchError as exc:
        print(f"swarm demo: error: {exc}", file=sys.stderr)
        return exc.code
    return 0
