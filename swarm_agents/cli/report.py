"""``swarm report`` (compare run directories) and ``swarm reproduce`` (the paper's experiment over seeds)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from swarm_agents.core.config import METHODS  # plain dataclasses: no numpy before the thread settings


def add_report_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    rep = sub.add_parser("report", help="overlay several runs' Fig. 3 curves and print a comparison table")
    rep.add_argument("runs", nargs="+", type=Path, help="run directories")
    rep.add_argument("--out", type=Path, default=None, help="where to write fig3 and report.md")
    rep.add_argument("--snapshot-steps", default=None, metavar="K,K,...",
                     help="also render each run's Fig. 2 snapshot at these steps (from its recording.mcap), "
                     "e.g. 0,100,249")
    rep.set_defaults(func=cmd_report)


def add_reproduce_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
    rep.add_argument("--readme", type=Path, default=None, metavar="FILE",
                     help="also rewrite the block between the <!-- reproduce:begin --> and <!-- reproduce:end --> "
                     "lines of FILE (the project README: make reproduce passes README.md) with the claims table")
    rep.add_argument("--quiet", action="store_true", help="no progress lines")
    rep.set_defaults(func=cmd_reproduce)


def cmd_report(args: argparse.Namespace) -> int:
    from sim_server.report import ReportError, report

    try:
        print(report(args.runs, args.out, snapshot_steps=args.snapshot_steps))
    except ReportError as exc:
        print(f"swarm report: error: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from swarm_agents.runtime import reproduce as rp

    try:
        opts = rp.Options(scenarios=rp.parse_list(args.scenarios, "--scenarios"),
                          methods=METHODS if args.methods is None else rp.parse_list(args.methods, "--methods"),
                          seeds=args.seeds, steps=args.steps, out=args.out, runs=args.runs, jobs=args.jobs,
                          snapshot_steps=None if args.snapshot_steps is None else rp.parse_steps(args.snapshot_steps),
                          progress=not args.quiet, readme=args.readme)
        readme = rp.reproduce(opts)
    except rp.ReproduceError as exc:
        print(f"swarm reproduce: error: {exc}", file=sys.stderr)
        return 2
    print(readme.read_text(encoding="utf-8"))
    print(f"written: {readme}")
    return 0
