"""``swarm bench``: one subcommand per bench module, each registered by the module itself.

The bench modules import numpy, networkx and the solvers, so they are imported (and their subcommands added)
only when a command line reaches ``swarm bench`` (:class:`.parser.Parser`'s ``populate``).
"""

from __future__ import annotations

import argparse
import importlib

from swarm_agents.runtime.benches import BENCHES

from .parser import Parser


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sub.add_parser("bench", help="benchmarks: " + ", ".join(BENCHES), populate=_add_benches)


def _add_benches(bench: Parser) -> None:
    """Every ``swarm_agents.runtime.bench_<name>`` adds its ``swarm bench <name>`` (``add_parser``)."""
    benches = bench.add_subparsers(dest="what", required=True, help="which benchmark")
    for name in BENCHES:
        importlib.import_module(f"swarm_agents.runtime.bench_{name}").add_parser(benches)
