"""Fault injection: a validated plan, a pure seeded decision, and a wrapper transport that carries it out.

Theory of operation. ``FaultyTransport(inner, plan, seed)`` wraps any ``Transport``. Faults are applied on the
**receive side, per subscription**: every sample an inner subscription yields on a key accepted by
``applies_to`` is passed to ``FaultDecider.decide``, which says whether to drop it and, otherwise, after which
delays to deliver its copies (one copy, or two when duplicated). Receive-side faults make loss and partitions
per receiver, as on a radio: one publication can reach one neighbour and not another. Publishing, liveliness
and keys outside ``applies_to`` pass through untouched (the runtime faults agent-to-agent traffic only:
``keyexpr.is_agent_to_agent``).

The decision is a pure function of ``(seed, subscription, key, sender, receiver, step, n)`` where ``n`` counts
the earlier samples of that key on that subscription, with the subscription and key taken relative to the
run's namespace when the wrapper is given it (runs get fresh random namespaces; the seed alone must decide):
a keyed BLAKE2b hash gives the uniform draws. So the
outcome does not depend on scheduling or on other keys' traffic, and a lockstep run with faults is as
reproducible as one without (delays excepted: they are realised in real time with ``loop.call_at``).

- ``drop``: probability a sample is lost (counted in ``stats.dropped_by_fault``);
- ``delay_ms`` + uniform ``[0, jitter_ms)``: delivery delay per copy; equal delays keep publish order;
- ``duplicate``: probability a second copy is delivered (with its own jitter);
- ``reorder``: probability a copy is held back ``reorder_ms`` more, so later traffic overtakes it;
- ``partitions``: during steps ``[start_step, end_step)`` a sample whose sender and receiver are listed in
  different groups is dropped. The step is read from the payload (``codec.peek_step``), sender from the key
  (``keyexpr.sender_rid``), receiver from the wrapper (``receiver_rid``); if any is unknown, no partition
  applies. Robots listed in no group are not partitioned.

A plan travels as a ``Control`` body (``to_body``/``from_body``, for ``<ns>/ctl/faults``) and as one JSON
object (``to_json``/``from_json``: every field, what the launcher hands each process of a run).

Why one module past 400 lines: the plan, the seeded decision and the wrapper that carries it out are one
mechanism, and the plan's forms (body, JSON) must agree with the fields the decision reads.

Kept out: process faults (the launcher kills or pauses processes), network-level faults (nftables).
"""

from __future__ import annotations

import asyncio
import functools
import hashlib
import heapq
import json
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Final

from transport import codec
from transport import keyexpr as kx
from transport.base import (
    Inbox,
    LivelinessSubscription,
    QoS,
    Sample,
    Subscription,
    Token,
    Transport,
    TransportClosed,
    TransportStats,
)
from transport.messages import ControlValue

__all__ = ["Decision", "FaultDecider", "FaultPlan", "FaultyTransport", "Partition"]

_PARTITION_RE: Final = re.compile(r"^\s*([0-9,|\s]+?)\s*(?:@\s*(\d+)\s*-\s*(\d*)\s*)?$")


@dataclass(frozen=True)
class Partition:
    """Robots in different ``groups`` cannot hear each other during steps ``[start_step, end_step)``
    (``end_step=None``: until the end of the run)."""

    groups: tuple[frozenset[int], ...]
    start_step: int = 0
    end_step: int | None = None

    def __post_init__(self) -> None:
        groups = tuple(frozenset(g) for g in self.groups)
        object.__setattr__(self, "groups", groups)
        if len(groups) < 2 or any(not g for g in groups):
            raise ValueError("a partition needs at least two non-empty groups")
        members = [rid for g in groups for rid in g]
        if any(isinstance(r, bool) or not isinstance(r, int) or r < 0 for r in members):
            raise ValueError("partition members must be robot ids (int >= 0)")
        if len(set(members)) != len(members):
            raise ValueError("partition groups must be disjoint")
        if self.start_step < 0 or (self.end_step is not None and self.end_step <= self.start_step):
            raise ValueError(f"bad partition window [{self.start_step}, {self.end_step})")

    @classmethod
    def parse(cls, spec: str) -> Partition:
        """``"0,1|2,3@10-40"``: groups {0,1} and {2,3} during steps 10..39; ``"@10-"`` has no end; without
        ``@`` the partition holds for the whole run."""
        match = _PARTITION_RE.match(spec)
        if match is None:
            raise ValueError(f"bad partition {spec!r}: expected like '0,1|2,3@10-40'")
        try:
            groups = tuple(frozenset(int(r) for r in g.split(",")) for g in match.group(1).split("|"))
        except ValueError:
            raise ValueError(f"bad partition {spec!r}: groups are '|'-separated lists of ids") from None
        start = int(match.group(2)) if match.group(2) else 0
        end = int(match.group(3)) if match.group(3) else None
        return cls(groups, start, end)

    def spec(self) -> str:
        """The ``parse`` form of this partition."""
        groups = "|".join(",".join(str(r) for r in sorted(g)) for g in self.groups)
        end = "" if self.end_step is None else str(self.end_step)
        return f"{groups}@{self.start_step}-{end}"

    def blocks(self, sender: int, receiver: int, step: int) -> bool:
        """True if this partition separates ``sender`` from ``receiver`` at ``step``."""
        if step < self.start_step or (self.end_step is not None and step >= self.end_step):
            return False
        side_s = side_r = -1
        for index, group in enumerate(self.groups):
            if sender in group:
                side_s = index
            if receiver in group:
                side_r = index
        return side_s >= 0 and side_r >= 0 and side_s != side_r


def _probability(name: str, value: float, top_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if value < 0.0 or value > 1.0 or (top_open and value >= 1.0):
        raise ValueError(f"{name}={value} must lie in [0, 1{')' if top_open else ']'}")
    return float(value)


def _duration(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class FaultPlan:
    """What the fault layer does (see the module docstring); the default plan does nothing."""

    drop: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_ms: float = 10.0
    partitions: tuple[Partition, ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "drop", _probability("drop", self.drop, top_open=True))
        object.__setattr__(self, "duplicate", _probability("duplicate", self.duplicate))
        object.__setattr__(self, "reorder", _probability("reorder", self.reorder))
        for name in ("delay_ms", "jitter_ms", "reorder_ms"):
            object.__setattr__(self, name, _duration(name, getattr(self, name)))
        partitions = tuple(self.partitions)
        if not all(isinstance(p, Partition) for p in partitions):
            raise ValueError("partitions must be Partition objects (see FaultPlan.parse_partition)")
        object.__setattr__(self, "partitions", partitions)

    @staticmethod
    def parse_partition(spec: str) -> Partition:
        """``Partition.parse``: ``"0,1|2,3@10-40"``."""
        return Partition.parse(spec)

    @functools.cached_property
    def is_noop(self) -> bool:
        """True if this plan changes nothing (computed once: the fault layer asks for every sample)."""
        return (
            self.drop == 0.0
            and self.delay_ms == 0.0
            and self.jitter_ms == 0.0
            and self.duplicate == 0.0
            and self.reorder == 0.0
            and not self.partitions
        )

    def to_body(self) -> dict[str, ControlValue]:
        """The plan as a ``messages.Control`` body (for ``<ns>/ctl/faults``)."""
        return {**self.to_dict(), "partitions": tuple(p.spec() for p in self.partitions)}

    @classmethod
    def from_body(cls, body: Mapping[str, ControlValue]) -> FaultPlan:
        """The plan in a ``Control`` body (missing entries take defaults); raises ``ValueError``."""
        known = _PLAN_FIELDS
        unknown = set(body) - known
        if unknown:
            raise ValueError(f"unknown fault plan entries {sorted(unknown)}")
        numbers: dict[str, float] = {}
        for name in known - {"partitions"}:
            if name in body:
                value = body[name]
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ValueError(f"{name} must be a number")
                numbers[name] = float(value)
        specs = body.get("partitions", ())
        if isinstance(specs, str):
            specs = (specs,)
        if not isinstance(specs, tuple | list) or not all(isinstance(s, str) for s in specs):
            raise ValueError("partitions must be a list of partition specs")
        return cls(partitions=tuple(Partition.parse(str(s)) for s in specs), **numbers)

    def to_dict(self) -> dict[str, float | list[str]]:
        """Every field in field order, partitions as ``Partition.spec`` strings: JSON-ready (``summary.json``
        ``faults``)."""
        out: dict[str, float | list[str]] = {f.name: getattr(self, f.name) for f in fields(self)}
        out["partitions"] = [p.spec() for p in self.partitions]
        return out

    def to_json(self) -> str:
        """The plan as one JSON object, every field (:meth:`to_dict`): how the launcher hands it to each child
        process (``--fault-plan``); :meth:`from_json` reads back a plan equal to this one."""
        return json.dumps(self.to_dict(), allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> FaultPlan:
        """The plan :meth:`to_json` wrote. ``ValueError`` with a one-line message for anything else: not JSON,
        not an object, an entry missing (the writer names every field, so a missing one is a mismatch) or
        unknown, a bad value."""
        try:
            obj: Any = json.loads(text)
        except ValueError as exc:
            raise ValueError(f"fault plan: not JSON ({exc})") from None
        if not isinstance(obj, dict):
            raise ValueError(f"fault plan: expected a JSON object, got {type(obj).__name__}")
        missing = sorted(_PLAN_FIELDS - set(obj))
        if missing:
            raise ValueError(f"fault plan: missing entries {missing}")
        if not isinstance(obj["partitions"], list):
            raise ValueError("fault plan: partitions must be a list of partition specs")
        try:
            return cls.from_body(obj)
        except ValueError as exc:
            raise ValueError(f"fault plan: {exc}") from None


_PLAN_FIELDS: Final = frozenset(f.name for f in fields(FaultPlan))


@dataclass(frozen=True)
class Decision:
    """Drop the sample, or deliver one copy per entry of ``delays_s`` after that many seconds.
    ``reason`` is ``"drop"`` or ``"partition"`` for a drop, None otherwise."""

    drop: bool
    delays_s: tuple[float, ...]
    reason: str | None = None


_DELIVER_NOW: Final = Decision(False, (0.0,))
_UNIT: Final = float(2**64)


class FaultDecider:
    """The pure, seeded part of fault injection: ``decide`` maps a sample's identity to a ``Decision``.

    Draws come from BLAKE2b keyed with the seed over the sample's identity and its occurrence number ``n`` on
    ``(salt, key, receiver)``; two deciders with one seed and one plan decide identically.
    """

    def __init__(self, plan: FaultPlan, seed: int) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**128:
            raise ValueError(f"seed must be an int in [0, 2**128), got {seed!r}")
        self._plan = plan
        self._seed = seed
        self._key = seed.to_bytes(16, "big")
        self._counts: dict[tuple[str, str, int | None], int] = {}

    @property
    def plan(self) -> FaultPlan:
        """The plan in force."""
        return self._plan

    def set_plan(self, plan: FaultPlan) -> None:
        """Change the plan (occurrence counters are kept, so later draws stay reproducible)."""
        self._plan = plan

    def _uniforms(self, identity: str) -> tuple[float, ...]:
        digest = hashlib.blake2b(identity.encode(), digest_size=48, key=self._key).digest()
        return tuple(int.from_bytes(digest[i : i + 8], "big") / _UNIT for i in range(0, 48, 8))

    def decide(
        self,
        key: str,
        sender_rid: int | None,
        receiver_rid: int | None,
        step: int | None,
        *,
        salt: str = "",
    ) -> Decision:
        """The fate of the next sample on ``key`` (one call per received sample)."""
        slot = (salt, key, receiver_rid)
        n = self._counts.get(slot, 0)
        self._counts[slot] = n + 1
        if self._plan.is_noop:
            return _DELIVER_NOW
        return self.decide_identity(f"{salt}\x00{key}\x00{sender_rid}\x00{receiver_rid}\x00{step}\x00{n}",
                                    sender_rid, receiver_rid, step)

    def decide_identity(self, identity: str, sender_rid: int | None, receiver_rid: int | None,
                        step: int | None) -> Decision:
        """The fate of one copy named by ``identity``, a string unique to that copy and receiver (the caller
        keeps the occurrence count: nothing is stored here, so a long run holds no per-message state)."""
        plan = self._plan
        if plan.is_noop:
            return _DELIVER_NOW
        if sender_rid is not None and receiver_rid is not None and step is not None:
            for partition in plan.partitions:
                if partition.blocks(sender_rid, receiver_rid, step):
                    return Decision(True, (), "partition")
        u = self._uniforms(identity)
        if u[0] < plan.drop:
            return Decision(True, (), "drop")
        copies = 2 if u[1] < plan.duplicate else 1
        delays: list[float] = []
        for c in range(copies):
            delay_ms = plan.delay_ms + plan.jitter_ms * u[2 + c]
            if u[4 + c] < plan.reorder:
                delay_ms += plan.reorder_ms
            delays.append(delay_ms / 1000.0)
        return Decision(False, tuple(delays))


class _DelayLine:
    """Delivers samples at their due times: one timer for the earliest, ties in push order."""

    def __init__(self, loop: asyncio.AbstractEventLoop, inbox: Subscription) -> None:
        self._loop = loop
        self._inbox = inbox
        self._heap: list[tuple[float, int, Sample]] = []
        self._seq = 0
        self._timer: asyncio.TimerHandle | None = None

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, delay_s: float, sample: Sample) -> None:
        heapq.heappush(self._heap, (self._loop.time() + delay_s, self._seq, sample))
        self._seq += 1
        self._arm()

    def _arm(self) -> None:
        if not self._heap:
            return
        due = self._heap[0][0]
        if self._timer is not None and self._timer.when() <= due:
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer = self._loop.call_at(due, self._fire)

    def _fire(self) -> None:
        self._timer = None
        now = self._loop.time()
        while self._heap and self._heap[0][0] <= now:
            _, _, sample = heapq.heappop(self._heap)
            self._inbox.deliver(sample)
        self._arm()

    def cancel(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._heap.clear()


def _every_key(key: str) -> bool:
    return True


class FaultyTransport:
    """A ``Transport`` that applies a ``FaultPlan`` to what its subscriptions receive.

    ``receiver_rid``: the robot this transport belongs to (needed for partitions). ``namespace``: the run's
    namespace; keys and subscriptions enter the seeded draws relative to it, so one seed gives the same faults
    in every run whatever its (fresh, random) namespace. ``applies_to(key)``: which keys are faulted (default
    all). ``sender_of(key)`` and ``step_of(payload)`` locate a sample for partitions.
    The wrapper owns ``inner``: ``close`` closes it. ``stats`` counts this wrapper's own traffic: publishes,
    samples delivered after faults, and the faults applied.
    """

    def __init__(
        self,
        inner: Transport,
        plan: FaultPlan,
        seed: int,
        *,
        receiver_rid: int | None = None,
        namespace: str | None = None,
        applies_to: Callable[[str], bool] = _every_key,
        sender_of: Callable[[str], int | None] = kx.sender_rid,
        step_of: Callable[[bytes], int | None] = codec.peek_step,
    ) -> None:
        self._inner = inner
        self._decider = FaultDecider(plan, seed)
        self._receiver = receiver_rid
        self._prefix = "" if namespace is None else kx.validate_namespace(namespace) + "/"
        self._applies_to = applies_to
        self._sender_of = sender_of
        self._step_of = step_of
        self._stats = TransportStats()
        self._pumps: dict[Subscription, tuple[asyncio.Task[None], Subscription]] = {}
        self._closed = False

    @property
    def inner(self) -> Transport:
        """The wrapped transport."""
        return self._inner

    @property
    def plan(self) -> FaultPlan:
        """The plan in force."""
        return self._decider.plan

    def set_plan(self, plan: FaultPlan) -> None:
        """Change the plan at run time: it applies to samples received from now on (samples already delayed
        keep their schedule)."""
        self._decider.set_plan(plan)

    @property
    def stats(self) -> TransportStats:
        """This wrapper's counters, ``dropped_by_fault`` included."""
        return self._stats

    @property
    def closed(self) -> bool:
        """True once ``close`` was called."""
        return self._closed

    async def publish(self, key: str, payload: bytes, qos: QoS = QoS.PROTOCOL) -> None:
        """Publish through the inner transport (faults act on the receive side)."""
        if self._closed:
            raise TransportClosed("faulty transport is closed")
        await self._inner.publish(key, payload, qos)
        self._stats.messages_sent += 1
        self._stats.bytes_sent += len(payload)

    async def subscribe(self, keyexpr: str) -> Subscription:
        """A subscription whose samples went through the fault plan."""
        if self._closed:
            raise TransportClosed("faulty transport is closed")
        inner_sub = await self._inner.subscribe(keyexpr)
        outer: Subscription = Inbox(keyexpr, on_close=self._forget, on_deliver=self._count_received)
        line = _DelayLine(asyncio.get_running_loop(), outer)
        # bare: the pump lives as long as this subscription (until it or the transport is closed), not one
        # block; close() awaits every pump
        task = asyncio.create_task(self._pump(inner_sub, outer, line), name=f"faults:{keyexpr}")
        self._pumps[outer] = (task, inner_sub)
        return outer

    async def declare_token(self, key: str) -> Token:
        """Pass-through (liveliness is not faulted)."""
        if self._closed:
            raise TransportClosed("faulty transport is closed")
        return await self._inner.declare_token(key)

    async def subscribe_liveliness(self, keyexpr: str, history: bool = True) -> LivelinessSubscription:
        """Pass-through (liveliness is not faulted)."""
        if self._closed:
            raise TransportClosed("faulty transport is closed")
        return await self._inner.subscribe_liveliness(keyexpr, history)

    async def close(self) -> None:
        """Close the subscriptions, wait for their pumps, close the inner transport (idempotent)."""
        if self._closed:
            return
        self._closed = True
        pumps = [task for task, _ in self._pumps.values()]
        for outer in list(self._pumps):
            outer.close()
        await asyncio.gather(*pumps, return_exceptions=True)
        await self._inner.close()

    def _relative(self, key: str) -> str:
        p = self._prefix
        return key[len(p):] if p and key.startswith(p) else key

    def _count_received(self, sample: Sample) -> None:
        self._stats.messages_received += 1
        self._stats.bytes_received += len(sample.payload)

    def _forget(self, outer: Subscription) -> None:
        # Closing the inner subscription ends the pump's ``async for``; the pump then cleans up.
        entry = self._pumps.pop(outer, None)
        if entry is not None:
            entry[1].close()

    async def _pump(self, inner_sub: Subscription, outer: Subscription, line: _DelayLine) -> None:
        salt = self._relative(outer.keyexpr)
        try:
            async for sample in inner_sub:
                if self._decider.plan.is_noop or not self._applies_to(sample.key):
                    outer.deliver(sample)  # no plan in force: no step peeking, no hashing
                    continue
                decision = self._decider.decide(
                    self._relative(sample.key),
                    self._sender_of(sample.key),
                    self._receiver,
                    self._step_of(sample.payload),
                    salt=salt,
                )
                self._carry_out(decision, sample, outer, line)
        finally:
            line.cancel()
            inner_sub.close()
            outer.close()

    def _carry_out(self, decision: Decision, sample: Sample, outer: Subscription, line: _DelayLine) -> None:
        if decision.drop:
            self._stats.dropped_by_fault += 1
            return
        if len(decision.delays_s) > 1:
            self._stats.duplicated_by_fault += len(decision.delays_s) - 1
        for delay_s in decision.delays_s:
            if delay_s <= 0.0 and not line:
                outer.deliver(sample)
            else:
                self._stats.delayed_by_fault += 1
                line.push(delay_s, sample)
