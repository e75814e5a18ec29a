"""The ``swarm`` command line: run, report, bench, demo (and the per-role commands of the runtime).

Bad input from a user gets one line that says what to do and exit code 2; nothing here prints a traceback
for a mistake the user can fix.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from swarm_agents.runtime.node import NetOptions

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # BLAS threads oversubscribe 2 cores badly (set before numpy loads)

METHODS_HELP = ("dec-lct (the paper, decentralised agents; default), central-lct (same tree and QP solved "
                "centrally: the reference), mccst (LCT without uncertainty, deterministic safety rows), "
                "mccst-uncertain (the same with uncertainty-aware safety rows), fixed-lct (initial LCT frozen), "
                "fixed-graph (initial communication graph frozen), nominal (no constraints)")


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper48", help="scenario name in deploy/scenarios or a TOML path")
    p.add_argument("--method", default="dec-lct", help=METHODS_HELP)
    p.add_argument("--robots", type=int, default=None, help="override the number of robots")
    p.add_argument("--steps", type=int, default=None, help="override the number of steps")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise generators (default 0)")
    p.add_argument("--out", type=Path, default=None,
                   help="run directory (default runs/<scenario>-<method>-s<seed>-<time>)")
    p.add_argument("--transport", choices=("zenoh", "memory"), default="zenoh",
                   help="zenoh (default): a router, the sim and the agents as separate processes over Zenoh on "
                   "127.0.0.1; memory: sim and agents as asyncio tasks in one process over the in-memory bus")
    p.add_argument("--estimator", choices=("raw", "kalman"), default=None, help="override the scenario's estimator")
    p.add_argument("--sigma", type=float, default=None, help="override every confidence level sigma_s/o/c")
    p.add_argument("--cov-scale", type=float, default=None, help="override the sensor covariance scale")
    _add_fault_args(p)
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
    _add_pacing_args(p)
    p.add_argument("--control", action="append", default=[], metavar="KEY=VALUE",
                   help="override one [control] value of the scenario (VALUE is JSON), repeatable")
    _add_budget_arg(p)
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
    z.add_argument("--bundle", action=argparse.BooleanOptionalAction, default=True,
                   help=BUNDLE_HELP)


BUNDLE_HELP = ("send the peer messages an agent process publishes in one loop turn as one Zenoh publication "
               "(<ns>/bundle/<ids>); on by default for processes hosting several robots. --no-bundle: one "
               "publication per message, for outside sessions that listen on <ns>/agent/*/admm")


def _add_pacing_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--realtime", type=float, default=None, metavar="HZ",
                   help="run steps on a wall-clock period of 1/HZ (default: lockstep, deterministic)")
    p.add_argument("--step-deadline-s", type=float, default=60.0,
                   help="lockstep: how long the sim waits for every command before applying u = 0 (default 60)")


def _add_experiment_args(p: argparse.ArgumentParser) -> None:
    """What every role process of one run must agree on (the launcher passes the same values to all)."""
    p.add_argument("--scenario", default="paper48", help="scenario name in deploy/scenarios or a TOML path")
    p.add_argument("--method", default="dec-lct", help=METHODS_HELP)
    p.add_argument("--robots", type=int, default=None, help="override the number of robots")
    p.add_argument("--steps", type=int, default=None, help="override the number of steps")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise generators (default 0)")
    p.add_argument("--estimator", choices=("raw", "kalman"), default=None, help="override the scenario's estimator")
    p.add_argument("--sigma", type=float, default=None, help="override every confidence level sigma_s/o/c")
    p.add_argument("--cov-scale", type=float, default=None, help="override the sensor covariance scale")
    p.add_argument("--round-timeout-ms", type=float, default=30000.0,
                   help="per-round deadline of the agents (default 30000: never fires in lockstep)")
    p.add_argument("--control", action="append", default=[], metavar="KEY=VALUE",
                   help="override one [control] value of the scenario (VALUE is JSON), repeatable")
    _add_budget_arg(p)


def _add_budget_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--step-budget-ms", type=float, default=None, metavar="MS",
                   help="real-time budget of a step from the measurement's arrival: when it runs out each robot "
                   "answers with its certified deadline answer (docs/algorithms.md); the lockstep budget in "
                   "rounds is --control step_round_budget=R")


def _add_net_args(p: argparse.ArgumentParser, mode: bool = True) -> None:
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


PARTITION_HELP = ("cut agent-to-agent traffic between groups of robots during steps START..END-1, e.g. "
                  "0,1,2|3,4,5@100-130 (repeatable; robots in no group are not cut)")


def _add_fault_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--drop", type=float, default=0.0, help="agent-to-agent message drop probability")
    p.add_argument("--delay-ms", type=float, default=0.0, help="agent-to-agent message delay (ms)")
    p.add_argument("--jitter-ms", type=float, default=0.0,
                   help="extra delay per message copy, uniform in [0, JITTER_MS) ms, added to --delay-ms")
    p.add_argument("--duplicate", type=float, default=0.0, help="message duplication probability")
    p.add_argument("--partition", action="append", default=[], metavar="A,B|C,D@START-END", help=PARTITION_HELP)


def _add_role_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sim = sub.add_parser("sim", help="the sim server process alone (multi-machine runs)",
                         description="The sim server on a Zenoh session: waits for every robot's liveliness "
                         "token, runs the steps (lockstep unless --realtime), writes the run directory.")
    _add_experiment_args(sim)
    _add_net_args(sim)
    _add_pacing_args(sim)
    sim.add_argument("--out", type=Path, default=None,
                     help="run directory (default runs/<scenario>-<method>-s<seed>-<time>)")
    sim.add_argument("--wait-agents-s", type=float, default=180.0,
                     help="how long to wait for every robot's liveliness token before step 0 (default 180)")
    sim.add_argument("--figures", action="store_true", help="render figures into the run directory at the end")
    sim.add_argument("--quiet", action="store_true", help="no progress output")
    sim.add_argument("--run-info", default="{}", help=argparse.SUPPRESS)
    agent = sub.add_parser("agent", help="one agent process: one robot (--id) or several (--ids)",
                           description="Robot agents (Dec-LCT) on one Zenoh session, serving until the sim "
                           "stops the run. With --pose-key and --cmd-key the robots run without the sim: each "
                           "takes its pose from its own localization and hands its command to its own driver, "
                           "rounds close on a slot clock (--slot-ms), obstacles and targets come from the "
                           "scenario file.")
    who = agent.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", type=int, default=None, help="the robot id")
    who.add_argument("--ids", default=None, help="several robots in this process: 0-11 or 0,1,2 or 0-3,8")
    _add_experiment_args(agent)
    _add_net_args(agent)
    _add_fault_args(agent)
    agent.add_argument("--bundle", action=argparse.BooleanOptionalAction, default=True,
                       help=BUNDLE_HELP)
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
    planner = sub.add_parser("planner", help="the central planner process (centralised methods over Zenoh)")
    _add_experiment_args(planner)
    _add_net_args(planner)
    router = sub.add_parser("router", help="a Zenoh router (a Python session in router mode)",
                            description="A Zenoh router until Ctrl-C or SIGTERM. Sims, agents and dashboards "
                            "connect to it with --connect (as --mode client or peer).")
    _add_net_args(router, mode=False)
    faults = sub.add_parser("faults", help="change the agents' message faults of a running swarm",
                            description="Publish a fault plan on <ns>/ctl/faults: every agent's fault layer takes "
                            "it for the messages it receives from then on. The plan replaces the one in force "
                            "(options left out are off); --clear switches faults off. Join the swarm with the "
                            "namespace and an endpoint from its run.json.")
    _add_net_args(faults)
    _add_fault_args(faults)
    faults.add_argument("--clear", action="store_true", help="no faults (the other fault options must be unset)")


def _add_reproduce_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from swarm_agents.core.config import METHODS  # plain dataclasses: no numpy before the thread settings

    rep = sub.add_parser(
        "reproduce", help="the paper's experiment over seeds: Fig. 2, Fig. 3 and a claim-by-claim table",
        description="Run every method (MCCST with certain and with uncertain safety rows; the graph=measured "
        "variant of dec-lct and central-lct when this build has that control field) on paper48 and paper48-kf "
        "for N seeds in memory, then write Fig. 2 (seed 0, one panel per method), Fig. 3 (mean and min-max band "
        "over seeds) and README.md (the paper's section IV claims against our numbers, mean ± sd over seeds, "
        "with verdicts computed from them) to --out. Complete run directories under --runs are reused.")
    rep.add_argument("--seeds", type=int, default=5, help="seeds per method and scenario, 0..N-1 (default 5)")
    rep.add_argument("--steps", type=int, default=None, help="steps per run (default: the scenario's, 250)")
    rep.add_argument("--scenarios", default="paper48,paper48-kf",
                     help="comma list of scenario names or TOML paths (default paper48,paper48-kf)")
    rep.add_argument("--methods", default=None, metavar="M,M,...",
                     help="only these methods' runs (default all: " + ",".join(METHODS) + "); claims whose "
                     "runs are left out say 'not run'")
    rep.add_argument("--jobs", type=int, default=1, metavar="J", help="runs at a time in worker processes (default 1)")
    rep.add_argument("--out", type=Path, default=Path("docs/results"),
                     help="where the figures, README.md and results.json go (default docs/results)")
    rep.add_argument("--runs", type=Path, default=Path("runs/reproduce"),
                     help="where the run directories go and are reused from (default runs/reproduce)")
    rep.add_argument("--snapshot-steps", default=None, metavar="K,K,...",
                     help="Fig. 2 steps (default: the middle and the last step)")
    rep.add_argument("--quiet", action="store_true", help="no progress lines")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="swarm", description="Dec-LCT: decentralised global and subgroup "
                                 "connectivity maintenance under localisation uncertainty, as a message-passing "
                                 "agent runtime.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run one experiment and write a run directory",
                         description="Run one experiment. Writes run.json, summary.json, metrics.csv "
                         "(and figures/ with --figures) into the run directory.")
    _add_run_args(run)
    rep = sub.add_parser("report", help="overlay several runs' Fig. 3 curves and print a comparison table")
    rep.add_argument("runs", nargs="+", type=Path, help="run directories")
    rep.add_argument("--out", type=Path, default=None, help="where to write fig3 and report.md")
    rep.add_argument("--snapshot-steps", default=None, metavar="K,K,...",
                     help="also render each run's Fig. 2 snapshot at these steps (from its recording.mcap), "
                     "e.g. 0,100,249")
    bench = sub.add_parser("bench", help="benchmarks: core, admm, tree, wire, runtime, safety, reliability, graph")
    bench.add_argument("what", choices=("core", "admm", "tree", "wire", "runtime", "safety", "reliability", "graph"),
                       help="which benchmark (graph: the communication graph at step 0 under each reading)")
    bench.add_argument("--seeds", type=int, default=None,
                       help="safety, reliability, graph: seeds per configuration (default 10, 3, 1)")
    bench.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    bench.add_argument("--workers", "--jobs", dest="workers", type=int, default=1, metavar="W",
                       help="safety, reliability: runs in W parallel processes (safety reuses complete run "
                            "directories under runs/bench-safety; default 1)")
    bench.add_argument("--steps", type=int, default=None,
                       help="reliability, admm --online: steps per run (default 250, 60)")
    bench.add_argument("--control", action="append", default=[], metavar="KEY=VALUE",
                       help="admm --online: override one [control] value of the dec-lct runs (VALUE is JSON), "
                       "repeatable; e.g. tree_overlap=false")
    bench.add_argument("--online", action="store_true",
                       help="admm: closed-loop dec-lct per C-ADMM budget K against central-lct (bench_online.py): "
                       "perturbation ratio, rows violated, margins, lambda2, rounds per step")
    bench.add_argument("--ks", default=None, metavar="K,K,...",
                       help="admm --online: the budgets (default 2,4,6,8,12,16,24,40)")
    bench.add_argument("--plans", default="all", help="reliability: comma list of fault plans (default all)")
    bench.add_argument("--robots", type=int, default=None, help="reliability: fewer robots (a smoke run)")
    bench.add_argument("--scenario", default=None,
                       help="reliability, graph: scenario name or TOML path (default paper48; paper48-kf is the "
                       "collision-free one); admm --online: comma list (default paper48,paper48-kf)")
    bench.add_argument("--out", type=Path, default=None,
                       help="reliability, admm --online: where the run directories go (default "
                       "runs/bench-reliability, runs/bench-online)")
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
    _add_reproduce_parser(sub)
    _add_role_parsers(sub)
    from swarm_agents.dashboard import commands as dashboard_commands

    dashboard_commands.add_parsers(sub)  # dashboard, replay
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "run":
            return _cmd_run(args)
        if args.cmd == "report":
            return _cmd_report(args)
        if args.cmd == "bench":
            return _cmd_bench(args)
        if args.cmd == "demo":
            return _cmd_demo(args)
        if args.cmd == "reproduce":
            return _cmd_reproduce(args)
        if args.cmd in ("sim", "agent", "planner", "router", "faults"):
            return _cmd_role(args)
        if args.cmd in ("dashboard", "replay"):
            from swarm_agents.dashboard import commands as dashboard_commands

            return dashboard_commands.main(args)
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130
    return 2


def _user_errors() -> tuple[type[Exception], ...]:
    from sim_server.report import ReportError
    from sim_server.scenario import ScenarioError
    from swarm_agents.core.config import ConfigError
    from swarm_agents.runtime.run import RunError

    return (ScenarioError, ConfigError, RunError, ReportError)


def _cmd_run(args: argparse.Namespace) -> int:
    from swarm_agents.runtime.launcher import LaunchError, LaunchOptions, parse_kill, parse_pause, run_zenoh
    from swarm_agents.runtime.run import RunError, RunOptions, run_memory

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
                          cov_scale=args.cov_scale, sigma=args.sigma, drop=args.drop, delay_ms=args.delay_ms,
                          jitter_ms=args.jitter_ms, duplicate=args.duplicate, figures=args.figures,
                          progress=not args.quiet, round_timeout_ms=round_timeout_ms,
                          control_overrides=_control(args.control), realtime_hz=args.realtime,
                          step_deadline_s=args.step_deadline_s, kills=kills, partitions=tuple(args.partition),
                          step_budget_ms=args.step_budget_ms)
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
    except _user_errors() as exc:
        print(f"swarm run: error: {exc}", file=sys.stderr)
        return 2
    except LaunchError as exc:
        print(f"swarm run: error: {exc}", file=sys.stderr)
        return exc.code
    print(_one_line(summary))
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


def _control(items: Sequence[str]) -> tuple[tuple[str, object], ...]:
    import json

    from swarm_agents.runtime.run import RunError

    out: list[tuple[str, object]] = []
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise RunError(f"--control: expected KEY=VALUE, got {item!r}")
        try:
            value: object = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out.append((key, value))
    return tuple(out)


def _cmd_role(args: argparse.Namespace) -> int:
    """``swarm sim | agent | planner | router``: one process of a (possibly multi-machine) run."""
    try:
        if args.cmd == "router":
            from swarm_agents.runtime.node import serve_router

            listen = tuple(args.listen) if args.listen or args.config else ("tcp/127.0.0.1:7447",)
            return serve_router(listen, tuple(args.connect), args.lease_ms, args.config)
        return _run_role(args)
    except _user_errors() as exc:
        print(f"swarm {args.cmd}: error: {exc}", file=sys.stderr)
        return 2


def _run_role(args: argparse.Namespace) -> int:
    import dataclasses
    import json

    from swarm_agents.runtime.node import NetOptions, parse_ids, run_main
    from swarm_agents.runtime.run import RunError, RunOptions
    from transport.keyexpr import validate_namespace

    try:
        validate_namespace(args.namespace)
    except ValueError as exc:
        raise RunError(f"--namespace: {exc}") from None
    net = NetOptions(mode=args.mode, listen=tuple(args.listen), connect=tuple(args.connect),
                     lease_ms=args.lease_ms, connect_wait_s=args.connect_wait_s, config_file=args.config)
    if args.cmd == "faults":
        return _faults(args, net)
    common = RunOptions(scenario=args.scenario, method=args.method, robots=args.robots, steps=args.steps,
                        seed=args.seed, estimator=args.estimator, cov_scale=args.cov_scale, sigma=args.sigma,
                        transport="zenoh", round_timeout_ms=args.round_timeout_ms,
                        control_overrides=_control(args.control), realtime_hz=getattr(args, "realtime", None),
                        step_budget_ms=args.step_budget_ms)
    if args.cmd == "sim":
        from swarm_agents.runtime.sim_node import run_sim_node

        opts = dataclasses.replace(common, out=args.out, figures=args.figures, progress=not args.quiet,
                                   realtime_hz=args.realtime, step_deadline_s=args.step_deadline_s)
        info = json.loads(args.run_info)

        async def sim_main() -> int:
            summary = await run_sim_node(opts, net, args.namespace, args.wait_agents_s, info)
            print(_one_line(summary))
            return 0

        return run_main(sim_main(), "sim")
    if args.cmd == "agent":
        from swarm_agents.runtime.agent_node import run_agent_node

        opts = dataclasses.replace(common, drop=args.drop, delay_ms=args.delay_ms, jitter_ms=args.jitter_ms,
                                   duplicate=args.duplicate, partitions=tuple(args.partition))
        ids = (args.id,) if args.id is not None else parse_ids(args.ids)
        if (args.pose_key is None) != (args.cmd_key is None):
            raise RunError("--pose-key and --cmd-key go together (a robot without the sim needs both)")
        if args.pose_key is not None:
            from swarm_agents.runtime.agent_node import run_robot_node

            return run_main(run_robot_node(opts, ids, net, args.namespace, args.pose_key, args.cmd_key,
                                           args.slot_ms, args.steps), "agent")
        return run_main(run_agent_node(opts, ids, net, args.namespace, bundle=args.bundle), "agent")
    from swarm_agents.runtime.agent_node import run_planner_node

    return run_main(run_planner_node(common, net, args.namespace), "planner")


def _faults(args: argparse.Namespace, net: NetOptions) -> int:
    from swarm_agents.runtime.ctl import run_faults_command
    from swarm_agents.runtime.node import run_main
    from swarm_agents.runtime.run import RunError
    from transport.fault import FaultPlan, Partition

    given = args.drop or args.delay_ms or args.jitter_ms or args.duplicate or args.partition
    if args.clear and given:
        raise RunError("--clear: leave out the other fault options (the plan it sends is empty)")
    if not args.clear and not given:
        raise RunError("no fault given: pass --drop/--delay-ms/--jitter-ms/--duplicate/--partition, or --clear")
    if not net.connect:
        raise RunError("--connect: give the swarm's endpoint (see the run's run.json)")
    try:
        plan = FaultPlan(drop=args.drop, delay_ms=args.delay_ms, jitter_ms=args.jitter_ms, duplicate=args.duplicate,
                         partitions=tuple(Partition.parse(sp) for sp in args.partition))
    except ValueError as exc:
        raise RunError(f"fault options: {exc}") from None
    return run_main(run_faults_command(net, args.namespace, plan), "faults")


def _one_line(s: dict[str, object]) -> str:
    def f(k: str) -> str:
        v = s.get(k)
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    return (f"{s['method']} {s['scenario']} seed {s['seed']}: steps {f('steps_completed')}, collisions "
            f"{f('collisions')}, min margin {f('min_safety_margin')}, min lambda2 {f('min_lambda2')} "
            f"(subgroups {f('min_lambda2_subgroup')}), final task distance {f('final_task_distance')}, mean "
            f"perturbation {f('mean_perturbation')}, infeasible steps {f('infeasible_steps')}")


def _cmd_report(args: argparse.Namespace) -> int:
    from sim_server.report import ReportError, report

    try:
        print(report(args.runs, args.out, snapshot_steps=args.snapshot_steps))
    except ReportError as exc:
        print(f"swarm report: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "core":
        from swarm_agents.runtime.bench_core import bench_core

        print(bench_core(quick=args.quick))
    elif args.what == "admm" and args.online:
        from swarm_agents.runtime import bench_online as onl

        try:
            ks = onl.KS if args.ks is None else tuple(int(k) for k in args.ks.split(","))
        except ValueError:
            print(f"swarm bench: error: --ks: a comma list of integers, got {args.ks!r}", file=sys.stderr)
            return 2
        if not ks or min(ks) < 1 or args.workers < 1:
            print("swarm bench: error: --ks must be >= 1 each and --jobs >= 1", file=sys.stderr)
            return 2
        scen = onl.SCENARIOS if args.scenario is None else tuple(args.scenario.split(","))
        try:
            control = _control(args.control)
            if control:  # unknown keys and bad values fail here, before any run
                from swarm_agents.runtime.run import RunOptions, load

                load(RunOptions(scenario=scen[0], method="dec-lct", control_overrides=control))
        except _user_errors() as exc:
            print(f"swarm bench: error: {exc}", file=sys.stderr)
            return 2
        print(onl.bench_online(ks, scen, seeds=args.seeds or 3, steps=args.steps or 60,
                               out=args.out or Path("runs/bench-online"), jobs=args.workers, control=control))
    elif args.what == "admm":
        from swarm_agents.runtime.bench_admm import bench_admm

        print(bench_admm(sizes=(48, 200) if args.quick else (48, 200, 500)))
    elif args.what == "wire":
        from swarm_agents.runtime.bench_wire import bench_wire

        print(bench_wire(batch=100 if args.quick else 400))
    elif args.what == "safety":
        from swarm_agents.runtime.bench_safety import bench_safety

        if args.workers < 1:
            print(f"swarm bench: error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
            return 2
        print(bench_safety(seeds=2 if args.quick else (args.seeds or 10), workers=args.workers))
    elif args.what == "reliability":
        from swarm_agents.runtime import bench_reliability as rel

        return rel.run_checked(args.seeds or 3, args.steps or 250, args.plans,
                               args.out or Path("runs/bench-reliability"), args.scenario or "paper48", args.robots,
                               args.workers)
    elif args.what == "graph":
        from swarm_agents.runtime.bench_graph import bench_graph

        if args.seeds is not None and args.seeds < 1:
            print(f"swarm bench: error: --seeds must be >= 1, got {args.seeds}", file=sys.stderr)
            return 2
        try:
            print(bench_graph(args.scenario or "paper48", args.seeds or 1))
        except _user_errors() as exc:
            print(f"swarm bench: error: {exc}", file=sys.stderr)
            return 2
    elif args.what == "runtime":
        from swarm_agents.runtime.bench_runtime import bench_runtime

        print(bench_runtime(quick=args.quick))
    else:
        from swarm_agents.runtime.bench_tree import bench_tree

        print(bench_tree(quick=args.quick))
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from swarm_agents.core.config import METHODS
    from swarm_agents.runtime import reproduce as rp

    try:
        opts = rp.Options(scenarios=rp.parse_list(args.scenarios, "--scenarios"),
                          methods=METHODS if args.methods is None else rp.parse_list(args.methods, "--methods"),
                          seeds=args.seeds, steps=args.steps, out=args.out, runs=args.runs, jobs=args.jobs,
                          snapshot_steps=None if args.snapshot_steps is None else rp.parse_steps(args.snapshot_steps),
                          progress=not args.quiet)
        readme = rp.reproduce(opts)
    except rp.ReproduceError as exc:
        print(f"swarm reproduce: error: {exc}", file=sys.stderr)
        return 2
    print(readme.read_text(encoding="utf-8"))
    print(f"written: {readme}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from sim_server.report import report
    from swarm_agents.runtime.launcher import LaunchError, LaunchOptions, run_zenoh
    from swarm_agents.runtime.run import RunOptions, run_memory

    dirs = []
    try:
        for method in ("dec-lct", "central-lct", "mccst", "fixed-lct", "fixed-graph", "nominal"):
            out = args.out / method
            opts = RunOptions(method=method, steps=args.steps, seed=args.seed, out=out, figures=True)
            if method == "dec-lct" and args.transport == "zenoh":
                opts = RunOptions(method=method, steps=args.steps, seed=args.seed, out=out, figures=True,
                                  transport="zenoh", round_timeout_ms=30000.0)
                s = run_zenoh(opts, LaunchOptions(agents_per_process=args.agents_per_process))
            else:
                s = run_memory(opts)
            print(_one_line(s))
            dirs.append(out)
        print(report(dirs, args.out / "report"))
    except _user_errors() as exc:
        print(f"swarm demo: error: {exc}", file=sys.stderr)
        return 2
    except LaunchError as exc:
        print(f"swarm demo: error: {exc}", file=sys.stderr)
        return exc.code
    return 0


if __name__ == "__main__":
    sys.exit(main())
