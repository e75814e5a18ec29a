"""Structured concurrency for the runtime: ``task_scope``, an ``asyncio.TaskGroup`` for tasks that serve a block.

``async with task_scope() as scope:`` runs ``scope.start(coro)`` tasks (pumps, watchers, a worker the block
waits for) that live and die with the block:

- when the block ends (it returns, raises or is cancelled), the tasks still running are cancelled, and the
  ``async with`` waits until every one has finished: no task outlives its block;
- a task that raises cancels the block and the other tasks (``TaskGroup``'s rule), and its exception comes out
  of the ``async with`` as itself when it is the only failure (callers catch the types they always caught, not
  an ``ExceptionGroup``), as a ``BaseExceptionGroup`` of every failure otherwise. Nothing is swallowed: the
  block's own exception counts as a failure too.

A task that must outlive the block it was started in (its lifetime is an object's, from its ``start`` to its
``close``) is not for a scope; such tasks are created bare where they are, with a comment saying why.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Coroutine
from typing import Any, TypeVar

__all__ = ["TaskScope", "task_scope"]

T = TypeVar("T")


class TaskScope:
    """The tasks of one ``task_scope`` block (see the module docstring)."""

    def __init__(self, group: asyncio.TaskGroup) -> None:
        self._group = group
        self._tasks: list[asyncio.Task[Any]] = []

    def start(self, coro: Coroutine[Any, Any, T], name: str | None = None) -> asyncio.Task[T]:
        """Run ``coro`` as a task of this scope: cancelled when the block ends, if it is still running."""
        task = self._group.create_task(coro, name=name)
        self._tasks.append(task)
        return task

    def cancel_all(self) -> None:
        """Cancel every task still running (the block's end does this)."""
        for task in self._tasks:
            task.cancel()


@contextlib.asynccontextmanager
async def task_scope() -> AsyncIterator[TaskScope]:
    """A :class:`TaskScope` for the ``async with`` block (see the module docstring)."""
    failure: BaseException | None = None
    try:
        async with asyncio.TaskGroup() as group:
            scope = TaskScope(group)
            try:
                yield scope
            finally:
                scope.cancel_all()
    except BaseExceptionGroup as failures:
        if len(failures.exceptions) != 1:
            raise
        failure = failures.exceptions[0]
    if failure is not None:
        try:
            raise failure
        finally:
            failure = None  # no reference cycle through this frame
