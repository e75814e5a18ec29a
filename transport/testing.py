"""The transport conformance suite: reusable async checks any ``Transport`` implementation must pass.

Each check takes a factory ``make_pair() -> (a, b)`` returning two fresh, connected transports (awaitable, so
that opening real sessions fits), uses its own fresh namespace, and closes both transports at the end. A
failed expectation raises ``AssertionError``; nothing sleeps to synchronise: every wait is bounded and ends
as soon as its condition holds (``wait_until``).

Discovery is asynchronous on a real network: a subscription declared on ``b`` reaches ``a`` some time later.
``await_route`` therefore publishes probe payloads until the subscription sees one; ``receive`` skips probes
(they precede the data on the same key, by per-key FIFO).

Use from pytest::

    @pytest.mark.asyncio
    @pytest.mark.parametrize("check", CHECKS.values(), ids=CHECKS.keys())
    async def test_conformance(check): await check(make_pair)

``CHECKS`` is the transport contract of ``transport.base``; ``FAULT_CHECKS`` pin what ``FaultyTransport``
does over a given pair. Kept out: anything specific to one implementation.

Why one module past 400 lines: the conformance suite is one list of checks that every ``Transport`` must pass; it is
test code shipped with the package.
"""

from __future__ import annotations

import asyncio
import math
import random
from collections.abc import Awaitable, Callable
from typing import Final, TypeVar

import numpy as np

from transport import codec
from transport import keyexpr as kx
from transport.base import (
    Inbox,
    LivelinessEvent,
    QoS,
    Sample,
    Subscription,
    SubscriptionClosed,
    Transport,
    TransportClosed,
)
from transport.fault import FaultPlan, FaultyTransport, Partition
from transport.messages import Pose

__all__ = [
    "CHECKS",
    "FAULT_CHECKS",
    "PROBE",
    "TIMEOUT_S",
    "Check",
    "PairFactory",
    "await_route",
    "check_close_is_idempotent",
    "check_delivery_across",
    "check_fault_delay",
    "check_fault_drop_fraction",
    "check_fault_duplicate",
    "check_fault_partition",
    "check_fault_reorder",
    "check_fifo_per_publisher",
    "check_invalid_keys_rejected",
    "check_large_payload",
    "check_liveliness_appear_disappear",
    "check_liveliness_history",
    "check_own_delivery",
    "check_unsubscribe_stops_delivery",
    "check_wildcards",
    "receive",
    "run_all",
    "wait_until",
]

PairFactory = Callable[[], Awaitable[tuple[Transport, Transport]]]
Check = Callable[[PairFactory], Awaitable[None]]

TIMEOUT_S: Final = 10.0
"""Bound of every wait in the suite (generous: it only matters when a check fails)."""
PROBE: Final = b"\x00transport-conformance-probe"
"""Payload ``await_route`` publishes; never used as data."""

T = TypeVar("T")


# ---------------------------------------------------------------------------------------------- helpers


async def wait_until(condition: Callable[[], bool], timeout_s: float = TIMEOUT_S, what: str = "condition") -> None:
    """Return as soon as ``condition()`` holds; ``AssertionError`` after ``timeout_s``."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not condition():
        if loop.time() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.002)


async def _get(inbox: Inbox[T], timeout_s: float = TIMEOUT_S) -> T:
    try:
        return await asyncio.wait_for(inbox.get(), timeout_s)
    except TimeoutError:
        raise AssertionError(f"nothing arrived on {inbox.keyexpr!r} within {timeout_s} s") from None


async def receive(sub: Subscription, timeout_s: float = TIMEOUT_S) -> Sample:
    """The next non-probe sample of ``sub``."""
    while True:
        sample = await _get(sub, timeout_s)
        if sample.payload != PROBE:
            return sample


async def await_route(publisher: Transport, key: str, *subs: Subscription, timeout_s: float = TIMEOUT_S) -> None:
    """Publish ``PROBE`` on ``key`` until every subscription in ``subs`` has received one.

    Call it before publishing data: it consumes what the subscriptions hold until their first probe. Later
    probes are skipped by ``receive``.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    pending = list(subs)
    while pending:
        if loop.time() > deadline:
            raise AssertionError(f"no route from publisher to {[s.keyexpr for s in pending]} within {timeout_s} s")
        await publisher.publish(key, PROBE, QoS.PROTOCOL)
        retry_at = loop.time() + 0.05
        while pending and loop.time() < retry_at:
            for sub in list(pending):
                sample = sub.get_nowait()
                if sample is not None and sample.payload == PROBE:
                    pending.remove(sub)
            if pending:
                await asyncio.sleep(0.002)


async def _drain(sub: Subscription, count: int, timeout_s: float = TIMEOUT_S) -> list[Sample]:
    return [await receive(sub, timeout_s) for _ in range(count)]


async def _close(a: Transport, b: Transport) -> None:
    await asyncio.gather(a.close(), b.close())


# ---------------------------------------------------------------------------------------------- the contract


async def check_delivery_across(make_pair: PairFactory) -> None:
    """A publication on ``a`` reaches a matching subscription on ``b`` with key and payload intact."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        key = kx.cmd(ns, 4)
        sub = await b.subscribe(key)
        await await_route(a, key, sub)
        await a.publish(key, b"hello", QoS.PROTOCOL)
        await a.publish(key, b"", QoS.CONTROL)
        await a.publish(key, b"telemetry", QoS.TELEMETRY)
        got = await _drain(sub, 3)
        # Different QoS classes are different priorities (queues): no order between them, only within one.
        assert sorted(s.payload for s in got) == [b"", b"hello", b"telemetry"], got
        assert all(s.key == key for s in got)
        assert b.stats.messages_received >= 3 and a.stats.messages_sent >= 3
        assert b.stats.bytes_received >= len(b"hellotelemetry")
    finally:
        await _close(a, b)


async def check_wildcards(make_pair: PairFactory) -> None:
    """``*`` matches exactly one chunk, ``**`` zero or more; non-matching keys are not delivered."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        one = await b.subscribe(kx.all_beacons(ns))  # <ns>/agent/*/beacon
        many = await b.subscribe(kx.everything(ns))  # <ns>/**
        exact = await b.subscribe(kx.beacon(ns, 1))
        await await_route(a, kx.beacon(ns, 1), one, many, exact)
        keys = [kx.beacon(ns, 1), kx.tree(ns, 1), kx.beacon(ns, 2), kx.telemetry_step(ns), kx.obs(ns, 1)]
        other_ns = kx.fresh_namespace()
        await a.publish(kx.beacon(other_ns, 1), b"elsewhere")
        for key in keys:
            await a.publish(key, key.encode())
        # A second round on the beacon key: by per-key FIFO it arrives after the first one, so a wrong extra
        # delivery of the first round would show up before it. Order between keys is not part of the contract.
        await a.publish(kx.beacon(ns, 1), b"end")
        got_many = sorted(s.key for s in await _drain(many, len(keys) + 1))
        got_one = sorted(s.key for s in await _drain(one, 3))
        got_exact = [s.key for s in await _drain(exact, 2)]
        assert got_many == sorted([*keys, kx.beacon(ns, 1)]), got_many
        assert got_one == sorted([kx.beacon(ns, 1), kx.beacon(ns, 2), kx.beacon(ns, 1)]), got_one
        assert got_exact == [kx.beacon(ns, 1), kx.beacon(ns, 1)], got_exact
        assert one.get_nowait() is None and exact.get_nowait() is None and many.get_nowait() is None
    finally:
        await _close(a, b)


async def check_fifo_per_publisher(make_pair: PairFactory, count: int = 1000) -> None:
    """``count`` PROTOCOL messages on each of two keys arrive complete and in publish order per key."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        keys = (kx.admm(ns, 1), kx.admm(ns, 2))
        sub = await b.subscribe(kx.all_admm(ns))
        for key in keys:
            await await_route(a, key, sub)
        for i in range(count):
            for key in keys:
                await a.publish(key, i.to_bytes(4, "big"), QoS.PROTOCOL)
        got: dict[str, list[int]] = {key: [] for key in keys}
        for sample in await _drain(sub, 2 * count):
            got[sample.key].append(int.from_bytes(sample.payload, "big"))
        for key in keys:
            assert got[key] == list(range(count)), f"{key}: out of order or lost"
    finally:
        await _close(a, b)


async def check_own_delivery(make_pair: PairFactory) -> None:
    """A transport's own subscription receives its own publications (Zenoh 1.x session semantics)."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        key = kx.beacon(ns, 0)
        own = await a.subscribe(key)
        remote = await b.subscribe(key)
        await await_route(a, key, own, remote)
        await a.publish(key, b"mine")
        assert (await receive(own)).payload == b"mine"
        assert (await receive(remote)).payload == b"mine"
    finally:
        await _close(a, b)


async def check_unsubscribe_stops_delivery(make_pair: PairFactory, count: int = 50) -> None:
    """After ``close()`` a subscription receives nothing; a sibling on the same key keeps receiving."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        key = kx.tree(ns, 3)
        closed, kept = await b.subscribe(key), await b.subscribe(key)
        await await_route(a, key, closed, kept)
        closed.close()
        closed.close()  # idempotent
        for i in range(count):
            await a.publish(key, bytes([i]))
        assert [s.payload for s in await _drain(kept, count)] == [bytes([i]) for i in range(count)]
        assert closed.closed and closed.get_nowait() is None
        try:
            await closed.get()
        except SubscriptionClosed:
            pass
        else:
            raise AssertionError("get() on a closed subscription must raise SubscriptionClosed")
        assert [s async for s in closed] == []
    finally:
        await _close(a, b)


async def _collect(sub: Inbox[LivelinessEvent], expected: set[LivelinessEvent]) -> None:
    """Read events until every one of ``expected`` was seen; any other event fails (repeats are tolerated)."""
    missing = set(expected)
    while missing:
        event = await _get(sub)
        assert event in expected, f"unexpected {event}, expected {expected}"
        missing.discard(event)


async def check_liveliness_appear_disappear(make_pair: PairFactory) -> None:
    """A token appears on remote and own liveliness subscriptions and disappears on undeclare."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        key = kx.alive(ns, 5)
        remote = await b.subscribe_liveliness(kx.all_alive(ns), history=True)
        own = await a.subscribe_liveliness(kx.all_alive(ns), history=True)
        token = await a.declare_token(key)
        assert token.key == key
        await _collect(remote, {LivelinessEvent(key, True)})
        await _collect(own, {LivelinessEvent(key, True)})
        token.undeclare()
        token.undeclare()  # idempotent
        await _collect(remote, {LivelinessEvent(key, False)})
        await _collect(own, {LivelinessEvent(key, False)})
    finally:
        await _close(a, b)


async def check_liveliness_history(make_pair: PairFactory) -> None:
    """A late subscriber with ``history=True`` is told about existing tokens; closing the owning transport
    makes them disappear."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        keys = (kx.alive(ns, 1), kx.alive(ns, 2))
        early = await b.subscribe_liveliness(kx.all_alive(ns), history=True)
        for key in keys:
            await a.declare_token(key)
        await _collect(early, {LivelinessEvent(key, True) for key in keys})  # b knows both tokens now
        late = await b.subscribe_liveliness(kx.all_alive(ns), history=True)
        await _collect(late, {LivelinessEvent(key, True) for key in keys})
        early.close()
        await a.close()
        await _collect(late, {LivelinessEvent(key, False) for key in keys})
    finally:
        await _close(a, b)


async def check_close_is_idempotent(make_pair: PairFactory) -> None:
    """``close`` twice is fine; a closed transport refuses work; its subscriptions end."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        sub = await a.subscribe(kx.everything(ns))
        lsub = await a.subscribe_liveliness(kx.all_alive(ns))
        waiter = asyncio.ensure_future(sub.get())  # bare: the get() pending across close is what is checked
        await asyncio.sleep(0)
        await a.close()
        await a.close()
        assert a.closed
        try:
            await asyncio.wait_for(waiter, TIMEOUT_S)
        except SubscriptionClosed:
            pass
        else:
            raise AssertionError("a get() pending at close must raise SubscriptionClosed")
        assert sub.closed and lsub.closed
        assert [s async for s in sub] == []
        for attempt in (
            a.publish(kx.beacon(ns, 1), b"x"),
            a.subscribe(kx.everything(ns)),
            a.declare_token(kx.alive(ns, 1)),
            a.subscribe_liveliness(kx.all_alive(ns)),
        ):
            try:
                await attempt
            except TransportClosed:
                pass
            else:
                raise AssertionError("a closed transport must raise TransportClosed")
    finally:
        await _close(a, b)


async def check_large_payload(make_pair: PairFactory, size: int = 200_000, seed: int = 7) -> None:
    """A ``size``-byte payload arrives intact."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        key = kx.telemetry_step(ns)
        sub = await b.subscribe(key)
        await await_route(a, key, sub)
        payload = random.Random(seed).randbytes(size)
        await a.publish(key, payload, QoS.PROTOCOL)
        assert (await receive(sub)).payload == payload
    finally:
        await _close(a, b)


async def check_invalid_keys_rejected(make_pair: PairFactory) -> None:
    """Publishing needs a concrete key and tokens too; malformed key expressions raise ``ValueError``."""
    a, b = await make_pair()
    try:
        ns = kx.fresh_namespace()
        for bad in (lambda: a.publish(kx.all_cmds(ns), b"x"), lambda: a.declare_token(kx.all_alive(ns))):
            try:
                await bad()
            except ValueError:
                pass
            else:
                raise AssertionError("a wildcard key must be refused for publish and tokens")
        for keyexpr in (f"{ns}//x", f"{ns}/", f"{ns}/a b", f"{ns}/$*", ""):
            try:
                await b.subscribe(keyexpr)
            except ValueError:
                pass
            else:
                raise AssertionError(f"subscribe({keyexpr!r}) must raise ValueError")
    finally:
        await _close(a, b)


CHECKS: Final[dict[str, Check]] = {
    "delivery_across": check_delivery_across,
    "wildcards": check_wildcards,
    "fifo_per_publisher": check_fifo_per_publisher,
    "own_delivery": check_own_delivery,
    "unsubscribe_stops_delivery": check_unsubscribe_stops_delivery,
    "liveliness_appear_disappear": check_liveliness_appear_disappear,
    "liveliness_history": check_liveliness_history,
    "close_is_idempotent": check_close_is_idempotent,
    "large_payload": check_large_payload,
    "invalid_keys_rejected": check_invalid_keys_rejected,
}
"""The transport contract, by name."""


# ---------------------------------------------------------------------------------------------- faults


def _probe(rid: int, step: int) -> Pose:
    """A small valid message naming a sender and a step (what the fault checks look at)."""
    return Pose(rid, step, np.zeros(2), np.eye(2))


def _within_binomial(hits: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    return abs(hits - n * p) <= sigmas * math.sqrt(n * p * (1.0 - p))


async def _faulty_run(
    make_pair: PairFactory, plan: FaultPlan, seed: int, ns: str, payloads: list[tuple[str, bytes]], receiver: int = 0
) -> tuple[FaultyTransport, list[tuple[float, Sample]], dict[bytes, float]]:
    """Publish ``payloads`` on ``a`` and receive them through ``FaultyTransport(b)`` until every sample was
    delivered or dropped. Returns the wrapper, (arrival time, sample) pairs and publish times by payload."""
    a, b = await make_pair()
    probe_key = kx.tree(ns, 999)  # not faulted: probes establish the route, they are not under test
    faulty = FaultyTransport(b, plan, seed, receiver_rid=receiver, applies_to=lambda key: key != probe_key)
    loop = asyncio.get_running_loop()
    try:
        sub = await faulty.subscribe(kx.all_agents(ns))
        await await_route(a, probe_key, sub)
        sent: dict[bytes, float] = {}
        for key, payload in payloads:
            sent[payload] = loop.time()
            await a.publish(key, payload, QoS.PROTOCOL)
        arrivals: list[tuple[float, Sample]] = []

        def settled() -> bool:
            while (sample := sub.get_nowait()) is not None:
                if sample.payload != PROBE:
                    arrivals.append((loop.time(), sample))
            stats = faulty.stats
            return len(arrivals) + stats.dropped_by_fault >= len(payloads) + stats.duplicated_by_fault

        await wait_until(settled, what="every faulted sample to be delivered or dropped")
        return faulty, arrivals, sent
    finally:
        await asyncio.gather(a.close(), faulty.close())


def _numbered(ns: str, count: int, sender: int = 1) -> list[tuple[str, bytes]]:
    return [(kx.beacon(ns, sender), codec.encode(_probe(sender, i))) for i in range(count)]


async def check_fault_drop_fraction(
    make_pair: PairFactory, drop: float = 0.3, seed: int = 11, count: int = 2000
) -> None:
    """With ``drop=p`` the dropped count is within 4 binomial standard deviations of ``p * count``."""
    ns = kx.fresh_namespace()
    faulty, arrivals, _ = await _faulty_run(make_pair, FaultPlan(drop=drop), seed, ns, _numbered(ns, count))
    dropped = faulty.stats.dropped_by_fault
    assert dropped + len(arrivals) == count, (dropped, len(arrivals))
    assert _within_binomial(dropped, count, drop), f"dropped {dropped} of {count} at p={drop}"
    steps = [codec.decode(s.payload, Pose).step for _, s in arrivals]
    assert steps == sorted(steps), "drops alone must not reorder"


async def check_fault_duplicate(make_pair: PairFactory, seed: int = 12, count: int = 400) -> None:
    """``duplicate=1`` delivers every sample twice; ``duplicate=0.5`` about half of them."""
    ns = kx.fresh_namespace()
    faulty, arrivals, _ = await _faulty_run(make_pair, FaultPlan(duplicate=1.0), seed, ns, _numbered(ns, count))
    assert len(arrivals) == 2 * count and faulty.stats.duplicated_by_fault == count
    faulty, arrivals, _ = await _faulty_run(make_pair, FaultPlan(duplicate=0.5), seed, ns, _numbered(ns, count))
    assert _within_binomial(len(arrivals) - count, count, 0.5), len(arrivals)
    assert faulty.stats.duplicated_by_fault == len(arrivals) - count


async def check_fault_delay(make_pair: PairFactory, delay_ms: float = 30.0, seed: int = 13, count: int = 20) -> None:
    """A fixed delay holds each sample at least ``delay_ms`` and keeps publish order."""
    ns = kx.fresh_namespace()
    payloads = _numbered(ns, count)
    faulty, arrivals, sent = await _faulty_run(make_pair, FaultPlan(delay_ms=delay_ms), seed, ns, payloads)
    assert [s.payload for _, s in arrivals] == [p for _, p in payloads]
    for arrived, sample in arrivals:
        assert arrived - sent[sample.payload] >= delay_ms / 1000.0 - 1e-3
    assert faulty.stats.delayed_by_fault == count


async def check_fault_reorder(make_pair: PairFactory, seed: int = 14, count: int = 200) -> None:
    """``reorder`` holds some samples back so later ones overtake them; nothing is lost."""
    ns = kx.fresh_namespace()
    payloads = _numbered(ns, count)
    _, arrivals, _ = await _faulty_run(make_pair, FaultPlan(reorder=0.3, reorder_ms=50.0), seed, ns, payloads)
    got = [s.payload for _, s in arrivals]
    assert sorted(got) == sorted(p for _, p in payloads)
    assert got != [p for _, p in payloads], "reorder=0.3 over 200 samples should reorder"


async def check_fault_partition(make_pair: PairFactory, seed: int = 15, steps: int = 30) -> None:
    """Partition ``0,1|2,3@10-20`` seen by robot 2: exactly the samples of robots 0 and 1 in steps 10..19 are
    dropped; robot 3 (same side) and robot 4 (in no group) always get through."""
    ns = kx.fresh_namespace()
    payloads = [(kx.beacon(ns, s), codec.encode(_probe(s, k))) for k in range(steps) for s in range(5)]
    plan = FaultPlan(partitions=(Partition.parse("0,1|2,3@10-20"),))
    faulty, arrivals, _ = await _faulty_run(make_pair, plan, seed, ns, payloads, receiver=2)
    got = sorted((m.rid, m.step) for m in (codec.decode(s.payload, Pose) for _, s in arrivals))
    expected = sorted((s, k) for k in range(steps) for s in range(5) if not (s in (0, 1) and 10 <= k < 20))
    assert got == expected
    assert faulty.stats.dropped_by_fault == 2 * 10


FAULT_CHECKS: Final[dict[str, Check]] = {
    "fault_drop_fraction": check_fault_drop_fraction,
    "fault_duplicate": check_fault_duplicate,
    "fault_delay": check_fault_delay,
    "fault_reorder": check_fault_reorder,
    "fault_partition": check_fault_partition,
}
"""What ``FaultyTransport`` does over a pair of transports, by name."""


async def run_all(make_pair: PairFactory, include_faults: bool = True) -> None:
    """Run every check in turn (for a quick self-test outside pytest)."""
    for check in CHECKS.values():
        await check(make_pair)
    if include_faults:
        for check in FAULT_CHECKS.values():
            await check(make_pair)
