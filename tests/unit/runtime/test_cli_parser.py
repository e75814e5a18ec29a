"""The ``swarm`` parser: every subcommand bound to a handler, --version, -v, one-line usage errors.

References: the installed distribution's metadata (importlib.metadata, not the CLI's lookup) for the version;
the logging module's own root level for -v; the parser tree walked through argparse's actions, not through
the CLI's dispatch, for the handlers; the method list of the config module for the choices.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import logging
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarm_agents.cli import build_parser, main
from swarm_agents.core.config import METHODS
from swarm_agents.runtime.launcher import Swarm
from swarm_agents.runtime.logs import child_flags

COMMANDS = {"run", "report", "bench", "demo", "reproduce", "sim", "agent", "planner", "router", "faults",
            "dashboard", "replay"}
BENCHES = {"core", "admm", "tree", "wire", "runtime", "safety", "reliability", "graph", "scale"}


def _subcommands(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    p.format_help()  # fills a parser that waits for its first use (swarm bench)
    out: dict[str, argparse.ArgumentParser] = {}
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            out.update(action.choices)
    return out


def _leaves(p: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...],
                                                                                      argparse.ArgumentParser]]:
    subs = _subcommands(p)
    if not subs:
        yield path, p
    for name, sp in subs.items():
        yield from _leaves(sp, (*path, name))


def test_every_subcommand_has_a_handler() -> None:
    top = build_parser()
    assert set(_subcommands(top)) == COMMANDS
    assert set(_subcommands(_subcommands(top)["bench"])) == BENCHES
    leaves = dict(_leaves(top))
    assert len(leaves) == len(COMMANDS) - 1 + len(BENCHES)
    for path, p in leaves.items():
        assert callable(p.get_default("func")), " ".join(path)


@pytest.fixture
def root_level() -> Iterator[None]:
    root = logging.getLogger()
    level = root.level
    yield
    root.setLevel(level)


def test_version_prints_the_installed_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"swarm {importlib.metadata.version('declct-swarm')}\n"


def test_version_without_the_package_installed_says_so(capsys: pytest.CaptureFixture[str],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    def missing(name: str) -> str:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", missing)
    assert main(["--version"]) == 0
    assert capsys.readouterr().out == "swarm (version unknown: declct-swarm is not installed)\n"


@pytest.mark.usefixtures("root_level")
@pytest.mark.parametrize(("flags", "level"), [([], logging.WARNING), (["-v"], logging.INFO),
                                              (["-vv"], logging.DEBUG), (["--verbose", "-vv"], logging.DEBUG)])
def test_verbose_sets_the_log_level_and_the_children_get_it(flags: list[str], level: int,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    logging.getLogger().setLevel(logging.WARNING)
    # a command that fails at once (faults without --connect), after the level is set
    assert main([*flags, "faults", "--clear"]) == 2
    assert "--connect" in capsys.readouterr().err
    assert logging.getLogger().level == level
    assert child_flags() == {logging.WARNING: [], logging.INFO: ["-v"], logging.DEBUG: ["-vv"]}[level]


@pytest.mark.usefixtures("root_level")
def test_the_launcher_puts_the_flags_where_the_child_parses_them(tmp_path: Path) -> None:
    logging.getLogger().setLevel(logging.DEBUG)
    swarm = Swarm(sys.executable, tmp_path, grace_s=5.0)
    try:
        child = swarm.start("version", ["--version"])
        assert child.proc.wait(timeout=120) == 0
    finally:
        swarm.close()
    argv = child.proc.args  # [python, -m, swarm_agents.cli, *flags, *argv]
    assert isinstance(argv, list) and argv[3:] == ["-vv", "--version"]
    assert (tmp_path / "version.log").read_text().startswith("swarm ")


@pytest.mark.parametrize("argv", [["run", "--method", "magic"], ["planner", "--method", "magic"],
                                  ["agent", "--id", "0", "--method", "magic"]])
def test_a_bad_choice_is_one_line_and_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1, err
    assert err.startswith(f"swarm {argv[0]}: error: --method: invalid choice: 'magic'"), err
    assert all(m in err for m in METHODS) and err.rstrip().endswith(f"see swarm {argv[0]} --help")


def test_bench_admm_online_is_parsed_by_the_admm_bench(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "admm", "--online", "--ks", "8,x", "--jobs", "2"]) == 2
    assert capsys.readouterr().err == "swarm bench: error: --ks: a comma list of integers, got '8,x'\n"
    args = build_parser().parse_args(["bench", "admm", "--online", "--ks", "8,16", "--seeds", "3", "--steps", "60",
                                      "--jobs", "2", "--scenario", "paper48", "--control", "tree_overlap=false"])
    assert (args.what, args.online, args.ks, args.seeds, args.steps, args.workers, args.scenario, args.control) == (
        "admm", True, "8,16", 3, 60, 2, "paper48", ["tree_overlap=false"])


def test_building_the_parser_imports_no_bench() -> None:
    code = ("import sys; from swarm_agents.cli import build_parser; build_parser().parse_args(['router']); "
            "print(sorted(m for m in sys.modules if m.startswith('swarm_agents.runtime.bench_')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]"
