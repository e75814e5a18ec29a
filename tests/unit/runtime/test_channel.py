"""The channel (swarm_agents/runtime/channel.py), in memory: per-receiver fault draws, the radio model, seeding,
the radio-less mode and round closing.

Every expected value is built from what the test offered and what the ``deliver`` callback reported (brute
force), never from the channel's internals; the statistical checks use binomial tolerances from scipy.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import random
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from types import SimpleNamespace

import pytest
from scipy.stats import binom

from swarm_agents.core.agent import Awaiting, RoundPhase
from swarm_agents.runtime.channel import Channel, PeerKind
from swarm_agents.runtime.vclock import run_virtual
from transport.fault import FaultPlan

P_DROP = 0.3
SENDER = 9
IN_RANGE = frozenset(range(6))  # n = 6 receivers linked to SENDER at every step
NEVER = 6  # a local robot never linked to SENDER (linked to 7 and 8 only)
SOMETIMES = 7  # linked to SENDER at steps k % 3 == 0 only
OTHER = 8  # a second sender, linked to everyone (traffic that must not change SENDER's draws)
LOCAL = IN_RANGE | {NEVER, SOMETIMES, SENDER}
ALL = tuple(range(10))
N_BCAST = 4000
Z = 4.5  # tolerance in binomial standard deviations


def within_binomial(k: int, trials: int, p: float, z: float = Z) -> bool:
    mean, sd = float(binom.mean(trials, p)), float(binom.std(trials, p))
    return abs(k - mean) <= z * max(sd, 1.0)


def links_at(step: int) -> list[tuple[int, int]]:
    out = [(r, SENDER) for r in sorted(IN_RANGE)]
    out += [(NEVER, SOMETIMES), (NEVER, OTHER)]
    out += [(min(r, OTHER), max(r, OTHER)) for r in LOCAL if r != OTHER]
    if step % 3 == 0:
        out.append((SOMETIMES, SENDER))
    return out


class Log:
    """The ``deliver`` callback: every (receiver, event) in delivery order."""

    def __init__(self) -> None:
        self.got: list[tuple[int, object]] = []

    def __call__(self, receiver: int, event: object) -> None:
        self.got.append((receiver, event))


def channel(log: Log, seed: int = 7, plan: FaultPlan | None = None, *, use_radio: bool = True,
            close_rounds: bool = False, beacon_copies: int = 1) -> Channel:
    return Channel(FaultPlan(drop=P_DROP) if plan is None else plan, seed, log, use_radio=use_radio,
                   close_rounds=close_rounds, beacon_copies=beacon_copies)


def broadcasts(ch: Channel, receivers: frozenset[int] = LOCAL, n: int = N_BCAST, *,
               other_traffic: bool = False) -> None:
    """SENDER's beacon of steps 0..n-1, each offered once after the radio of the *next* step arrived (so the
    radio of the message's own step must be used, not the newest)."""
    ch.on_radio(0, ALL, links_at(0))
    for k in range(n):
        ch.on_radio(k + 1, ALL, links_at(k + 1))
        if other_traffic:
            ch.offer("beacon", OTHER, k, 0, ("other", k), receivers)
            ch.offer("tree", SENDER, k, 0, ("tree", k), receivers)
        ch.offer("beacon", SENDER, k, 0, ("b", k), receivers)


def reached(log: Log) -> dict[int, list[int]]:
    """step -> receivers SENDER's beacon of that step reached (in delivery order)."""
    out: dict[int, list[int]] = defaultdict(list)
    for r, ev in log.got:
        assert isinstance(ev, tuple)
        if ev[0] == "b":
            out[ev[1]].append(r)
    return out


# ----------------------------------------------------------------------------------- (a) (b) (c)
def test_each_receiver_loses_a_fraction_p_of_the_broadcasts() -> None:
    log = Log()
    ch = channel(log)
    broadcasts(ch)
    got = reached(log)
    for k in range(N_BCAST):
        assert len(got[k]) == len(set(got[k])), f"step {k}: a receiver got one copy twice"
    for r in sorted(IN_RANGE):
        dropped = N_BCAST - sum(r in got[k] for k in range(N_BCAST))
        assert within_binomial(dropped, N_BCAST, P_DROP), f"receiver {r}: dropped {dropped} of {N_BCAST}"
        assert ch.stats.by_receiver_offered[r] == N_BCAST
        assert ch.stats.by_receiver_dropped[r] == dropped
    # pairs: independent draws, so both lose a broadcast with probability p^2
    for i, j in itertools.combinations(sorted(IN_RANGE), 2):
        both = sum(i not in got[k] and j not in got[k] for k in range(N_BCAST))
        assert within_binomial(both, N_BCAST, P_DROP**2), f"receivers {i},{j} both lost {both}"


def test_a_broadcast_reaches_some_but_not_all_receivers_as_often_as_independent_draws_say() -> None:
    log = Log()
    broadcasts(channel(log))
    got = reached(log)
    n, p = len(IN_RANGE), P_DROP
    counts = Counter(len(set(got[k]) & IN_RANGE) for k in range(N_BCAST))
    partial = sum(c for m, c in counts.items() if 0 < m < n)
    q = 1.0 - p**n - (1.0 - p) ** n
    assert within_binomial(partial, N_BCAST, q), f"{partial} of {N_BCAST} partial, expected ~{q * N_BCAST:.0f}"
    # the whole histogram: the number of in-range receivers reached is Binomial(n, 1 - p)
    for m in range(n + 1):
        pm = math.comb(n, m) * (1 - p) ** m * p ** (n - m)
        assert within_binomial(counts[m], N_BCAST, pm), f"{counts[m]} broadcasts reached exactly {m}"


def test_out_of_range_receivers_get_nothing_and_the_messages_own_radio_step_counts() -> None:
    log = Log()
    ch = channel(log, plan=FaultPlan())  # no faults: exactly the radio decides
    broadcasts(ch)
    got = reached(log)
    for k in range(N_BCAST):
        expected = set(IN_RANGE) | ({SOMETIMES} if k % 3 == 0 else set())
        assert set(got[k]) == expected, f"step {k}: reached {sorted(got[k])}"
    assert all(r not in (NEVER, SENDER) for r, _ in log.got)
    assert ch.stats.out_of_range == sum(2 if k % 3 else 1 for k in range(N_BCAST))  # NEVER (+ SOMETIMES)
    assert ch.stats.by_receiver_offered.get(NEVER, 0) == 0

    # with faults too: never out of range, and SOMETIMES only at its linked steps
    log = Log()
    broadcasts(channel(log))
    for r, ev in log.got:
        assert isinstance(ev, tuple)
        assert r not in (NEVER, SENDER)
        if r == SOMETIMES:
            assert ev[1] % 3 == 0, f"SOMETIMES got step {ev[1]}, not linked then"


def test_a_message_waits_for_its_steps_radio() -> None:
    log = Log()
    ch = channel(log, plan=FaultPlan())
    ch.on_radio(0, ALL, links_at(0))
    ch.offer("beacon", SENDER, 1, 0, "early", LOCAL)  # radio of step 1 not known yet
    assert log.got == [] and not ch.radio_known(1)
    ch.on_radio(1, ALL, links_at(1))  # step 1: SOMETIMES is not linked
    assert sorted(r for r, _ in log.got) == sorted(IN_RANGE)
    ch.on_radio(1, ALL, [(0, SENDER)])  # a repeat radio is ignored
    ch.offer("beacon", SENDER, 1, 0, "again", LOCAL)
    assert sorted(r for r, ev in log.got if ev == "again") == sorted(IN_RANGE)


# -------------------------------------------------------------------------------------------- (d)
def test_one_seed_one_outcome_and_another_seed_another() -> None:
    a, b, c = Log(), Log(), Log()
    broadcasts(channel(a, seed=7))
    broadcasts(channel(b, seed=7))
    broadcasts(channel(c, seed=8))
    assert a.got == b.got
    assert len(a.got) > 0
    got_a, got_c = reached(a), reached(c)
    assert got_a != got_c
    differ = sum(set(got_a[k]) != set(got_c[k]) for k in range(N_BCAST))
    assert differ > N_BCAST // 2, f"seeds 7 and 8 decide alike for {N_BCAST - differ} of {N_BCAST} broadcasts"


def test_decisions_do_not_depend_on_how_robots_are_split_over_hosts_or_on_other_traffic() -> None:
    whole = Log()
    broadcasts(channel(whole))
    left, right = Log(), Log()
    broadcasts(channel(left), receivers=frozenset({0, 1, 2, SENDER}))
    broadcasts(channel(right), receivers=frozenset({3, 4, 5, NEVER, SOMETIMES}))
    busy = Log()
    broadcasts(channel(busy), other_traffic=True)

    def per_receiver(log: Log) -> dict[int, set[int]]:
        out: dict[int, set[int]] = defaultdict(set)
        for k, rs in reached(log).items():
            for r in rs:
                out[r].add(k)
        return out

    split = per_receiver(left) | per_receiver(right)
    assert per_receiver(whole) == split
    assert per_receiver(busy) == per_receiver(whole)


# -------------------------------------------------------------------------------------------- (e)
@pytest.mark.parametrize("kind", ["beacon", "tree", "admm"])
def test_without_radio_everyone_but_the_sender_gets_it(kind: PeerKind) -> None:
    log = Log()
    ch = channel(log, plan=FaultPlan(), use_radio=False, close_rounds=True)
    assert ch.radio_known(3) and not ch.close_rounds
    ch.on_radio(3, ALL, [])  # ignored: no radio model in this mode
    for k in range(50):
        ch.offer(kind, SENDER, k, k % 4, ("m", k), LOCAL)
    want = sorted((r, k) for k in range(50) for r in LOCAL - {SENDER})
    got = []
    for r, ev in log.got:
        assert isinstance(ev, tuple)
        got.append((r, ev[1]))
    assert sorted(got) == want
    assert ch.stats.out_of_range == 0 and ch.stats.held_for_radio == 0
    assert not ch.round_over(0, Awaiting(3, "beacon", 0, None))


def test_without_radio_faults_still_apply_per_receiver() -> None:
    log = Log()
    ch = channel(log, use_radio=False)
    for k in range(N_BCAST):
        ch.offer("beacon", SENDER, k, 0, ("b", k), LOCAL)
    got = reached(log)
    assert all(SENDER not in rs for rs in got.values())
    for r in sorted(LOCAL - {SENDER}):
        dropped = N_BCAST - sum(r in got[k] for k in range(N_BCAST))
        assert within_binomial(dropped, N_BCAST, P_DROP), f"receiver {r}: dropped {dropped}"


# -------------------------------------------------------------------------------------------- (f)
ROBOTS = tuple(range(8))
LOCAL_F = frozenset({0, 1, 2, 3})
COPIES = 2
ROUND_PHASES: tuple[RoundPhase, ...] = ("tree", "admm")


@dataclass
class _Copy:
    kind: str
    sender: int
    step: int
    rnd: int
    seq: int
    deliveries: dict[int, list[int]] = field(default_factory=lambda: defaultdict(list))  # receiver -> seqs


@dataclass
class _Check:
    seq: int
    receiver: int
    a: Awaiting
    answer: bool
    may_close: bool


async def _round_scenario(seed: int, plan: FaultPlan, steps: int) -> tuple[
        list[_Copy], list[_Check], dict[int, dict[int, frozenset[int]]]]:
    """Random radios and random traffic (silent robots, one or two copies, rounds 0..2 of tree and C-ADMM),
    with ``round_over`` and ``may_close`` asked after every offer and every pause (virtual time)."""
    rng = random.Random(seed)
    seq = itertools.count()
    copies: list[_Copy] = []
    checks: list[_Check] = []
    nbrs: dict[int, dict[int, frozenset[int]]] = {}

    def deliver(receiver: int, event: object) -> None:
        assert isinstance(event, int)
        copies[event].deliveries[receiver].append(next(seq))

    ch = Channel(plan, seed, deliver, use_radio=True, close_rounds=True, beacon_copies=COPIES)

    def ask(k: int) -> None:
        s = next(seq)
        for r in sorted(LOCAL_F):
            awaits = [Awaiting(k, "beacon", 0, None)]
            for phase, rnd in itertools.product(ROUND_PHASES, range(3)):
                others = [j for j in ROBOTS if j != r]
                for size in (1, 2, 3):
                    awaits.append(Awaiting(k, phase, rnd, frozenset(rng.sample(others, size))))
            for a in awaits:
                checks.append(_Check(s, r, a, ch.round_over(r, a), ch.may_close(k)))

    for k in range(steps):
        links = [(i, j) for i, j in itertools.combinations(ROBOTS, 2) if rng.random() < 0.5]
        table: dict[int, set[int]] = defaultdict(set)
        for i, j in links:
            table[i].add(j)
            table[j].add(i)
        nbrs[k] = {r: frozenset(table[r]) for r in ROBOTS}
        ch.on_radio(k, ROBOTS, links)
        ask(k)
        msgs: list[tuple[PeerKind, int, int]] = []
        for j in ROBOTS:
            msgs += [("beacon", j, 0)] * rng.choice((0, 1, 2, 2, 2))
            for kind, rnd in itertools.product(ROUND_PHASES, range(3)):
                msgs += [(kind, j, rnd)] * rng.choice((0, 1, 1, 1, 2))
        rng.shuffle(msgs)
        for kind, j, rnd in msgs:
            copies.append(_Copy(kind, j, k, rnd, next(seq)))
            ch.offer(kind, j, k, rnd, len(copies) - 1, LOCAL_F)
            ask(k)
            if rng.random() < 0.3:
                await asyncio.sleep(rng.uniform(0.0, 0.03))
                ask(k)
        await asyncio.sleep(0.2)  # every delayed copy of the step has arrived
        ask(k)
    return copies, checks, nbrs


_Index = dict[int, list[_Copy]]


def _expected(c: _Check, by_step: _Index, nbrs: dict[int, dict[int, frozenset[int]]]) -> tuple[bool, bool]:
    """round_over and may_close at check ``c``, from the offers before it and (in hindsight) their fates."""
    r, a = c.receiver, c.a
    before = [cp for cp in by_step.get(a.step, []) if cp.seq < c.seq]
    mine = [cp for cp in before if r in nbrs[a.step][cp.sender]]

    # once the step's radio is in, the channel may close a round (a drop, a sender that left, one without a link)
    may_close = a.step in nbrs

    def fate(sender: int) -> tuple[int, bool, bool, int]:
        """copies offered to r, any delivered before the check, any still in flight, how many dropped."""
        of = [cp for cp in mine if cp.kind == a.phase and cp.sender == sender and cp.rnd == a.round]
        delivered = any(d < c.seq for cp in of for d in cp.deliveries[r])
        in_flight = any(d > c.seq for cp in of for d in cp.deliveries[r])
        dropped = sum(not cp.deliveries[r] for cp in of)
        return len(of), delivered, in_flight, dropped

    over = True
    if a.phase == "beacon":
        for j in nbrs[a.step][r]:
            _, delivered, _, dropped = fate(j)
            over = over and (delivered or dropped >= COPIES)
    else:
        assert a.missing is not None
        for j in a.missing:
            if j not in nbrs[a.step][r]:
                continue  # no radio link at the step: nothing of j's can arrive
            offered, delivered, in_flight, dropped = fate(j)
            left_tree = a.phase == "tree" and any(cp.kind == "admm" and cp.sender == j for cp in mine)
            over = over and not in_flight and not delivered and (left_tree or (offered > 0 and dropped > 0))
    return over, may_close


@pytest.mark.parametrize("plan", [FaultPlan(drop=0.4), FaultPlan(drop=0.4, delay_ms=5.0, jitter_ms=10.0,
                                                                 duplicate=0.3)], ids=["drop", "drop+delay+dup"])
def test_round_over_exactly_when_nothing_more_can_arrive(plan: FaultPlan) -> None:
    copies, checks, nbrs = run_virtual(_round_scenario(3, plan, steps=12))
    by_step: _Index = defaultdict(list)
    for cp in copies:
        by_step[cp.step].append(cp)
    outcomes: Counter[tuple[str, bool]] = Counter()
    for c in checks:
        over, had = _expected(c, by_step, nbrs)
        assert c.answer == over, f"round_over({c.receiver}, {c.a}) = {c.answer}, expected {over}"
        assert c.may_close == had, f"may_close({c.a.step}) at receiver {c.receiver} = {c.may_close}, expected {had}"
        outcomes[(c.a.phase, over)] += 1
    for phase in ("beacon", "tree", "admm"):  # the scenario exercises both answers of every phase
        assert outcomes[(phase, True)] >= 20 and outcomes[(phase, False)] >= 20, outcomes


def test_beacon_round_by_hand() -> None:
    """Receiver 0 with radio neighbours 1 (local) and 5 (remote), two beacon copies each."""
    log = Log()
    plan = FaultPlan(partitions=(FaultPlan.parse_partition("0,1,2|5@0-1"),))  # step 0: 5 never reaches 0
    ch = channel(log, plan=plan, close_rounds=True, beacon_copies=2)
    a = Awaiting(0, "beacon", 0, None)
    assert not ch.round_over(0, a)  # no radio yet
    ch.on_radio(0, range(8), [(0, 1), (0, 5), (2, 3)])
    assert not ch.round_over(0, a)
    ch.offer("beacon", 1, 0, 0, "b1", frozenset({0, 1, 2}))
    assert log.got == [(0, "b1")] and not ch.round_over(0, a)  # 5 not heard from yet
    ch.offer("beacon", 5, 0, 0, "b5", frozenset({0, 1, 2}))  # copy 1 of 2 dropped (partition)
    assert not ch.round_over(0, a)
    ch.offer("beacon", 5, 0, 0, "b5", frozenset({0, 1, 2}))  # copy 2 of 2 dropped: nothing more can come
    assert ch.round_over(0, a)
    assert not ch.round_over(2, a)  # 2's radio neighbour 3 sent nothing (1's beacon does not count: no link)
    assert ch.round_over(6, a)  # no radio neighbour: nothing to wait for
    assert log.got == [(0, "b1")]


def test_tree_round_by_hand() -> None:
    """Receiver 0 waits for 5 in tree round 1: over only once 5's round-1 message was dropped, not delivered
    and with no copy in flight."""

    async def go() -> None:
        log = Log()
        # step 0: 5 never reaches 0 (partition); step 1: everything is delayed 10 ms
        plan = FaultPlan(partitions=(FaultPlan.parse_partition("0|5@0-1"),))
        ch = channel(log, plan=plan, close_rounds=True)
        ch.on_radio(0, range(8), [(0, 5), (0, 6)])
        miss5 = Awaiting(0, "tree", 1, frozenset({5}))
        assert not ch.round_over(0, miss5)  # nothing offered yet
        ch.offer("tree", 5, 0, 0, "t5r0", frozenset({0}))
        assert not ch.round_over(0, miss5)  # round 0 dropped is not round 1
        ch.offer("admm", 5, 0, 1, "a5r1", frozenset({0}))
        assert ch.round_over(0, miss5)  # 5 sent a C-ADMM packet: it left the tree protocol, sends no more
        ch.offer("tree", 5, 0, 1, "t5r1", frozenset({0}))
        assert ch.round_over(0, miss5)
        assert ch.round_over(0, Awaiting(0, "admm", 1, frozenset({5})))
        assert not ch.round_over(0, Awaiting(0, "tree", 1, frozenset({5, 6})))  # 6 sent nothing
        ch.offer("tree", 6, 0, 1, "t6r1", frozenset({0}))
        assert not ch.round_over(0, Awaiting(0, "tree", 1, frozenset({5, 6})))  # 6's was delivered
        assert log.got == [(0, "t6r1")]

        ch.set_plan(FaultPlan(drop=0.5, delay_ms=10.0))
        ch.on_radio(1, range(8), [(0, 5)])
        fates = []
        for n in range(40):  # copies of 5's round-n message until one is dropped and one is delivered
            before = len(log.got)
            ch.offer("tree", 5, 1, n, f"r{n}", frozenset({0}))
            over_now = ch.round_over(0, Awaiting(1, "tree", n, frozenset({5})))
            await asyncio.sleep(0.02)
            arrived = len(log.got) > before
            over_later = ch.round_over(0, Awaiting(1, "tree", n, frozenset({5})))
            # dropped: over at once, and stays over; not dropped: in flight (not over), then delivered (not over)
            assert over_now == (not arrived) and over_later == (not arrived), (n, over_now, arrived, over_later)
            fates.append(arrived)
        assert any(fates) and not all(fates)
        # two copies of a round: over only if both were dropped (one in flight, or delivered: not over)
        for n in range(40, 80):
            before = len(log.got)
            ch.offer("tree", 5, 1, n, "x", frozenset({0}))
            ch.offer("tree", 5, 1, n, "x", frozenset({0}))
            over_now = ch.round_over(0, Awaiting(1, "tree", n, frozenset({5})))
            await asyncio.sleep(0.02)
            got = len(log.got) - before
            over_later = ch.round_over(0, Awaiting(1, "tree", n, frozenset({5})))
            assert over_now == over_later == (got == 0), (n, over_now, over_later, got)

    run_virtual(go())



def test_a_sender_without_a_radio_link_ends_the_round() -> None:
    """Receiver 0 waits in C-ADMM for 5 (a tree partner it did not hear this step: no link) and for 1 (linked):
    the round is over as soon as 1's packet was dropped, without anything of 5's; while 1's is still to come it
    is not over. Without faults (no drop records at all) the channel may close rounds once the radio is in."""
    log = Log()
    ch = channel(log, plan=FaultPlan(), close_rounds=True)
    assert not ch.may_close(0)
    ch.on_radio(0, range(8), [(0, 1), (2, 5)])
    assert ch.may_close(0)
    assert ch.round_over(0, Awaiting(0, "admm", 3, frozenset({5})))
    assert not ch.round_over(0, Awaiting(0, "admm", 3, frozenset({1, 5})))  # 1 may still send
    assert not ch.round_over(2, Awaiting(0, "admm", 3, frozenset({5})))  # 2 and 5 are linked
    ch.offer("admm", 1, 0, 3, "a1r3", frozenset({0}))
    assert log.got == [(0, "a1r3")]
    assert not ch.round_over(0, Awaiting(0, "admm", 3, frozenset({1, 5})))  # 1's packet was delivered
    assert ch.round_over(0, Awaiting(0, "admm", 3, frozenset({5})))


def test_a_dropped_final_admm_packet_ends_the_senders_admm_rounds() -> None:
    """5's final C-ADMM packet (done) is dropped for 0: 5 sends no more C-ADMM packets this step, so every later
    round of 0 that waits for 5 is over; a dropped packet that is not final ends its own round only."""
    log = Log()
    plan = FaultPlan(partitions=(FaultPlan.parse_partition("0|5@0-1"),))
    ch = channel(log, plan=plan, close_rounds=True)
    ch.on_radio(0, range(8), [(0, 5), (0, 6)])

    def packet(done: bool) -> object:
        return SimpleNamespace(packet=SimpleNamespace(done=done))

    ch.offer("admm", 5, 0, 3, packet(False), frozenset({0}))
    assert ch.round_over(0, Awaiting(0, "admm", 3, frozenset({5})))
    assert not ch.round_over(0, Awaiting(0, "admm", 4, frozenset({5})))  # 5 may still send round 4
    ch.offer("admm", 5, 0, 4, packet(True), frozenset({0}))
    assert all(ch.round_over(0, Awaiting(0, "admm", n, frozenset({5}))) for n in (4, 5, 9))
    assert not ch.round_over(0, Awaiting(0, "admm", 5, frozenset({5, 6})))  # 6 sent nothing
