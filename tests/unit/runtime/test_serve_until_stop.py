"""How a role process serves: until ``ctl/stop``, a failing worker ends it with its own exception, and on the
way out the worker is told to stop, then cancelled; no task is left behind (virtual clock)."""

from __future__ import annotations

import asyncio

import pytest

from swarm_agents.runtime.agent_node import STOP, _serve_until_stop
from swarm_agents.runtime.vclock import run_virtual
from transport import codec
from transport import messages as wire
from transport.base import Inbox, Sample


def _stop_sample() -> Sample:
    return Sample("ns/ctl/stop", codec.encode(wire.Control(kind=STOP, body={})))


class Worker:
    """A host loop stand-in: runs until ``stop()`` (or fails at ``fail_at_s``); logs what happened."""

    def __init__(self, fail_at_s: float | None = None, runs_for_s: float | None = None) -> None:
        self.log: list[str] = []
        self._stop = asyncio.Event()
        self.fail_at_s = fail_at_s
        self.runs_for_s = runs_for_s

    def stop(self) -> None:
        self.log.append("told to stop")
        self._stop.set()

    async def run(self) -> None:
        try:
            if self.fail_at_s is not None:
                await asyncio.sleep(self.fail_at_s)
                raise RuntimeError("worker failed")
            if self.runs_for_s is not None:
                await asyncio.sleep(self.runs_for_s)
                self.log.append("returned")
                return
            await self._stop.wait()
            self.log.append("stopped")
        except asyncio.CancelledError:
            self.log.append("cancelled")
            raise


def _tasks_left() -> set[asyncio.Task[object]]:
    return {t for t in asyncio.all_tasks() if t is not asyncio.current_task()}


def test_a_stop_message_ends_the_serving_and_the_worker_is_told_to_stop_first() -> None:
    async def go() -> tuple[list[str], float, set[asyncio.Task[object]]]:
        w, sub = Worker(), Inbox[Sample]("ns/ctl/stop")
        asyncio.get_running_loop().call_later(3.0, sub.deliver, _stop_sample())
        t0 = asyncio.get_running_loop().time()
        await _serve_until_stop(w.run(), sub, lambda: False, 30.0, w.stop)
        return w.log, asyncio.get_running_loop().time() - t0, _tasks_left()

    log, took, left = run_virtual(go())
    assert log == ["told to stop", "cancelled"] and took == pytest.approx(3.0, abs=0.6) and not left


def test_a_failing_worker_ends_the_serving_with_its_own_exception() -> None:
    async def go() -> tuple[list[str], set[asyncio.Task[object]]]:
        w, sub = Worker(fail_at_s=2.0), Inbox[Sample]("ns/ctl/stop")
        with pytest.raises(RuntimeError, match="worker failed"):
            await _serve_until_stop(w.run(), sub, lambda: False, 30.0, w.stop)
        return w.log, _tasks_left()

    log, left = run_virtual(go())
    assert log == ["told to stop"] and not left


def test_a_finished_worker_waits_linger_s_for_the_stop_then_goes() -> None:
    async def go() -> tuple[list[str], float]:
        w, sub = Worker(runs_for_s=1.0), Inbox[Sample]("ns/ctl/stop")
        t0 = asyncio.get_running_loop().time()
        await _serve_until_stop(w.run(), sub, lambda: False, 5.0, w.stop)
        return w.log, asyncio.get_running_loop().time() - t0

    log, took = run_virtual(go())
    assert log == ["returned", "told to stop"] and took == pytest.approx(6.0, abs=0.6)


def test_cancelling_the_serving_stops_then_cancels_the_worker() -> None:
    async def go() -> list[str]:
        w, sub = Worker(), Inbox[Sample]("ns/ctl/stop")
        serving = asyncio.create_task(_serve_until_stop(w.run(), sub, lambda: False, 30.0))
        await asyncio.sleep(1.0)
        serving.cancel()
        with pytest.raises(asyncio.CancelledError):
            await serving
        assert not _tasks_left()
        return w.log

    assert run_virtual(go()) == ["cancelled"]
