"""Fault plans and the seeded decider (pure), and ``FaultyTransport`` details not covered by the shared
fault checks: run-time plan changes, ``applies_to``, liveliness pass-through."""

from __future__ import annotations

import dataclasses
import json
import math
import random

import numpy as np
import pytest

from transport import codec
from transport import keyexpr as kx
from transport.base import QoS
from transport.fault import Decision, FaultDecider, FaultPlan, FaultyTransport, Partition
from transport.memory import MemoryBus, MemoryTransport
from transport.messages import Control, Pose
from transport.testing import await_route, receive, wait_until

NS = "swarm/run-fault"


# ---------------------------------------------------------------------------------------------- plans


@pytest.mark.parametrize(
    "kwargs",
    [
        {"drop": 1.0},
        {"drop": -0.1},
        {"drop": float("nan")},
        {"duplicate": 1.5},
        {"reorder": -1.0},
        {"delay_ms": -1.0},
        {"jitter_ms": float("inf")},
        {"reorder_ms": -5.0},
        {"drop": True},
        {"partitions": ("0|1",)},
    ],
)
def test_invalid_plans_are_rejected(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        FaultPlan(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("spec", "groups", "start", "end"),
    [
        ("0,1|2,3@10-40", ({0, 1}, {2, 3}), 10, 40),
        (" 0 , 1 | 2 @ 5 - ", ({0, 1}, {2}), 5, None),
        ("4|5|6", ({4}, {5}, {6}), 0, None),
    ],
)
def test_parse_partition(spec: str, groups: tuple[set[int], ...], start: int, end: int | None) -> None:
    partition = FaultPlan.parse_partition(spec)
    assert partition.groups == tuple(frozenset(g) for g in groups)
    assert (partition.start_step, partition.end_step) == (start, end)
    assert Partition.parse(partition.spec()) == partition


@pytest.mark.parametrize("spec", ["", "0,1", "0,1|", "0,1|1,2", "a|b", "0|1@5-5", "0|1@9-3", "0|1@x-3", "0|-1"])
def test_bad_partition_specs_are_rejected(spec: str) -> None:
    with pytest.raises(ValueError):
        Partition.parse(spec)


FULL_PLAN = FaultPlan(drop=0.125, delay_ms=20.5, jitter_ms=0.1, duplicate=0.3, reorder=0.05, reorder_ms=7.25,
                      partitions=(Partition.parse("0,1|2,3@10-40"), Partition.parse("4|5|6@3-"),
                                  Partition.parse("7|8")))


@pytest.mark.parametrize("plan", [FULL_PLAN, FaultPlan(), FaultPlan(drop=0.1 + 0.2)], ids=["full", "noop", "float"])
def test_plan_round_trips_through_json_with_every_field(plan: FaultPlan) -> None:
    text = plan.to_json()
    assert "\n" not in text and json.loads(text) == plan.to_dict()
    back = FaultPlan.from_json(text)
    assert back == plan and back.to_json() == text
    assert [getattr(back, f.name) for f in dataclasses.fields(FaultPlan)] == \
        [getattr(plan, f.name) for f in dataclasses.fields(FaultPlan)]
    assert set(json.loads(text)) == {f.name for f in dataclasses.fields(FaultPlan)}


def test_full_plan_sets_every_field_off_its_default() -> None:
    default = FaultPlan()
    assert all(getattr(FULL_PLAN, f.name) != getattr(default, f.name) for f in dataclasses.fields(FaultPlan))
    assert [p.end_step for p in FULL_PLAN.partitions] == [40, None, None]


@pytest.mark.parametrize(("text", "match"), [
    ("", "not JSON"), ("{drop: 0.1}", "not JSON"), ("[0.1]", "expected a JSON object"), ("null", "JSON object"),
    ('{"drop": 0.1}', "missing entries"),
    (FaultPlan().to_json().replace('"drop": 0.0', '"loss": 0.0, "drop": 0.0'), "unknown"),
    (FaultPlan().to_json().replace('"drop": 0.0', '"drop": 1.0'), "drop"),
    (FaultPlan().to_json().replace('"drop": 0.0', '"drop": "0.1"'), "must be a number"),
    (FaultPlan().to_json().replace('"drop": 0.0', '"drop": NaN'), "drop"),
    (FaultPlan().to_json().replace('"partitions": []', '"partitions": "0|1"'), "list of partition specs"),
    (FaultPlan().to_json().replace('"partitions": []', '"partitions": ["0|0"]'), "partition"),
])
def test_bad_json_plans_are_one_line_value_errors(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match) as info:
        FaultPlan.from_json(text)
    assert str(info.value).startswith("fault plan: ") and "\n" not in str(info.value)


def _msg(rid: int, step: int) -> Pose:
    """A small valid message naming a sender and a step."""
    return Pose(rid, step, np.zeros(2), np.eye(2))

def test_plan_travels_as_a_control_body() -> None:
    plan = FaultPlan(
        drop=0.25, delay_ms=5, jitter_ms=2, duplicate=0.1, reorder=0.05, partitions=(Partition.parse("0|1@3-9"),)
    )
    body = codec.decode(codec.encode(Control("faults", plan.to_body())), Control).body
    assert FaultPlan.from_body(body) == plan
    assert FaultPlan.from_body({}) == FaultPlan() and FaultPlan().is_noop and not plan.is_noop
    assert FaultPlan.from_body({"partitions": "0|1"}).partitions == (Partition.parse("0|1"),)
    for bad in ({"drop": "x"}, {"loss": 0.1}, {"partitions": (1,)}, {"drop": True}):
        with pytest.raises(ValueError):
            FaultPlan.from_body(bad)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------- decider


def _stream(decider: FaultDecider, n: int, key: str = "k") -> list[Decision]:
    return [decider.decide(key, 1, 2, step) for step in range(n)]


@pytest.mark.parametrize("seed", [0, 1, 2**64 + 3])
def test_decider_is_deterministic_for_a_seed(seed: int) -> None:
    plan = FaultPlan(drop=0.3, delay_ms=2, jitter_ms=3, duplicate=0.2, reorder=0.1)
    assert _stream(FaultDecider(plan, seed), 500) == _stream(FaultDecider(plan, seed), 500)
    assert _stream(FaultDecider(plan, seed), 500) != _stream(FaultDecider(plan, seed + 1), 500)


def test_decisions_do_not_depend_on_other_keys_traffic() -> None:
    plan = FaultPlan(drop=0.5, jitter_ms=10)
    alone = FaultDecider(plan, 9)
    mixed = FaultDecider(plan, 9)
    rng = random.Random(4)
    reference = [alone.decide("a", 1, 2, 7) for _ in range(200)]
    interleaved: list[Decision] = []
    for _ in range(200):
        for _ in range(rng.randrange(3)):
            mixed.decide("b", 3, 2, 7)
        interleaved.append(mixed.decide("a", 1, 2, 7))
    assert interleaved == reference


@pytest.mark.parametrize(("drop", "seed"), [(0.3, 1), (0.05, 2), (0.9, 3)])
def test_drop_fraction_is_within_four_standard_errors(drop: float, seed: int) -> None:
    n = 20_000
    decider = FaultDecider(FaultPlan(drop=drop), seed)
    dropped = sum(decider.decide(f"k{i % 37}", i % 5, 9, i).drop for i in range(n))
    assert abs(dropped / n - drop) <= 4 * math.sqrt(drop * (1 - drop) / n)


def test_delays_duplicates_and_reorders_follow_the_plan() -> None:
    plan = FaultPlan(delay_ms=10, jitter_ms=5, duplicate=0.5, reorder=0.25, reorder_ms=100)
    decisions = _stream(FaultDecider(plan, 5), 4000)
    assert not any(d.drop for d in decisions)
    copies = [len(d.delays_s) for d in decisions]
    assert set(copies) == {1, 2}
    assert abs(sum(c == 2 for c in copies) / 4000 - 0.5) <= 4 * math.sqrt(0.25 / 4000)
    delays = [x for d in decisions for x in d.delays_s]
    plain = [x for x in delays if x < 0.1]
    held = [x for x in delays if x >= 0.1]
    assert all(0.010 <= x < 0.015 for x in plain) and all(0.110 <= x < 0.115 for x in held)
    assert abs(len(held) / len(delays) - 0.25) <= 4 * math.sqrt(0.25 * 0.75 / len(delays))


def test_noop_plan_delivers_everything_at_once() -> None:
    assert all(d == Decision(False, (0.0,)) for d in _stream(FaultDecider(FaultPlan(), 1), 100))


def test_partition_blocks_exactly_the_cross_group_messages_in_its_window() -> None:
    groups = ({0, 1}, {2, 3, 4})
    plan = FaultPlan(partitions=(Partition(tuple(frozenset(g) for g in groups), 10, 40),))
    decider = FaultDecider(plan, 3)
    for step in range(0, 50):
        for sender in range(7):
            for receiver in range(7):
                listed = [next((i for i, g in enumerate(groups) if r in g), None) for r in (sender, receiver)]
                cross = None not in listed and listed[0] != listed[1]
                expected = cross and 10 <= step < 40
                decision = decider.decide(kx.beacon(NS, sender), sender, receiver, step)
                assert decision.drop is expected, (step, sender, receiver)
                assert decision.reason == ("partition" if expected else None)
    assert not decider.decide("k", 0, 2, None).drop  # unknown step: no partition
    assert not decider.decide("k", None, 2, 20).drop  # unknown sender: no partition


# ---------------------------------------------------------------------------------------------- wrapper


@pytest.mark.asyncio
async def test_set_plan_and_applies_to_at_run_time() -> None:
    bus = MemoryBus()
    sender = MemoryTransport(bus, "sender")
    receiver = FaultyTransport(
        MemoryTransport(bus, "receiver"), FaultPlan(), seed=1, receiver_rid=2, applies_to=kx.is_agent_to_agent
    )
    try:
        beacons = await receiver.subscribe(kx.all_beacons(NS))
        cmds = await receiver.subscribe(kx.all_cmds(NS))

        async def send(step: int) -> None:
            await sender.publish(kx.beacon(NS, 0), codec.encode(_msg(0, step)), QoS.PROTOCOL)
            await sender.publish(kx.cmd(NS, 0), codec.encode(_msg(0, step)), QoS.PROTOCOL)

        await send(0)
        assert codec.decode((await receive(beacons)).payload, Pose).step == 0
        receiver.set_plan(FaultPlan(partitions=(Partition.parse("0|2"),)))
        assert receiver.plan.partitions
        await send(1)
        await send(2)
        await wait_until(lambda: receiver.stats.dropped_by_fault == 2)  # the plan applies when a sample is received
        receiver.set_plan(FaultPlan())
        await send(3)
        assert codec.decode((await receive(beacons)).payload, Pose).step == 3
        assert [codec.decode((await receive(cmds)).payload, Pose).step for _ in range(4)] == [0, 1, 2, 3]
        assert receiver.stats.dropped_by_fault == 2
        assert beacons.get_nowait() is None
    finally:
        await sender.close()
        await receiver.close()


@pytest.mark.asyncio
async def test_liveliness_and_publishing_pass_through() -> None:
    bus = MemoryBus()
    plain = MemoryTransport(bus, "plain")
    faulty = FaultyTransport(MemoryTransport(bus, "faulty"), FaultPlan(drop=0.99), seed=1)
    try:
        alive = await faulty.subscribe_liveliness(kx.all_alive(NS))
        await faulty.declare_token(kx.alive(NS, 3))
        assert (await alive.get()).alive
        sub = await plain.subscribe(kx.beacon(NS, 3))
        await await_route(faulty, kx.beacon(NS, 3), sub)
        await faulty.publish(kx.beacon(NS, 3), b"out")
        assert (await receive(sub)).payload == b"out"
        assert faulty.stats.messages_sent == 2
    finally:
        await faulty.close()
        await faulty.close()
        assert faulty.closed and faulty.inner.closed
        await wait_until(lambda: bus.alive_keys() == ())
        await plain.close()


@pytest.mark.asyncio
async def test_one_seed_drops_the_same_messages_in_every_namespace() -> None:
    """Runs get a fresh random namespace; with ``namespace`` given, the draws see keys relative to it, so a seed
    decides the same fates in any run (before this, lossy in-memory runs differed from run to run)."""

    async def fates(ns: str, scoped: bool) -> list[int]:
        bus = MemoryBus()
        sender = MemoryTransport(bus, "sender")
        receiver = FaultyTransport(MemoryTransport(bus, "receiver"), FaultPlan(drop=0.5), seed=3, receiver_rid=2,
                                   namespace=ns if scoped else None, applies_to=kx.is_agent_to_agent)
        sub = await receiver.subscribe(kx.all_admm(ns))
        for i in range(200):
            await sender.publish(kx.admm(ns, i % 4), codec.encode(_msg(i % 4, i // 4)), QoS.PROTOCOL)
        await wait_until(lambda: receiver.stats.dropped_by_fault + len(sub) == 200)  # the pump ran
        got = []
        while (s := sub.get_nowait()) is not None:
            msg = codec.decode(s.payload, Pose)
            got.append(msg.step * 4 + msg.rid)
        await sender.close()
        await receiver.close()
        return got

    a, b = await fates("swarm/run-00000001", True), await fates("swarm/run-0000beef", True)
    assert a == b and 60 < len(a) < 140
    # the reference: without the scope, the namespace is part of the draw and the fates differ
    assert await fates("swarm/run-00000001", False) != await fates("swarm/run-0000beef", False)
