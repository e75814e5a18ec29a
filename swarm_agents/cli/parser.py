"""The argument parser class of the ``swarm`` command line, and its two global options.

:class:`Parser` is ``argparse.ArgumentParser`` with two changes. A usage error (bad option value, unknown
option, missing argument) is one line on stderr, ``swarm run: error: --method: invalid choice: ...; see swarm
run --help``, and exit code 2, like every other user error of the CLI. A parser may be filled on first use
(``populate``): ``swarm bench`` imports the bench modules, and with them numpy, networkx and the solvers, only
when a command line reaches it, so that every other command (and every child process a run starts) builds the
whole parser tree without them.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

DIST = "declct-swarm"
"""The distribution whose version ``swarm --version`` prints."""


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with one-line usage errors and an optional ``populate`` hook (see the module
    docstring); ``add_subparsers`` makes every subparser a ``Parser`` too."""

    def __init__(self, *args: Any, populate: Callable[[Parser], None] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._populate = populate

    def populated(self) -> Parser:
        """This parser with its arguments added (``populate`` runs once, on the first call)."""
        fill, self._populate = self._populate, None
        if fill is not None:
            fill(self)
        return self

    def parse_known_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                         namespace: argparse.Namespace | None = None) -> tuple[argparse.Namespace, list[str]]:
        return super(Parser, self.populated()).parse_known_args(args, namespace)

    def format_usage(self) -> str:
        return super(Parser, self.populated()).format_usage()

    def format_help(self) -> str:
        return super(Parser, self.populated()).format_help()

    def error(self, message: str) -> NoReturn:
        # argparse says "argument --x: problem"; the CLI's own errors say "--x: problem"
        self.exit(2, f"{self.prog}: error: {message.removeprefix('argument ')}; see {self.prog} --help\n")


def package_version() -> str:
    """The installed version of ``declct-swarm``, or a note that it is not installed (a source tree on
    PYTHONPATH)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(DIST)
    except PackageNotFoundError:
        return "(version unknown: declct-swarm is not installed)"


class VersionAction(argparse.Action):
    """``--version``: print ``swarm <version>`` and exit 0; the version is looked up only when asked for."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        print(f"{parser.prog} {package_version()}")
        parser.exit()


def add_global_options(p: argparse.ArgumentParser) -> None:
    """``--version`` and ``-v/--verbose`` on the top-level parser (before the command: ``swarm -v run ...``)."""
    p.add_argument("--version", action=VersionAction, help="print the version and exit")
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="log more: -v info, -vv debug (default: warnings only); the processes a run starts log "
                   "at the same level")
