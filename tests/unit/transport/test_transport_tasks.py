"""``task_scope``: the tasks of a block die with it; a failure is raised as itself, never swallowed."""

from __future__ import annotations

import asyncio

import pytest

from transport.tasks import task_scope


async def _forever(log: list[str], name: str) -> None:
    try:
        await asyncio.Event().wait()
    finally:
        log.append(f"{name} ended")


async def _fail(exc: BaseException, after_s: float = 0.0) -> None:
    await asyncio.sleep(after_s)
    raise exc


def test_tasks_still_running_when_the_block_ends_are_cancelled_and_awaited() -> None:
    async def go() -> tuple[list[str], list[asyncio.Task[None]], int]:
        log: list[str] = []
        async with task_scope() as scope:
            tasks = [scope.start(_forever(log, "a")), scope.start(_forever(log, "b"), name="b")]
            quick = scope.start(asyncio.sleep(0, result=7))
            assert await quick == 7  # a task that finished is just done
            await asyncio.sleep(0.01)
            log.append("body done")
        return log, tasks, quick.result()

    log, tasks, result = asyncio.run(go())
    assert log == ["body done", "a ended", "b ended"] and result == 7
    assert all(t.cancelled() for t in tasks) and tasks[1].get_name() == "b"


def test_a_failing_task_cancels_the_block_and_is_raised_as_itself() -> None:
    log: list[str] = []

    async def go() -> None:
        async with task_scope() as scope:
            scope.start(_forever(log, "pump"))
            scope.start(_fail(KeyError("boom"), 0.01))
            try:
                await asyncio.sleep(10)
            finally:
                log.append("block cancelled")

    with pytest.raises(KeyError, match="boom"):
        asyncio.run(go())
    assert sorted(log) == ["block cancelled", "pump ended"]


def test_the_blocks_own_exception_comes_out_as_itself_after_the_tasks_ended() -> None:
    log: list[str] = []

    async def go() -> None:
        async with task_scope() as scope:
            scope.start(_forever(log, "pump"))
            await asyncio.sleep(0)
            raise ValueError("from the block")

    with pytest.raises(ValueError, match="from the block"):
        asyncio.run(go())
    assert log == ["pump ended"]


def test_several_failures_are_all_raised_in_a_group() -> None:
    async def go() -> None:
        async with task_scope() as scope:
            scope.start(_fail(KeyError("one")))
            scope.start(_fail(ValueError("two")))
            await asyncio.sleep(10)

    with pytest.raises(BaseExceptionGroup) as info:
        asyncio.run(go())
    assert sorted(type(e).__name__ for e in info.value.exceptions) == ["KeyError", "ValueError"]


def test_cancelling_the_caller_cancels_the_tasks_and_propagates() -> None:
    async def go() -> list[str]:
        log: list[str] = []

        async def caller() -> None:
            async with task_scope() as scope:
                scope.start(_forever(log, "pump"))
                await asyncio.Event().wait()

        task = asyncio.create_task(caller())
        await asyncio.sleep(0.01)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return log

    assert asyncio.run(go()) == ["pump ended"]


def test_a_task_that_ends_on_its_own_with_an_error_after_the_block_is_still_raised() -> None:
    """A failure while the scope waits for cancelled tasks (one that fails in its cleanup) is not lost."""
    async def bad_cleanup() -> None:
        try:
            await asyncio.Event().wait()
        finally:
            raise RuntimeError("failed while cancelled")

    async def go() -> None:
        async with task_scope() as scope:
            scope.start(bad_cleanup())
            await asyncio.sleep(0)

    with pytest.raises(RuntimeError, match="failed while cancelled"):
        asyncio.run(go())
