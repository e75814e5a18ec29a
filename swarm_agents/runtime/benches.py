"""The ``swarm bench`` benchmarks: which there are, and the options several of them take.

Every bench module ``bench_<name>`` registers its own ``swarm bench <name>`` subcommand with
``add_parser(sub)``: its options, and the handler it binds with ``set_defaults(func=...)``, which returns the
exit code. ``swarm_agents.cli`` adds them in ``BENCHES`` order the first time a command line reaches
``swarm bench``. The helpers below add an option several benches take, with the same name, default and help
in each. Only argparse is imported here: the CLI loads this module to build its parser.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

BENCHES = ("core", "admm", "tree", "wire", "runtime", "safety", "reliability", "graph", "scale")
"""The bench names, in the order ``swarm bench --help`` lists them; ``bench_<name>`` is the module."""

Handler = Callable[[argparse.Namespace], int]


def add_bench_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str, doc: str | None,
                     func: Handler) -> argparse.ArgumentParser:
    """The ``swarm bench <name>`` parser, its help the first line of the module docstring ``doc`` (after its
    ``swarm bench <name>``: prefix), bound to ``func``."""
    line = (doc or "").strip().split("\n", 1)[0].replace("``", "")
    summary = line.split(": ", 1)[1] if line.startswith(f"swarm bench {name}: ") else line
    p = sub.add_parser(name, help=summary, description=summary)
    p.set_defaults(func=func)
    return p


def add_quick_bench(sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str, doc: str | None,
                    run: Callable[[bool], str]) -> argparse.ArgumentParser:
    """A bench whose one option is ``--quick``: its handler prints ``run(quick)``."""
    def command(args: argparse.Namespace) -> int:
        print(run(args.quick))
        return 0

    p = add_bench_parser(sub, name, doc, command)
    add_quick(p)
    return p


def add_seeds(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=int, default=None,
                   help="safety, reliability, graph: seeds per configuration (default 10, 3, 1)")


def add_quick(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")


def add_workers(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", "--jobs", dest="workers", type=int, default=1, metavar="W",
                   help="safety, reliability: runs in W parallel processes (safety reuses complete run "
                        "directories under runs/bench-safety; default 1)")


def add_steps(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=None,
                   help="reliability, admm --online: steps per run (default 250, 60)")


def add_scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=None,
                   help="reliability, graph: scenario name or TOML path (default paper48; paper48-kf is the "
                   "collision-free one); admm --online: comma list (default paper48,paper48-kf)")


def add_out(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None,
                   help="reliability, admm --online: where the run directories go (default "
                   "runs/bench-reliability, runs/bench-online)")


def error(message: str) -> int:
    """A user error of a bench: one line ``swarm bench: error: ...`` on stderr; returns the exit code, 2."""
    print(f"swarm bench: error: {message}", file=sys.stderr)
    return 2
