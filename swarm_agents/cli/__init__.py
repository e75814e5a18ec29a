"""The ``swarm`` command line: run, report, bench, demo (and the per-role commands of the runtime).

Every subcommand's parser binds its handler with ``set_defaults(func=...)``; :func:`main` parses and calls
``args.func(args)``, which returns the exit code. Bad input from a user gets one line that says what to do and
exit code 2; nothing here prints a traceback for a mistake the user can fix.

Where the commands are: :mod:`.run` (run, demo), :mod:`.report` (report, reproduce), :mod:`.bench` (bench:
each ``swarm_agents.runtime.bench_*`` module registers its own), :mod:`.roles` (sim, agent, planner, router,
faults), ``swarm_agents.dashboard.commands`` (dashboard, replay); :mod:`.options` holds the option groups they
share and :mod:`.parser` the parser class and the global options ``--version`` and ``-v``.
"""

from __future__ import annotations

import argparse
import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # BLAS threads oversubscribe 2 cores badly (set before numpy loads)

import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from typing import cast  # noqa: E402

from . import bench, report, roles, run  # noqa: E402
from .parser import Parser, add_global_options  # noqa: E402
from .run import default_round_timeout_ms  # noqa: E402

__all__ = ["build_parser", "default_round_timeout_ms", "main"]


def build_parser() -> Parser:
    """The whole ``swarm`` parser (``swarm bench``'s subcommands are added on its first use)."""
    ap = Parser(prog="swarm", description="Dec-LCT: decentralised global and subgroup connectivity maintenance "
                "under localisation uncertainty, as a message-passing agent runtime.")
    add_global_options(ap)
    # every subparser is a Parser (add_subparsers' default class); the adders need only the ArgumentParser API
    sub = cast("argparse._SubParsersAction[argparse.ArgumentParser]", ap.add_subparsers(dest="cmd", required=True))
    run.add_run_parser(sub)
    report.add_report_parser(sub)
    bench.add_parser(sub)
    run.add_demo_parser(sub)
    report.add_reproduce_parser(sub)
    roles.add_parsers(sub)
    from swarm_agents.dashboard import commands as dashboard_commands

    dashboard_commands.add_parsers(sub)  # dashboard, replay
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """``swarm``: parse ``argv`` (default ``sys.argv[1:]``), run the command; returns the exit code."""
    from swarm_agents.runtime.logs import set_verbosity

    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help, --version or a usage error, said on stdout / stderr
        return exc.code if isinstance(exc.code, int) else 0
    set_verbosity(args.verbose, args.cmd)
    try:
        code: int = args.func(args)
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130
    return code
