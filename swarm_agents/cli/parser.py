"""The argument parser class of the ``swarm`` command line.

:class:`Parser` is ``argparse.ArgumentParser`` whose arguments may be added on first use (``populate``):
``swarm bench`` imports the bench modules, and with them numpy, networkx and the solvers, only when a command
line reaches it, so that every other command (and every child process a run starts) builds the whole parser
tree without them.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import Any


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with an optional ``populate`` hook (see the module docstring);
    ``add_subparsers`` makes every subparser a ``Parser`` too."""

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
