"""``swarm bench``: the benchmarks of ``swarm_agents.runtime.bench_*``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import user_errors


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
    bench.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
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
            from swarm_agents.runtime.run import RunOptions, load, parse_control

            control = parse_control(args.control)
            if control:  # unknown keys and bad values fail here, before any run
                load(RunOptions(scenario=scen[0], method="dec-lct", control_overrides=control))
        except user_errors() as exc:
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
        except user_errors() as exc:
            print(f"swarm bench: error: {exc}", file=sys.stderr)
            return 2
    elif args.what == "runtime":
        from swarm_agents.runtime.bench_runtime import bench_runtime

        print(bench_runtime(quick=args.quick))
    else:
        from swarm_agents.runtime.bench_tree import bench_tree

        print(bench_tree(quick=args.quick))
    return 0
