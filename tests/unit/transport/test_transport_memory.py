"""In-memory bus details beyond the conformance suite (global FIFO, token reference counts, counters) and the
``Inbox`` every subscription is built on."""

from __future__ import annotations

import asyncio

import pytest

from transport import keyexpr as kx
from transport.base import Inbox, LivelinessEvent, QoS, Sample, SubscriptionClosed
from transport.memory import MemoryBus, MemoryTransport

NS = "swarm/run-memory"


@pytest.mark.asyncio
async def test_delivery_is_synchronous_and_fifo_across_keys_and_publishers() -> None:
    bus = MemoryBus()
    a, b, c = MemoryTransport(bus, "a"), MemoryTransport(bus, "b"), MemoryTransport(bus, "c")
    sub = await c.subscribe(kx.everything(NS))
    sent = []
    for i in range(30):
        publisher, key = (a, kx.beacon(NS, i % 3)) if i % 2 else (b, kx.telemetry_step(NS))
        await publisher.publish(key, bytes([i]), QoS.TELEMETRY)
        sent.append(Sample(key, bytes([i])))
    assert len(sub) == 30  # delivered inside publish
    assert [sub.get_nowait() for _ in range(30)] == sent
    assert (a.stats.messages_sent, b.stats.messages_sent, c.stats.messages_received) == (15, 15, 30)
    assert c.stats.bytes_received == 30
    for t in (a, b, c):
        await t.close()
    assert bus.transports == ()


@pytest.mark.asyncio
async def test_tokens_are_reference_counted_per_key() -> None:
    bus = MemoryBus()
    a, b, watcher = MemoryTransport(bus), MemoryTransport(bus), MemoryTransport(bus)
    events = await watcher.subscribe_liveliness(kx.all_alive(NS))
    key = kx.alive(NS, 1)
    first = await a.declare_token(key)
    await b.declare_token(key)
    first.undeclare()
    assert bus.alive_keys() == (key,)
    await b.close()  # the key's last token
    assert [events.get_nowait(), events.get_nowait(), events.get_nowait()] == [
        LivelinessEvent(key, True),
        LivelinessEvent(key, False),
        None,
    ]


@pytest.mark.asyncio
async def test_history_replays_alive_keys_in_sorted_order_and_only_matching_ones() -> None:
    bus = MemoryBus()
    a = MemoryTransport(bus)
    for rid in (3, 1, 2):
        await a.declare_token(kx.alive(NS, rid))
    await a.declare_token(kx.alive("other/ns", 1))
    replay = await a.subscribe_liveliness(kx.all_alive(NS), history=True)
    silent = await a.subscribe_liveliness(kx.all_alive(NS), history=False)
    assert [replay.get_nowait() for _ in range(4)] == [
        LivelinessEvent(kx.alive(NS, 1), True),
        LivelinessEvent(kx.alive(NS, 2), True),
        LivelinessEvent(kx.alive(NS, 3), True),
        None,
    ]
    assert silent.get_nowait() is None


@pytest.mark.asyncio
async def test_inbox_wakes_waiters_in_order_and_cancellation_loses_nothing() -> None:
    inbox: Inbox[int] = Inbox("k")
    first = asyncio.ensure_future(inbox.get())
    second = asyncio.ensure_future(inbox.get())
    await asyncio.sleep(0)
    inbox.deliver(1)
    first.cancel()  # woken but cancelled before running: the wake-up passes to the next waiter
    assert await asyncio.wait_for(second, 5.0) == 1
    assert first.cancelled()
    inbox.deliver(2)
    assert inbox.get_nowait() == 2
    third = asyncio.ensure_future(inbox.get())
    await asyncio.sleep(0)
    inbox.close()
    with pytest.raises(SubscriptionClosed):
        await third
    assert not inbox.deliver(3) and inbox.get_nowait() is None


@pytest.mark.asyncio
async def test_inbox_close_runs_its_callback_once_and_ends_iteration() -> None:
    closed: list[Inbox[str]] = []
    inbox: Inbox[str] = Inbox("k", on_close=closed.append)
    inbox.deliver("x")

    async def consume() -> list[str]:
        return [item async for item in inbox]

    task = asyncio.ensure_future(consume())
    await asyncio.sleep(0)
    inbox.close()
    inbox.close()
    assert await task == ["x"]
    assert closed == [inbox]
