"""Log verbosity: the level ``swarm -v`` / ``-vv`` sets in this process, and the same flags for its children.

A run's child processes (router, sim, agents, planner, dashboard) log at the level of the process that
starts them: :func:`child_flags` turns this process's root log level back into ``-v`` flags for their command
lines. Only ``logging`` is imported here: the CLI calls it before anything heavy is loaded.
"""

from __future__ import annotations

import logging
import sys

LOG_FORMAT = "%(asctime)s {role} %(name)s: %(message)s"
"""The stderr log format of a ``swarm`` process; ``{role}`` is its command (sim, agent, run, ...)."""


def set_verbosity(verbose: int, role: str) -> None:
    """Apply ``-v`` (info) or ``-vv`` (debug) to this process: the root logger's level and a stderr handler in
    ``LOG_FORMAT``. Nothing changes without ``-v`` (warnings only, Python's default)."""
    if verbose <= 0:
        return
    logging.getLogger().setLevel(logging.INFO if verbose == 1 else logging.DEBUG)
    logging.basicConfig(format=LOG_FORMAT.format(role=role), stream=sys.stderr)


def child_flags() -> list[str]:
    """The ``-v`` flags that give a child process this process's log level (none at the default, warnings)."""
    level = logging.getLogger().level
    if level == logging.NOTSET or level > logging.INFO:
        return []
    return ["-v"] if level > logging.DEBUG else ["-vv"]
