"""AgentHost: runs one or more AgentCores over one transport (one process, ``--agents-per-process P``).

The shell does four things: decode, step the core, encode, publish. It subscribes once per message kind with
a wildcard and decodes every sample once per process; the :class:`~swarm_agents.runtime.channel.Channel`
then decides, per local robot, whether the message reaches it (the sim's radio model and the fault plan, one
draw per copy and receiver) and, in lockstep simulation, when a robot's round is over
(:class:`AgentCore.RoundClosed <swarm_agents.core.agent.RoundClosed>`). A message no local robot can use
(its step is over for all of them, or it is a tree or ADMM message from a robot that is not a partner of that
phase for any of them: :meth:`AgentCore.ignores`) is discarded from its key and step alone, before the full
decode, and the observations of other processes' robots are not decoded at all. An observation of a step
beyond the robot's window (``_STEP_WINDOW`` ahead) is dropped as ``stale_step`` (a spoofed future step must not
hijack a robot), except to rejoin: a robot that has accepted no observation for ``resync_after_s`` (it was cut
off: a partition, a paused process) jumps to the step the sim is at now. Nothing ever rewinds a robot's step.
Invalid input is counted per reason and dropped, never passed on. Deadlines requested by a core (``WakeAt``)
are served from the loop clock. A robot whose liveliness token has been gone for ``peer_lost_grace_s`` is
reported to every local core as :class:`PeerLost`, and :class:`PeerFound` when it returns. Each message is
unpacked once: its step decides whether any local robot wants it before it is validated.

The core never sees the radio model, the sim's alive set or anything else computed from truth: only its own
measurement, the messages the channel delivered, liveliness, round closes and the clock.

Timing diagnostics (shell-side, never in the core): per robot and step the wall time spent in each phase
(``t_beacon_s``, ``t_tree_s``, ``t_admm_s``, from the step's start to the command), the CPU time spent inside
the core (``t_compute_s``, thread CPU time: preemption by other processes does not count) and the rest,
waiting for messages or for a CPU (``t_wait_s``); plus cumulative counters
``host_published`` (messages this robot published) and, on the host's lowest live robot id, ``host_bad_dropped``
and its split per reason ``host_drop_<reason>`` (one key per reason seen so far), ``host_fault_dropped``, the
process's memory (``host_peak_rss_mb``, ``host_rss_anon_mb``) and where its loop
spent its time (``host_busy_s`` wall; thread CPU ``host_decode_cpu_s`` receiving, ``host_encode_cpu_s`` building,
encoding and publishing, ``host_core_cpu_s`` inside the cores; ``host_cpu_s`` the process's CPU time, every
thread, Zenoh's included), all cumulative. The CPU clock is read once per
batch of samples and once per phase of a core's turn (``time.thread_time`` is a system call, ~0.2-10 us).
They ride in the command's ``diag`` map, so the sim process can account for a swarm spread over processes.

:meth:`AgentHost.kill` stops one local robot as if its process died (the in-memory runtime's ``--kill``): its
core is never stepped again, whatever was pending for it is discarded and its liveliness token is withdrawn,
so the other robots get ``PeerLost`` after the grace period.

Why one module past 400 lines: decoding, the cores' turns, encoding and the timing diagnostics share one event-loop
state per process (the pending batches, the channel, the per-robot counters); the channel and the wire codec are
their own modules already.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import resource
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from swarm_agents.core import agent as core
from transport import codec, keyexpr
from transport import messages as wire
from transport.base import LivelinessSubscription, QoS, Sample, Subscription, Transport
from transport.droplog import DropLog
from transport.fault import FaultPlan

from . import wire as conv
from .channel import Channel

log = logging.getLogger("swarm_agents.host")

_KINDS = ("obs", "radio", "beacon", "tree", "admm")
_EXPECTED: dict[str, type[wire.Message]] = {"obs": wire.Observation, "radio": wire.Radio, "beacon": wire.Beacon,
                                             "tree": wire.TreeMsg, "admm": wire.AdmmMsg}
_STEP_WINDOW = 2  # accept messages up to this many steps ahead of a robot's current step
_CLOCK_SLACK_NS = 1_000  # deadlines within 1 us of now count as reached (float clock rounding)
_CLOCK_SLACK_S = 2e-6
DROP_DIAG_PREFIX = "host_drop_"
"""Diagnostic key prefix of the per-reason drop counters (``host_drop_not_msgpack``, ...)."""


@dataclass
class HostStats:
    steps_done: dict[int, int] = field(default_factory=dict)
    published: int = 0
    received: int = 0
    busy_s: float = 0.0
    published_by: Counter[int] = field(default_factory=Counter)
    peers_lost: int = 0
    resyncs: int = 0
    decode_cpu_s: float = 0.0
    encode_cpu_s: float = 0.0
    core_cpu_s: float = 0.0
    """Thread CPU time of the loop spent receiving (routing, decoding) samples, building, encoding and publishing
    messages, and inside the cores (cumulative, every robot of the host)."""


@dataclass(frozen=True)
class RobotIO:
    """Where robots without the sim get their measurement and send their command.

    ``pose_key``/``cmd_key``: key templates, ``{id}`` replaced by the robot id (for one robot a plain key).
    ``targets(rid, step)``: the robot's task target (from the scenario: mission data, not truth)."""

    pose_template: str
    cmd_template: str
    targets: Callable[[int, int], NDArray[np.float64]]

    def pose_key(self, rid: int) -> str:
        return keyexpr.validate_key(self.pose_template.replace("{id}", str(rid)))

    def cmd_key(self, rid: int) -> str:
        return keyexpr.validate_key(self.cmd_template.replace("{id}", str(rid)))

    def target(self, rid: int, step: int) -> NDArray[np.float64]:
        return self.targets(rid, step)


@dataclass
class _StepClock:
    """Wall-clock accounting of one robot's current step (see the module docstring)."""

    step: int = -1
    phase: str = "idle"
    since: float = 0.0
    phase_s: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    compute_s: float = 0.0

    def diag(self, now: float) -> dict[str, float]:
        self.phase_s[self.phase] += now - self.since
        total = sum(self.phase_s[p] for p in ("beacon", "tree", "admm"))
        return {"t_beacon_s": self.phase_s["beacon"], "t_tree_s": self.phase_s["tree"],
                "t_admm_s": self.phase_s["admm"], "t_compute_s": self.compute_s,
                "t_wait_s": max(0.0, total - self.compute_s)}


class AgentHost:
    """Hosts ``cores`` (distinct robot ids) on ``transport`` in namespace ``ns``.

    ``radio``: follow the sim's radio model (``<ns>/sim/radio``; False on real robots, where what arrives came
    over the radio). ``close_rounds``: the channel closes rounds (lockstep simulation); otherwise rounds end on
    the cores' slot clock. ``faults``/``seed``: the channel's fault plan (``<ns>/ctl/faults`` changes it).
    ``robot_io``: robots without the sim (:class:`RobotIO`): measurements from each robot's pose key, commands
    to its command key, targets from the scenario; no ``<ns>/sim/obs`` subscription."""

    def __init__(self, cores: Sequence[core.AgentCore], transport: Transport, ns: str,
                 radio: bool = True, watch_liveliness: bool = True, peer_lost_grace_s: float = 1.0,
                 resync_after_s: float = 2.0, faults: FaultPlan | None = None, seed: int = 0,
                 close_rounds: bool = True, robot_io: RobotIO | None = None) -> None:
        self.cores = {c.rid: c for c in cores}
        self.robot_io = robot_io
        self._pose_rid = {} if robot_io is None else {robot_io.pose_key(r): r for r in self.cores}
        self._local = frozenset(self.cores)
        self.transport = transport
        self.ns = ns
        copies = max((c.cfg.beacon_copies for c in cores), default=1)
        self.channel = Channel(faults or FaultPlan(), seed, self._deliver, use_radio=radio,
                               close_rounds=close_rounds, beacon_copies=copies, liveliness=self._radio_liveliness)
        self.watch_liveliness = watch_liveliness
        self.peer_lost_grace_s = peer_lost_grace_s
        self.resync_after_s = resync_after_s
        self._last_input_s: dict[int, float] = {}
        self._resync: dict[int, int] = {}
        self._clocks: dict[int, _StepClock] = {r: _StepClock() for r in self.cores}
        self._lead = min(self.cores)
        self.drops = DropLog(f"agents{sorted(self.cores)[:3]}")
        self.stats = HostStats()
        self._lost_reported: set[int] = set()
        self._closed_sent: dict[int, tuple[int, str, int]] = {}
        self._deadline: dict[int, int] = {}
        self._inbox: asyncio.Queue[tuple[str, Sample]] = asyncio.Queue()
        self._subs: list[Subscription] = []
        self._alive_sub: LivelinessSubscription | None = None
        self._pumps: list[asyncio.Task[None]] = []
        self._stop = asyncio.Event()
        self._tokens: dict[int, object] = {}
        self.killed: list[int] = []
        self._pending: list[tuple[int, core.Event]] = []
        self._busy = False

    async def start(self) -> None:
        subs = [("beacon", keyexpr.all_beacons(self.ns)), ("tree", keyexpr.all_trees(self.ns)),
                ("admm", keyexpr.all_admm(self.ns))]
        if self.robot_io is None:
            subs.append(("obs", keyexpr.all_obs(self.ns)))
        else:
            subs += [("pose", key) for key in self._pose_rid]
        if self.channel.use_radio:
            subs.append(("radio", keyexpr.radio(self.ns)))
        # bare tasks: the pumps live from start() to close(), the host's lifetime rather than one block's (its
        # callers start it, run it and close it in separate steps); close() cancels and awaits them
        for kind, expr in subs:
            sub = await self.transport.subscribe(expr)
            self._subs.append(sub)
            self._pumps.append(asyncio.create_task(self._pump(kind, sub), name=f"host: {kind} pump"))
        if self.watch_liveliness:
            alive = await self.transport.subscribe_liveliness(keyexpr.all_alive(self.ns), history=False)
            self._alive_sub = alive
            self._pumps.append(asyncio.create_task(self._watch(alive), name="host: liveliness"))
        declare = getattr(self.transport, "declare_publisher", None)  # Zenoh: announce publications up front
        if declare is not None:
            for rid in self.cores:
                for key in (keyexpr.beacon(self.ns, rid), keyexpr.tree(self.ns, rid), keyexpr.admm(self.ns, rid),
                            self._cmd_key(rid)):
                    await declare(key, QoS.PROTOCOL)
        for rid in self.cores:
            self._tokens[rid] = await self.transport.declare_token(keyexpr.alive(self.ns, rid))

    async def _pump(self, kind: str, sub: Subscription) -> None:
        with contextlib.suppress(Exception):
            while True:
                s = await sub.get()
                self._inbox.put_nowait((kind, s))

    async def _watch(self, sub: LivelinessSubscription) -> None:
        """Report a robot lost once its token has been gone for ``peer_lost_grace_s`` (a token that flaps
        because a link was re-established is not a lost robot)."""
        loop = asyncio.get_running_loop()
        pending: dict[int, asyncio.TimerHandle] = {}
        with contextlib.suppress(Exception):
            while True:
                ev = await sub.get()
                rid = keyexpr.parse_rid(ev.key, "alive")
                if rid is None or rid in self.cores:
                    continue
                timer = pending.pop(rid, None)
                if timer is not None:
                    timer.cancel()
                if not ev.alive:
                    pending[rid] = loop.call_later(self.peer_lost_grace_s, self._lost, rid)
                elif rid in self._lost_reported:
                    self._found(rid)

    def _radio_liveliness(self, rid: int, up: bool) -> None:
        """The sim's radio says robot ``rid`` went off (died) or came back at this step boundary."""
        if rid in self.cores:
            return
        if not up:
            self._lost(rid)
        elif rid in self._lost_reported:
            self._found(rid)

    def _lost(self, rid: int) -> None:
        if rid in self._lost_reported:
            return  # already reported (by the radio's step boundary, or the token went twice)
        self.stats.peers_lost += 1
        self._lost_reported.add(rid)
        log.warning("robot %d left (its liveliness token is gone)", rid)
        for r in self.cores:
            self._pending.append((r, core.PeerLost(rid)))
        self._inbox.put_nowait(("", Sample("", b"")))  # wake the loop

    def _found(self, rid: int) -> None:
        self._lost_reported.discard(rid)
        log.warning("robot %d is back (its liveliness token returned)", rid)
        for r in self.cores:
            self._pending.append((r, core.PeerFound(rid)))
        self._inbox.put_nowait(("", Sample("", b"")))

    def _deliver(self, rid: int, ev: object) -> None:
        """The channel's hand-over: ``ev`` reached local robot ``rid`` (now, or from a delay timer)."""
        if rid in self.cores:
            self._pending.append((rid, ev))  # type: ignore[arg-type]
            if not self._busy:
                self._inbox.put_nowait(("", Sample("", b"")))  # a delayed copy: wake the loop

    def stop(self) -> None:
        """Make :meth:`run` return (at once: the loop is woken)."""
        self._stop.set()
        self._inbox.put_nowait(("", Sample("", b"")))

    async def close(self) -> None:
        for t in self._pumps:
            t.cancel()
        await asyncio.gather(*self._pumps, return_exceptions=True)  # they end on cancellation (nothing else)
        self._pumps.clear()
        for s in self._subs:
            s.close()
        if self._alive_sub is not None:
            self._alive_sub.close()
        for tok in self._tokens.values():
            _undeclare(tok)
        self._tokens.clear()

    def kill(self, rid: int) -> None:
        """Stop local robot ``rid`` as if its process died (see the module docstring); idempotent."""
        if rid not in self.cores:
            return
        del self.cores[rid]
        self._local = frozenset(self.cores)
        self.killed.append(rid)
        self._clocks.pop(rid, None)
        self._deadline.pop(rid, None)
        self._pending = [(r, ev) for r, ev in self._pending if r != rid]
        if self.cores:
            self._lead = min(self.cores)
        tok = self._tokens.pop(rid, None)
        if tok is not None:
            _undeclare(tok)
        log.warning("robot %d killed (its core stops; its liveliness token is withdrawn)", rid)

    def _now_ns(self) -> int:
        return int(asyncio.get_running_loop().time() * 1e9)

    async def run(self, steps: int | None = None) -> None:
        """Serve until every local robot finished ``steps`` steps (or :meth:`stop`)."""
        while not self._stop.is_set():
            if steps is not None and all(self.stats.steps_done.get(r, -1) >= steps - 1 for r in self.cores):
                return
            timeout = None
            if self._deadline:  # round up: a float clock must not wake a hair before the deadline
                timeout = max(0.0, (min(self._deadline.values()) - self._now_ns()) / 1e9) + _CLOCK_SLACK_S
            try:
                kind, sample = await asyncio.wait_for(self._inbox.get(), timeout)
            except TimeoutError:
                kind, sample = "", None
            t0 = time.perf_counter()
            self._busy = True
            if sample is not None:
                cpu0 = time.thread_time()
                if kind:
                    self._route(kind, sample)
                while not self._inbox.empty():
                    k2, s2 = self._inbox.get_nowait()
                    if k2:
                        self._route(k2, s2)
                self.stats.decode_cpu_s += time.thread_time() - cpu0
            for rid, dl in list(self._deadline.items()):
                if rid in self._deadline and dl <= self._now_ns() + _CLOCK_SLACK_NS:
                    del self._deadline[rid]
                    await self._feed(rid, core.Tick(max(dl, self._now_ns())))
            await self._flush()
            self._busy = False
            self.stats.busy_s += time.perf_counter() - t0

    # --------------------------------------------------------------------------------- receiving
    def _route(self, kind: str, sample: Sample) -> None:
        self.stats.received += 1
        if kind == "radio":
            self._route_radio(sample)
            return
        if kind == "pose":
            self._route_pose(sample)
            return
        rid = keyexpr.parse_rid(sample.key, kind)  # type: ignore[arg-type]
        if rid is None:
            self.drops.drop(sample.key, "bad_key")
            return
        if kind == "obs" and rid not in self.cores:
            return  # another process's robot: not even decoded
        try:
            envelope = codec.unpack(sample.payload)
            if kind != "obs":
                step = codec.wire_step(envelope)
                if step is not None and not self._wanted(rid, step, kind):
                    return  # no robot here can use it (its step is over, or not a partner): skip the validation
            msg = codec.decode_wire(envelope, _EXPECTED[kind], key_rid=rid)
        except codec.DecodeError as exc:
            self.drops.drop(sample.key, exc.reason, str(exc))
            return
        if isinstance(msg, wire.Observation):
            self._route_obs(sample.key, rid, msg)
            return
        rnd = 0
        if isinstance(msg, wire.Beacon):
            ev: core.Event = conv.beacon_from_wire(msg)
        elif isinstance(msg, wire.TreeMsg):
            ev, rnd = conv.tree_from_wire(msg), msg.round
        else:
            assert isinstance(msg, wire.AdmmMsg)
            try:
                ev, rnd = conv.admm_from_wire(msg), msg.round
            except conv.BadPhase:
                self.drops.drop(sample.key, "bad_phase", msg.phase)
                return
        self.channel.offer(kind, rid, msg.step, rnd, ev, self._local)  # type: ignore[arg-type]

    def _route_radio(self, sample: Sample) -> None:
        """The sim's radio of a step, for the channel. Only steps up to ``_STEP_WINDOW`` ahead of the most
        advanced local robot: a radio of a far-future step would make the channel forget the current ones."""
        ahead = max((k for c in self.cores.values() if (k := c.step) is not None), default=0) + _STEP_WINDOW
        try:
            msg = codec.decode(sample.payload, wire.Radio, step_window=(0, ahead))
        except codec.DecodeError as exc:
            self.drops.drop(sample.key, exc.reason, str(exc))
            return
        self.channel.on_radio(msg.step, msg.alive, msg.links)

    def _route_obs(self, key: str, rid: int, msg: wire.Observation) -> None:
        if self._step_ok(key, rid, msg.step):
            self._pending.append((rid, conv.obs_from_wire(msg)))

    def _step_ok(self, key: str, rid: int, step: int) -> bool:
        """May robot ``rid`` take a measurement of ``step`` now (see the module docstring)?"""
        cur = self.cores[rid].step
        if cur is not None and not cur <= step <= cur + _STEP_WINDOW and not self._rejoin(rid, cur, step):
            self.drops.drop(key, "stale_step", f"step {step}, robot at {cur}")
            return False  # an old or far-future measurement never rewinds or hijacks a robot's step
        self._last_input_s[rid] = asyncio.get_running_loop().time()
        self.channel.advance(step)
        return True

    def _route_pose(self, sample: Sample) -> None:
        """A robot's own localization (no sim). A pose that fails validation (not finite, covariance not PSD,
        another robot's id, ...) is a counted drop; if its step can still be read, the robot runs that step on
        its last estimate carried forward and inflated (``ObsIn`` without a measurement), never on the bad one."""
        rid = self._pose_rid.get(sample.key)
        io = self.robot_io
        if rid is None or rid not in self.cores or io is None:
            self.drops.drop(sample.key, "bad_key")
            return
        x: NDArray[np.float64] | None = None
        cov: NDArray[np.float64] | None = None
        try:
            msg = codec.decode(sample.payload, wire.Pose)
            if msg.rid != rid:
                raise codec.DecodeError("sender_mismatch", f"pose key of robot {rid}, payload says {msg.rid}")
            step, x, cov = msg.step, np.asarray(msg.x_hat), np.asarray(msg.cov)
        except codec.DecodeError as exc:
            self.drops.drop(sample.key, exc.reason, str(exc))
            peeked = codec.peek_step(sample.payload)
            if peeked is None:
                return
            step, x, cov = peeked, None, None
        if self._step_ok(sample.key, rid, step):
            self._pending.append((rid, core.ObsIn(step, x, cov, io.target(rid, step))))

    def _rejoin(self, rid: int, cur: int, step: int) -> bool:
        """May robot ``rid`` (at step ``cur``) jump to ``step``, beyond its window? Only forward, and only if it
        has been cut off for ``resync_after_s`` (or already jumps to exactly that step)."""
        if step <= cur:
            return False
        if self._resync.get(rid) == step:
            return True
        now = asyncio.get_running_loop().time()
        if now - self._last_input_s.get(rid, now) < self.resync_after_s:
            return False
        self._resync[rid] = step
        self.stats.resyncs += 1
        log.warning("robot %d rejoins at step %d (it was at step %d and heard nothing for %.1f s)", rid, step,
                    cur, now - self._last_input_s.get(rid, now))
        return True

    def _wanted(self, sender: int, step: int, kind: str) -> bool:
        """Could any local robot use a ``step`` ``kind`` message of ``sender``? Not if its step is over for
        every one of them, or every one at that step has its partners of that phase fixed without the sender.
        The channel asks only the local robots it could deliver the message to (once the step's radio is in,
        those linked to the sender): O(degree) per message, not O(robots here)."""
        def wants(r: int) -> bool:
            cur = self.cores[r].step
            return cur is None or cur < step <= cur + _STEP_WINDOW or (step == cur and not self.cores[r].ignores(
                kind, sender, step))
        return self.channel.any_receiver(sender, step, self._local, wants)

    async def _flush(self) -> None:
        """Hand each robot everything that arrived for it, as one batch (in arrival order); then close the
        rounds the channel will deliver nothing more of, and repeat while that gives the robots more to do."""
        touched: set[int] = set()
        while True:
            while self._pending:
                pend, self._pending = self._pending, []
                batches: dict[int, list[core.Event]] = defaultdict(list)
                for rid, ev in pend:
                    batches[rid].append(ev)
                now = self._now_ns()
                for rid in sorted(batches):
                    if rid in self.cores:  # not killed meanwhile
                        await self._turn(rid, batches[rid], now)
                        touched.add(rid)
            if not self.channel.close_rounds:
                return
            # only robots whose state changed, or for which the channel learnt something, can have a round to close
            look, touched = touched | self.channel.dirty, set()
            self.channel.dirty.clear()
            for rid in sorted(look):
                c = self.cores.get(rid)
                cur = None if c is None else c.step
                if c is None or cur is None or not (c.phase == "beacon" or self.channel.may_close(cur)):
                    continue
                a = c.awaiting()
                if a is None:
                    continue
                tag = (a.step, a.phase, a.round)
                if self._closed_sent.get(rid) != tag and self.channel.round_over(rid, a):
                    self._closed_sent[rid] = tag
                    self.channel.stats.rounds_closed += 1
                    self._pending.append((rid, core.RoundClosed(a.step, a.phase, a.round)))
            if not self._pending:
                return

    async def _feed(self, rid: int, ev: core.Event) -> None:
        await self._turn(rid, [ev], self._now_ns())

    async def _turn(self, rid: int, events: list[core.Event], now_ns: int) -> None:
        """One core's turn: step it, then send what it produced."""
        effects, cpu0 = self._handle(rid, events, now_ns)
        await self._execute(rid, effects)
        self.stats.encode_cpu_s += time.thread_time() - cpu0

    def _handle(self, rid: int, events: list[core.Event], now_ns: int) -> tuple[list[core.Effect], float]:
        """Step one core, accounting its compute time and phase changes (timing diagnostics); returns the
        effects and the thread CPU clock when the core returned."""
        c = self.cores[rid]
        t0, cpu0 = time.perf_counter(), time.thread_time()
        effects = c.handle_many(events, now_ns)  # runs every round the batch completes (AgentCore._advance)
        cpu1 = time.thread_time()
        step = -1 if (cur := c.step) is None else cur
        clock = self._clocks[rid]
        if step != clock.step:
            self._clocks[rid] = clock = _StepClock(step=step, phase=c.phase, since=t0)
        elif c.phase != clock.phase:
            clock.phase_s[clock.phase] += t0 - clock.since
            clock.phase, clock.since = c.phase, t0
        clock.compute_s += cpu1 - cpu0
        self.stats.core_cpu_s += cpu1 - cpu0
        return effects, cpu1

    # ----------------------------------------------------------------------------------- sending
    async def _execute(self, rid: int, effects: list[core.Effect]) -> None:
        for eff in effects:
            if rid not in self.cores:
                return  # killed while its effects were going out
            if isinstance(eff, core.WakeAt):
                self._deadline[rid] = eff.now_ns
            elif isinstance(eff, core.SendCommand):
                self._deadline.pop(rid, None)
                edges = self.cores[rid].enforced_tree()
                self.stats.published_by[rid] += 1
                msg: wire.Message = conv.command_to_wire(rid, eff, edges, self._host_diag(rid))
                await self._publish(self._cmd_key(rid), msg)
                self.stats.steps_done[rid] = eff.step
                self.stats.published += 1
            else:  # PublishBeacon | PublishTree | PublishAdmm
                if isinstance(eff, core.PublishBeacon):
                    msg, key = conv.beacon_to_wire(rid, eff.body), keyexpr.beacon(self.ns, rid)
                elif isinstance(eff, core.PublishTree):
                    msg, key = conv.tree_to_wire(eff.step, eff.body), keyexpr.tree(self.ns, rid)
                else:
                    msg, key = conv.admm_to_wire(eff.step, eff.body), keyexpr.admm(self.ns, rid)
                await self._publish(key, msg)
                self.stats.published += 1
                self.stats.published_by[rid] += 1

    def _cmd_key(self, rid: int) -> str:
        return keyexpr.cmd(self.ns, rid) if self.robot_io is None else self.robot_io.cmd_key(rid)

    async def _publish(self, key: str, msg: wire.Message) -> None:
        await self.transport.publish(key, codec.encode(msg), QoS.PROTOCOL)

    def _host_diag(self, rid: int) -> dict[str, float]:
        """What the shell adds to robot ``rid``'s command diagnostics: its timings and counters."""
        clock = self._clocks[rid]
        diag = {**clock.diag(time.perf_counter()), "host_published": float(self.stats.published_by[rid])}
        if rid == self._lead:
            diag["host_bad_dropped"] = float(self.drops.total)
            diag.update({DROP_DIAG_PREFIX + reason: float(n) for reason, n in self.drops.counts().items()})
            ch = self.channel.stats
            diag["host_fault_dropped"] = float(ch.fault_dropped)
            diag.update(host_channel_offered=float(ch.offered), host_rounds_closed=float(ch.rounds_closed))
            diag.update(_memory_mb())
            diag.update(host_busy_s=self.stats.busy_s, host_decode_cpu_s=self.stats.decode_cpu_s,
                        host_encode_cpu_s=self.stats.encode_cpu_s, host_core_cpu_s=self.stats.core_cpu_s,
                        host_cpu_s=time.process_time())
        return diag


def _undeclare(tok: object) -> None:
    undeclare = getattr(tok, "undeclare", None)
    if callable(undeclare):
        undeclare()


def _memory_mb() -> dict[str, float]:
    """This process's peak RSS and its current private (anonymous) RSS in MB. The peak counts every mapped
    page, shared libraries included; the private figure is what the process itself added (Linux /proc)."""
    out = {"host_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    with contextlib.suppress(OSError, ValueError), open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("RssAnon:"):
                out["host_rss_anon_mb"] = int(line.split()[1]) / 1024.0
                break
    return out
