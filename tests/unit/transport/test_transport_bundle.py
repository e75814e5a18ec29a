"""Bundles (transport.bundle): what a receiver's subscriptions get is what direct publication would give them,
bursts become one publication, and hostile bundles are counted drops. The reference is the same traffic
published without the bundling layer, over the same in-memory bus."""

from __future__ import annotations

import asyncio

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport import keyexpr as kx
from transport.base import QoS, Sample
from transport.bundle import MAX_BUNDLE_BYTES, BundlingTransport
from transport.fault import FaultPlan, FaultyTransport, Partition
from transport.memory import MemoryBus, MemoryTransport

NS = "swarm/run-bundle"


def drain(sub) -> list[Sample]:  # type: ignore[no-untyped-def]
    out = []
    while (s := sub.get_nowait()) is not None:
        out.append(s)
    return out


async def settle() -> None:
    for _ in range(5):  # the flush task, then the receiver's unbundling pump
        await asyncio.sleep(0)


# ------------------------------------------------------------------------------------------------ keys


@given(st.sets(st.integers(0, 300), min_size=1, max_size=40))
def test_bundle_key_names_exactly_its_robots(ids: set[int]) -> None:
    key = kx.bundle(NS, ids)
    kx.validate_key(key)
    assert kx.matches(kx.all_bundles(NS), key)
    assert kx.bundle_ids(key, NS) == frozenset(ids)


def test_bundle_key_forms_and_rejections() -> None:
    assert kx.bundle(NS, range(12)) == f"{NS}/bundle/0-11"
    assert kx.bundle(NS, [8, 0, 1, 2, 3]) == f"{NS}/bundle/0-3.8"
    assert kx.bundle(NS, [5]) == f"{NS}/bundle/5"
    for bad in ("x", "3-1", "01", "1..2", "1-", "-1", "", "1-2-3", "0-100000000"):
        assert kx.bundle_ids(f"{NS}/bundle/{bad}", NS) is None, bad
    assert kx.bundle_ids("swarm/other/bundle/1", NS) is None
    with pytest.raises(ValueError):
        kx.bundle(NS, [])


# ------------------------------------------------------------------------------------------ delivery


@pytest.mark.asyncio
async def test_a_burst_is_one_publication_and_arrives_as_the_individual_messages() -> None:
    bus = MemoryBus()
    raw_tx = MemoryTransport(bus, "tx")
    tx = BundlingTransport(raw_tx, NS, range(4))
    rx = BundlingTransport(MemoryTransport(bus, "rx"), NS, [9], send=False)
    admm, beacons, exact = (await rx.subscribe(kx.all_admm(NS)), await rx.subscribe(kx.all_beacons(NS)),
                            await rx.subscribe(kx.admm(NS, 2)))
    sent = []
    for i in range(40):
        key = (kx.admm if i % 3 else kx.beacon)(NS, i % 4)
        await tx.publish(key, bytes([i]), QoS.PROTOCOL)
        sent.append(Sample(key, bytes([i])))
    assert drain(admm) == [] and raw_tx.stats.messages_sent == 0  # nothing goes out before the loop turns
    await settle()
    assert raw_tx.stats.messages_sent == 1 and tx.bundle_stats.bundles_sent == 1
    assert tx.bundle_stats.messages_bundled == 40 and rx.bundle_stats.messages_unbundled == 40
    assert drain(admm) == [s for s in sent if "/admm" in s.key]
    assert drain(beacons) == [s for s in sent if "/beacon" in s.key]
    assert drain(exact) == [s for s in sent if s.key == kx.admm(NS, 2)]
    assert rx.drops.total == 0
    await tx.close()
    await rx.close()


@pytest.mark.asyncio
async def test_commands_telemetry_and_other_robots_keys_go_straight_through() -> None:
    bus = MemoryBus()
    raw_tx = MemoryTransport(bus, "tx")
    tx = BundlingTransport(raw_tx, NS, [0, 1])
    plain = MemoryTransport(bus, "plain")  # no bundling layer: sees only what is published directly
    sub = await plain.subscribe(kx.everything(NS))
    direct = [(kx.cmd(NS, 0), QoS.PROTOCOL), (kx.admm(NS, 0), QoS.TELEMETRY), (kx.telemetry_agent(NS, 1),
              QoS.TELEMETRY), (kx.admm(NS, 5), QoS.PROTOCOL), (kx.ctl(NS, "stop"), QoS.CONTROL)]
    for key, qos in direct:
        await tx.publish(key, b"d", qos)
    assert [s.key for s in drain(sub)] == [k for k, _ in direct]  # at once, in order
    await tx.publish(kx.tree(NS, 1), b"t")
    await settle()
    got = drain(sub)
    assert [s.key for s in got] == [kx.bundle(NS, [0, 1])]  # a raw session sees the bundle itself
    assert msgpack.unpackb(got[0].payload) == [[kx.tree(NS, 1), b"t"]]
    await tx.close()
    await plain.close()


@pytest.mark.asyncio
async def test_close_sends_what_is_pending() -> None:
    bus = MemoryBus()
    tx = BundlingTransport(MemoryTransport(bus, "tx"), NS, [0, 1])
    rx = BundlingTransport(MemoryTransport(bus, "rx"), NS, [2], send=False)
    sub = await rx.subscribe(kx.all_admm(NS))
    await tx.publish(kx.admm(NS, 1), b"last words")
    await tx.close()
    await settle()
    assert drain(sub) == [Sample(kx.admm(NS, 1), b"last words")]
    await rx.close()


@pytest.mark.asyncio
async def test_a_closed_subscription_gets_nothing_more_and_its_sibling_does() -> None:
    bus = MemoryBus()
    tx = BundlingTransport(MemoryTransport(bus, "tx"), NS, [0, 1])
    rx = BundlingTransport(MemoryTransport(bus, "rx"), NS, [2], send=False)
    gone, kept = await rx.subscribe(kx.all_admm(NS)), await rx.subscribe(kx.all_admm(NS))
    await tx.publish(kx.admm(NS, 0), b"1")
    await settle()
    gone.close()
    await tx.publish(kx.admm(NS, 0), b"2")
    await settle()
    assert [s.payload for s in drain(kept)] == [b"1", b"2"]
    assert gone.get_nowait() is None
    await tx.close()
    await rx.close()


_key = st.sampled_from([kx.admm, kx.tree, kx.beacon, kx.cmd])


@settings(max_examples=40)
@given(st.lists(st.tuples(_key, st.integers(0, 5), st.binary(max_size=64), st.booleans()), max_size=60))
def test_any_publication_sequence_reaches_subscribers_as_direct_publication_would(
        plan: list[tuple[object, int, bytes, bool]]) -> None:
    """Reference: the same publications on a bus without bundling. Per key, order and content must agree
    (order across keys is not part of the transport contract), and bundled keys arrive only once."""

    async def deliveries(bundled: bool) -> dict[str, list[bytes]]:
        bus = MemoryBus()
        raw = MemoryTransport(bus, "tx")
        tx = BundlingTransport(raw, NS, [0, 1, 2], send=bundled) if bundled else raw
        rx_raw = MemoryTransport(bus, "rx")
        rx = BundlingTransport(rx_raw, NS, [9], send=False)
        subs = [await rx.subscribe(kx.all_agents(NS)), await rx.subscribe(kx.all_admm(NS))]
        for make, rid, payload, yield_after in plan:
            await tx.publish(make(NS, rid), payload)  # type: ignore[operator]
            if yield_after:
                await settle()
        await settle()
        out: dict[str, list[bytes]] = {}
        for i, sub in enumerate(subs):
            for s in drain(sub):
                out.setdefault(f"{i}:{s.key}", []).append(s.payload)
        await tx.close()
        await rx.close()
        return out

    assert asyncio.run(deliveries(True)) == asyncio.run(deliveries(False))


@pytest.mark.asyncio
async def test_faults_above_the_bundles_act_on_each_message() -> None:
    """A partition in the fault layer over a bundling receiver cuts exactly the senders on the other side,
    even though they share one bundle with senders on this side."""
    bus = MemoryBus()
    tx = BundlingTransport(MemoryTransport(bus, "tx"), NS, [0, 1, 2, 3])
    plan = FaultPlan(partitions=(Partition((frozenset({0, 1, 5}), frozenset({2, 3}))),))
    rx = FaultyTransport(BundlingTransport(MemoryTransport(bus, "rx"), NS, [5], send=False), plan, seed=1,
                         receiver_rid=5, applies_to=kx.is_agent_to_agent, step_of=lambda _: 0)
    sub = await rx.subscribe(kx.all_admm(NS))
    for rid in range(4):
        await tx.publish(kx.admm(NS, rid), bytes([rid]))
    await settle()
    assert [s.key for s in drain(sub)] == [kx.admm(NS, 0), kx.admm(NS, 1)]
    assert rx.stats.dropped_by_fault == 2
    await tx.close()
    await rx.close()


# ------------------------------------------------------------------------------------------ hostile input


@pytest.mark.asyncio
async def test_hostile_bundles_are_counted_drops_and_the_good_entries_still_arrive() -> None:
    bus = MemoryBus()
    evil = MemoryTransport(bus, "evil")
    rx = BundlingTransport(MemoryTransport(bus, "rx"), NS, [9], send=False)
    sub = await rx.subscribe(kx.all_agents(NS))
    key01 = kx.bundle(NS, [0, 1])
    good = [kx.admm(NS, 1), b"ok"]
    cases = [
        (key01, b"\xc1 not msgpack", "bad_bundle"),
        (key01, msgpack.packb({"a": 1}), "bad_bundle"),
        (key01, msgpack.packb([good, [kx.admm(NS, 7), b"robot 7 is not in 0-1"]]), "foreign_key"),
        (key01, msgpack.packb([good, [kx.cmd(NS, 0), b"commands are never bundled"]]), "foreign_key"),
        (key01, msgpack.packb([good, ["swarm/other/agent/1/admm", b"another run"]]), "foreign_key"),
        (key01, msgpack.packb([good, [f"{NS}/x/agent/1/admm", b"a longer namespace"]]), "foreign_key"),
        (key01, msgpack.packb([good, ["k", "not bytes"], [1, b"x"], [kx.admm(NS, 0)], 5]), "bad_bundle"),
        (f"{NS}/bundle/1-0", msgpack.packb([good]), "bad_key"),
        (key01, b"\x00" * (MAX_BUNDLE_BYTES + 1), "bundle_too_large"),
    ]
    for key, payload, _ in cases:
        await evil.publish(key, payload)
    await settle()
    got = [s for s in drain(sub) if "/bundle/" not in s.key]  # <ns>/agent/** does not match bundle keys anyway
    # the good entry of every bundle that was a valid array arrived, nothing else did
    assert got == [Sample(kx.admm(NS, 1), b"ok")] * 5
    by_reason = dict(rx.drops.by_reason)
    assert by_reason == {"bad_bundle": 2 + 4, "foreign_key": 4, "bad_key": 1, "bundle_too_large": 1}
    await evil.close()
    await rx.close()
