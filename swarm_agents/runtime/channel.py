"""The channel: which of the peer messages a process received reach which of its robots, and when a round is over.

On a real robot the radio is the channel: whatever arrives came over the air, and rounds end on the robot's
slot clock. In simulation the radio is the sim's model, and this module is where it acts. It lives in each agent
host's delivery layer (docs/architecture.md, "The channel"), never in a core:

- **Radio.** The sim publishes the radio of each step on ``<ns>/sim/radio`` (the live robots and their links,
  from true positions). A peer message of step k from robot j reaches local robot i only if (i, j) is a link
  of step k. Messages of a step whose radio has not arrived yet wait for it. Without a radio (``use_radio``
  False: real robots) every message is delivered.
- **Faults**, per receiver: every copy a robot would receive gets its own seeded draw
  (:meth:`transport.fault.FaultDecider.decide_identity`) named by (kind, sender, receiver, step, round, copy
  number), so a broadcast can reach one neighbour and miss another, the same in memory as over Zenoh and
  whether the robots share a process or not. Drops and partitions are recorded; delays and duplicates are
  scheduled on the event loop, on a 1 ms grid (rounded up) so that the copies due together arrive together.
- **Round closing** (lockstep simulation, ``close_rounds``). The channel knows what it dropped and what it still
  holds, so it can tell a robot's shell that a round is over: the beacon round of step k once every radio
  neighbour's beacon of step k was delivered or all its copies dropped; a tree or C-ADMM round once every
  sender the robot still waits for had that round's message dropped, has left that phase (a robot that
  sent a C-ADMM packet of the step sends no more tree messages, and one whose final C-ADMM packet (done) was
  dropped sends no more C-ADMM packets), or has no radio link to the robot at that step (a tree partner it
  did not hear this step: the radio will carry none of its messages). A fault-free lockstep run therefore
  never waits on a timer, and one
  with faults waits only for messages still on their way (over Zenoh, where messages on different keys may
  arrive out of order, a round can then close before a late tree message: as if it had been lost).

Kept out: decoding (the host decodes each sample once), the cores, any clock but the loop's.
"""

from __future__ import annotations

import asyncio
import math
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Literal

from swarm_agents.core.agent import Awaiting
from transport.fault import FaultDecider, FaultPlan

PeerKind = Literal["beacon", "tree", "admm"]
_KEEP_STEPS = 4  # radio models and per-message records are kept this many steps behind the newest radio
_DELAY_GRID_S = 0.001  # delayed copies are due on a 1 ms grid (rounded up): see Channel._delay


@dataclass
class ChannelStats:
    """Counters of one host's channel, over every local receiver."""

    offered: int = 0
    """(copy, receiver) pairs considered: a copy counts once per local robot it could reach."""
    out_of_range: int = 0
    """Pairs not delivered because the radio had no link between sender and receiver at that step."""
    fault_dropped: int = 0
    """Pairs dropped by the fault plan (drop probability or partition)."""
    delayed: int = 0
    duplicated: int = 0
    delivered: int = 0
    rounds_closed: int = 0
    held_for_radio: int = 0
    too_old: int = 0
    """Copies of a step more than ``_KEEP_STEPS`` behind the newest step reached: discarded."""
    by_receiver_dropped: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    by_receiver_offered: dict[int, int] = field(default_factory=lambda: defaultdict(int))


@dataclass(frozen=True)
class _Radio:
    nbrs: dict[int, frozenset[int]]
    """Each robot's radio neighbours at the step (the live robots only: a dead robot's radio is off)."""


class Channel:
    """The delivery layer of one agent host (see the module docstring).

    ``deliver(receiver, event)`` hands an event to the host (now or, for a delayed copy, later from a loop
    timer); ``beacon_copies``: how many copies of each beacon a robot sends (the beacon round waits for one of
    them, or for all of them to be dropped). ``liveliness(rid, up)``: called when a robot's radio goes off
    (it died: the sim froze it) or comes back, at the step boundary of the radio that says so; in lockstep
    simulation this times a death the same way in memory and over Zenoh (a liveliness token's loss is seen a
    grace period later, at a moment that depends on the machine)."""

    def __init__(self, plan: FaultPlan, seed: int, deliver: Callable[[int, object], None], *, use_radio: bool,
                 close_rounds: bool, beacon_copies: int,
                 liveliness: Callable[[int, bool], None] | None = None) -> None:
        self.decider = FaultDecider(plan, seed)
        self._deliver = deliver
        self.use_radio = use_radio
        self.close_rounds = close_rounds and use_radio
        self.beacon_copies = beacon_copies
        self.stats = ChannelStats()
        self._liveliness = liveliness
        self._alive: frozenset[int] | None = None
        self._radio: dict[int, _Radio] = {}
        self._held: dict[int, list[tuple[PeerKind, int, int, int, object, frozenset[int]]]] = defaultdict(list)
        # step -> (receiver, kind, sender, round) -> [copies seen, dropped, in flight, delivered]
        self._copies: dict[int, dict[tuple[int, str, int, int], list[int]]] = defaultdict(dict)
        # step -> (receiver, sender, phase): the sender will send the receiver nothing more of that phase this
        # step (a C-ADMM copy was offered: it left the tree protocol; its final C-ADMM packet was dropped)
        self._left: dict[int, set[tuple[int, int, str]]] = defaultdict(set)
        self._buckets: dict[int, list[tuple[float, int, int, list[int], object]]] = {}
        self._seq = 0
        self.dirty: set[int] = set()
        """Receivers whose rounds may have become closable through the channel alone (a drop, a sender that left
        a phase, a new radio) since the host last looked; the host clears it."""
        self._newest = -1

    # ------------------------------------------------------------------------------------------- plan
    @property
    def plan(self) -> FaultPlan:
        return self.decider.plan

    def set_plan(self, plan: FaultPlan) -> None:
        """Change the fault plan for the copies offered from now on (``<ns>/ctl/faults``)."""
        self.decider.set_plan(plan)

    # ------------------------------------------------------------------------------------------ radio
    def radio_known(self, step: int) -> bool:
        return not self.use_radio or step in self._radio

    def on_radio(self, step: int, alive: Iterable[int], links: Iterable[tuple[int, int]]) -> None:
        """The sim's radio of ``step``; releases the messages that waited for it. A repeat is ignored."""
        if not self.use_radio or step in self._radio:
            return
        live = frozenset(alive)
        if self._liveliness is not None and step == max(self._radio, default=-1) + 1 and self._alive is not None:
            for rid in sorted(self._alive - live):
                self._liveliness(rid, False)
            for rid in sorted(live - self._alive):
                self._liveliness(rid, True)
        if step >= max(self._radio, default=-1):
            self._alive = live
        nbrs: dict[int, set[int]] = defaultdict(set)
        for i, j in links:
            if i not in live or j not in live:
                continue
            nbrs[i].add(j)
            nbrs[j].add(i)
        self._radio[step] = _Radio({r: frozenset(v) for r, v in nbrs.items() if r in live})
        self.dirty.update(live)
        self.advance(step)
        for item in self._held.pop(step, []):
            self._offer(*item)

    def neighbours(self, receiver: int, step: int) -> frozenset[int] | None:
        """The robots the radio links to ``receiver`` at ``step`` (None: no radio for that step yet)."""
        radio = self._radio.get(step)
        if radio is None:
            return None
        return radio.nbrs.get(receiver, frozenset())

    def any_receiver(self, sender: int, step: int, receivers: frozenset[int], wants: Callable[[int], bool]) -> bool:
        """Would a copy of ``sender``'s message of ``step`` reach one of ``receivers`` that ``wants`` it? Only the
        robots the step's radio links to the sender are asked once that radio is in (the links stay here);
        before it, every receiver but the sender."""
        radio = self._radio.get(step) if self.use_radio else None
        cands = receivers if radio is None else radio.nbrs.get(sender, frozenset()) & receivers
        return any(wants(r) for r in cands if r != sender)

    def advance(self, step: int) -> None:
        """A trusted step was reached (a radio of the sim's, a measurement a local robot took): keep the records
        of the newest ``_KEEP_STEPS`` steps only, so a long run holds no growing state. Peer messages never move
        this: a stray message of a far step must not make the channel forget the current ones."""
        if step <= self._newest:
            return
        self._newest = step
        below = step - _KEEP_STEPS
        for table in (self._radio, self._held, self._copies, self._left):
            for k in [k for k in table if k < below]:
                del table[k]

    # --------------------------------------------------------------------------------------- delivery
    def offer(self, kind: PeerKind, sender: int, step: int, rnd: int, event: object,
              receivers: frozenset[int]) -> None:
        """One received copy of ``sender``'s ``kind`` message of ``step``, round ``rnd``, for the local robots
        ``receivers`` (the sender itself is skipped)."""
        if step < self._newest - _KEEP_STEPS:
            self.stats.too_old += 1
            return  # far too old for anyone here
        if not self.radio_known(step):
            self.stats.held_for_radio += 1
            self._held[step].append((kind, sender, step, rnd, event, receivers))
            return
        self._offer(kind, sender, step, rnd, event, receivers)

    def _offer(self, kind: PeerKind, sender: int, step: int, rnd: int, event: object,
               receivers: frozenset[int]) -> None:
        if self.use_radio:
            linked = self._radio[step].nbrs.get(sender, frozenset())
            reach = sorted(linked & receivers)
            self.stats.out_of_range += len(receivers) - len(reach) - (sender in receivers)
        else:
            reach = sorted(r for r in receivers if r != sender)
        noop = self.decider.plan.is_noop
        self.stats.offered += len(reach)
        if noop and kind != "beacon":  # nothing can be lost: no records needed to close its rounds
            self.stats.delivered += len(reach)
            for r in reach:
                self.stats.by_receiver_offered[r] += 1
                self._deliver(r, event)
            return
        table = self._copies[step]
        left = self._left[step]
        admm = kind == "admm"
        final = admm and bool(getattr(getattr(event, "packet", None), "done", False))
        for r in reach:
            if admm and (r, sender, "tree") not in left:
                left.add((r, sender, "tree"))
                self.dirty.add(r)
            slot = (r, kind, sender, rnd)
            rec = table.get(slot)
            if rec is None:
                rec = table[slot] = [0, 0, 0, 0]
            n = rec[0]
            rec[0] = n + 1
            self.stats.by_receiver_offered[r] += 1
            if noop:
                rec[3] = 1
                self.stats.delivered += 1
                self._deliver(r, event)
                continue
            d = self.decider.decide_identity(f"{kind}\x00{sender}\x00{r}\x00{step}\x00{rnd}\x00{n}", sender, r, step)
            if d.drop:
                rec[1] += 1
                self.dirty.add(r)
                if final:
                    left.add((r, sender, "admm"))
                self.stats.fault_dropped += 1
                self.stats.by_receiver_dropped[r] += 1
                continue
            self.stats.duplicated += len(d.delays_s) - 1
            for delay in d.delays_s:
                if delay <= 0.0:
                    rec[3] = 1
                    self.stats.delivered += 1
                    self._deliver(r, event)
                else:
                    self.stats.delayed += 1
                    rec[2] += 1
                    self._delay(delay, r, rec, event)

    def _delay(self, delay_s: float, receiver: int, rec: list[int], event: object) -> None:
        """Deliver later. Due times are rounded up to a ``_DELAY_GRID_S`` grid, so the copies due in one grid
        cell arrive in one turn of the event loop (in their exact order): per-receiver jitter would otherwise
        make every copy, one per receiver, a loop turn of its own."""
        loop = asyncio.get_running_loop()
        due = loop.time() + delay_s
        cell = math.ceil(due / _DELAY_GRID_S)
        bucket = self._buckets.get(cell)
        if bucket is None:
            bucket = self._buckets[cell] = []
            loop.call_at(cell * _DELAY_GRID_S, self._arrive, cell)
        self._seq += 1
        bucket.append((due, self._seq, receiver, rec, event))

    def _arrive(self, cell: int) -> None:
        for _, _, receiver, rec, event in sorted(self._buckets.pop(cell, ()), key=lambda c: (c[0], c[1])):
            rec[2] -= 1
            rec[3] = 1
            self.stats.delivered += 1
            self._deliver(receiver, event)

    # ---------------------------------------------------------------------------------- round closing
    def may_close(self, step: int) -> bool:
        """Can the channel close a tree or C-ADMM round of any local robot at ``step``? In lockstep simulation,
        once the step's radio is in: before it, nothing of the step was offered (copies wait for their radio),
        so nothing was dropped and no sender is known to have left a phase or to lack a link."""
        return self.close_rounds and step in self._radio

    def round_over(self, receiver: int, a: Awaiting) -> bool:
        """Will the channel deliver nothing more of round ``a`` to ``receiver`` (lockstep simulation only)?"""
        if not self.close_rounds:
            return False
        if a.phase == "beacon":
            nbrs = self.neighbours(receiver, a.step)
            if nbrs is None:
                return False
            table = self._copies.get(a.step, {})
            for j in nbrs:
                rec = table.get((receiver, "beacon", j, 0))
                if rec is None or (not rec[3] and rec[1] < self.beacon_copies):
                    return False
            return True
        if a.missing is None:
            return False
        table = self._copies.get(a.step, {})
        left = self._left.get(a.step, set())
        linked = self.neighbours(receiver, a.step)
        for j in a.missing:
            if linked is not None and j not in linked:
                continue  # no radio link this step: nothing of j's can arrive
            rec = table.get((receiver, a.phase, j, a.round))
            if rec is not None and (rec[2] > 0 or rec[3]):
                return False  # on its way, or delivered: the robot takes it
            if (receiver, j, a.phase) in left:
                continue  # it sends nothing more of this phase
            if rec is None or rec[1] == 0:
                return False
        return True
