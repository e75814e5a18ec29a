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

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # BLAS threads oversubscribe 2 cores badly (set before numpy loads)

METHODS_HELP = ("dec-lct (the paper, decentralised agents; default), central-lct (same tree and QP solved "
                "centrally: the reference), mccst (LCT without uncertainty), fixed-lct (initial LCT frozen), "
                "fixed-graph (initial communication graph frozen), nominal (no constraints)")


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper48", help="scenario name in deploy/scenarios or a TOML path")
    p.add_argument("--method", default="dec-lct", help=METHODS_HELP)
    p.add_argument("--robots", type=int, default=None, help="override the number of robots")
    p.add_argument("--steps", type=int, default=None, help="override the number of steps")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise generators (default 0)")
    p.add_argument("--out", type=Path, default=None,
                   help="run directory (default runs/<scenario>-<method>-s<seed>-<time>)")
    p.add_argument("--transport", choices=("memory",), default="memory",
                   help="memory: sim and agents as asyncio tasks in one process over the in-memory bus")
    p.add_argument("--estimator", choices=("raw", "kalman"), default=None, help="override the scenario's estimator")
    p.add_argument("--sigma", type=float, default=None, help="override every confidence level sigma_s/o/c")
    p.add_argument("--cov-scale", type=float, default=None, help="override the sensor covariance scale")
    p.add_argument("--drop", type=float, default=0.0, help="agent-to-agent message drop probability")
    p.add_argument("--delay-ms", type=float, default=0.0, help="agent-to-agent message delay (ms)")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="uniform jitter added to the delay (+- ms)")
    p.add_argument("--duplicate", type=float, default=0.0, help="message duplication probability")
    p.add_argument("--round-timeout-ms", type=float, default=2000.0,
                   help="per-round deadline after which an agent proceeds with what arrived (default 2000)")
    p.add_argument("--figures", action="store_true", help="render Fig. 2 snapshots and Fig. 3 plots into figures/")
    p.add_argument("--quiet", action="store_true", help="no progress output")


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
    bench = sub.add_parser("bench", help="benchmarks: core, admm, tree")
    bench.add_argument("what", choices=("core", "admm", "tree"), help="which benchmark")
    bench.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    demo = sub.add_parser("demo", help="all methods on paper48, then the comparison table")
    demo.add_argument("--steps", type=int, default=None)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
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
    from swarm_agents.runtime.run import RunOptions, run_memory

    opts = RunOptions(scenario=args.scenario, method=args.method, robots=args.robots, steps=args.steps,
                      seed=args.seed, out=args.out, transport=args.transport, estimator=args.estimator,
                      cov_scale=args.cov_scale, sigma=args.sigma, drop=args.drop, delay_ms=args.delay_ms,
                      jitter_ms=args.jitter_ms, duplicate=args.duplicate, figures=args.figures,
                      progress=not args.quiet, round_timeout_ms=args.round_timeout_ms)
    try:
        summary = run_memory(opts)
    except _user_errors() as exc:
        print(f"swarm run: error: {exc}", file=sys.stderr)
        return 2
    print(_one_line(summary))
    return 0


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
        print(report(args.runs, args.out))
    except ReportError as exc:
        print(f"swarm report: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "core":
        from swarm_agents.runtime.bench_core import bench_core

        print(bench_core(quick=args.quick))
    elif args.what == "admm":
        from swarm_agents.runtime.bench_admm import bench_admm

        print(bench_admm(sizes=(48, 200) if args.quick else (48, 200, 500)))
    else:
        from swarm_agents.runtime.bench_tree import bench_tree

        print(bench_tree(quick=args.quick))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from sim_server.report import report
    from swarm_agents.runtime.run import RunOptions, run_memory

    dirs = []
    for method in ("dec-lct", "central-lct", "mccst", "fixed-lct", "fixed-graph", "nominal"):
        out = args.out / method
        s = run_memory(RunOptions(method=method, steps=args.steps, seed=args.seed, out=out, figures=True))
        print(_one_line(s))
        dirs.append(out)
    print(report(dirs, args.out / "report"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
