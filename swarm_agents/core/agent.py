"""AgentCore: one robot's whole per-step logic as a pure, sans-IO state machine.

docs/algorithms.md, "One robot's step".

Theory of operation. The shell feeds events to :meth:`AgentCore.handle`, which returns effects (a message to
publish, :class:`PublishBeacon`, :class:`PublishTree` or :class:`PublishAdmm`; the step's command,
:class:`SendCommand`; and the next deadline, :class:`WakeAt`; all in :mod:`agent_events`). The events are
exactly what a real robot has (docs/architecture.md, "What a robot knows"): its own measurement
(:class:`ObsIn`, from the sim or the robot's own localization; ``x_meas=None`` when the step's measurement
was unusable), the messages that reached it (:class:`BeaconIn`, :class:`TreeIn`, :class:`AdmmIn`), liveliness
(:class:`PeerLost`, :class:`PeerFound`), the shell's round closes (:class:`RoundClosed`) and its clock
(:class:`Tick`). Nobody tells the core who is in range or alive: its neighbour table is the set of robots
whose beacon of this step arrived before the beacon round closed. The core never reads a clock or a socket.
One control step runs through four phases:

1. ``beacon``: once the step's measurement is in, estimate (raw or Kalman), compute the nominal control and
   broadcast a beacon; the beacon round ends when the shell closes it (:class:`RoundClosed`), at the round
   deadline (the slot clock), or, with ``AgentTiming.early_close``, once every robot heard in the previous
   step has answered. Graph neighbours = heard robots with measured distance <= R_c.
2. ``tree``: flooding rounds of :mod:`dmst` until this robot and all its neighbours are complete, or the
   round budget is spent; the handshake picks the enforced incident edges (previous tree on fallback).
   With ``cfg.tree_overlap`` only the first round runs here (it tells the robot which
   neighbours heard it); the rest ride in the C-ADMM packets.
3. ``admm``: C-ADMM (:mod:`admm`) over the robot's pair rows (S-LIN with every mutual neighbour, C-BOX with
   enforced tree partners, O-LIN, 8-gon; built by :mod:`agent_rows`); a neighbour that does not list us back
   is handled by the half-split row, one heard recently but not this step (a silent neighbour) and a lost robot
   by a row on our control alone. Rounds end when all live partners' packets arrived, the shell closed the
   round (the channel knows the rest was lost) or the deadline passed. With the tree overlapped, C-ADMM starts
   on the rows of the tree in force while the agreement runs (the previous tree's incident edges, exactly what
   the handshake keeps when the agreement fails), is held from stopping until the agreement ends, and then
   continues on the agreed tree's rows (:meth:`AdmmAgent.rebase`; docs/algorithms.md, "Tree and C-ADMM in
   the same rounds").
4. ``done``: send the command with the step's diagnostics (:class:`~agent_diag.StepDiag`); wait for the next
   observation.

The state is explicit (:mod:`agent_state`): a step's phase is one object per phase holding what that phase
guarantees, and :meth:`StepState.enter` is the one place it changes, checked against the transition table.
``_advance`` dispatches on the phase (``_start_step`` for idle, the beacon round's end, ``_tree_round``,
``_admm_round``), and the method that ends a phase builds the next phase's object (``_start_tree``,
``_start_admm``, ``_admm_done``). Messages of later steps or rounds are buffered; messages of earlier steps are
counted and dropped. In lockstep simulation the shell closes every round from what the channel delivered or
dropped, so no deadline ever fires and the result is a deterministic function of the seed.

AgentCore runs ``dec-lct`` only: every other method fixes its structure centrally and runs in the central
planner (:mod:`central`; the runtime refuses them for agents), so the core has no fixed-structure rules.

Why one module past 400 lines: the phases share the robot's knowledge (neighbours heard, robots lost, the
previous tree, the warm start), its message buffers and the step's clock. The types (:mod:`agent_events`,
:mod:`agent_diag`), the step and its phases (:mod:`agent_state`) and the rows (:mod:`agent_rows`) are out; what
is left is the machine itself, in the order a step runs.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping

import numpy as np
from numpy.typing import NDArray

from . import agent_rows, problem
from .admm import AdmmAgent, AdmmPacket, AdmmWarm
from .agent_diag import EstimateDiag, StepDiag, estimate_diag
from .agent_events import (
    AdmmIn,
    AgentTiming,
    Awaiting,
    BeaconIn,
    BeaconOut,
    Effect,
    Event,
    ObsIn,
    PeerFound,
    PeerLost,
    Publish,
    PublishAdmm,
    PublishBeacon,
    PublishTree,
    RoundClosed,
    RoundPhase,
    SendCommand,
    Tick,
    TreeIn,
    WakeAt,
)
from .agent_state import AdmmPhase, BeaconPhase, DonePhase, IdlePhase, Own, Phase, RowsBase, StepState, TreePhase
from .config import ConfigError, ControlConfig, MethodSpec
from .dmst import NodeRecord, TreeProtocol, TreeRound
from .estimator import Estimator, make_estimator
from .tree import Edge, canonical

__all__ = ["AdmmIn", "AdmmPacket", "AgentCore", "AgentTiming", "Awaiting", "BeaconIn", "BeaconOut", "Effect",
           "EstimateDiag", "Event", "NoEstimate", "ObsIn", "PeerFound", "PeerLost", "Phase", "Publish",
           "PublishAdmm", "PublishBeacon", "PublishTree", "RoundClosed", "RoundPhase", "SendCommand", "StepDiag",
           "Tick", "TreeIn", "WakeAt", "estimate_diag"]

F = NDArray[np.float64]


class NoEstimate(ValueError):
    """The robot has no usable measurement and no earlier estimate to carry forward."""


class AgentCore:
    """One robot. Construct once per run; feed events with :meth:`handle`."""

    def __init__(self, rid: int, group: int, n_robots: int, cfg: ControlConfig, method: str = "dec-lct",
                 timing: AgentTiming | None = None) -> None:
        self.rid = rid
        self.group = group
        self.n = n_robots
        self.cfg = cfg
        self.spec = MethodSpec.for_method(method, cfg)
        if not self.spec.decentralized:
            raise ConfigError(f"method: AgentCore runs dec-lct only; {method} runs in the central planner")
        self.timing = timing or AgentTiming()
        self.estimator: Estimator = make_estimator(cfg.estimator, cfg.dt_s, np.asarray(cfg.actuation_cov))
        self.now_ns = 0
        self._s: StepState | None = None
        self.prev_tree: tuple[Edge, ...] = ()
        self.last_u: F | None = None
        self.last_est: tuple[F, F] | None = None
        self.warm: AdmmWarm | None = None
        self.lost: set[int] = set()
        self.dropped_stale = 0
        self.abandoned = 0
        self.last_beacons: dict[int, BeaconIn] = {}
        self.prev_heard: frozenset[int] = frozenset()
        self.bad_measurements = 0
        self._future: dict[int, list[Event]] = defaultdict(list)
        self._tree_buf: dict[int, dict[int, TreeRound]] = defaultdict(dict)
        self._admm_buf: dict[int, dict[int, AdmmPacket]] = defaultdict(dict)

    # ----------------------------------------------------------------------------------- dispatch
    def handle(self, ev: Event, now_ns: int | None = None) -> list[Effect]:
        """Feed one event (with the shell's current time, if it has one); return the effects."""
        return self.handle_many((ev,), now_ns)

    def handle_many(self, events: Iterable[Event], now_ns: int | None = None) -> list[Effect]:
        """Feed a batch of events that arrived together, then advance once (same result, less work)."""
        if now_ns is not None:
            self.now_ns = max(self.now_ns, now_ns)
        for ev in events:
            self._ingest(ev)
        return self._advance()

    def _ingest(self, ev: Event) -> None:
        if isinstance(ev, Tick):
            self.now_ns = max(self.now_ns, ev.now_ns)
            return
        s = self._s
        if isinstance(ev, PeerLost | PeerFound):
            if isinstance(ev, PeerLost):
                self.lost.add(ev.rid)
            else:
                self.lost.discard(ev.rid)
            if s is not None and isinstance(s.phase, AdmmPhase):
                s.phase.needed = None  # the partners to wait for change
            return
        cur = s.step if s is not None else -1
        if ev.step < cur:
            self.dropped_stale += 1
            return
        if ev.step > cur:
            if isinstance(ev, ObsIn):
                if s is not None and not isinstance(s.phase, DonePhase | IdlePhase):
                    self.abandoned += 1  # the sim moved on (deadline): act on the newest observation
                self._begin(ev)
            else:
                self._future[ev.step].append(ev)
            return
        assert s is not None
        if isinstance(ev, ObsIn):
            return  # the step's measurement is in already
        if isinstance(s.phase, DonePhase):
            if isinstance(ev, BeaconIn):
                self.last_beacons[ev.sender] = ev  # heard, if too late for this step
            else:
                self.dropped_stale += 1
            return
        self._absorb(s, ev)

    def _begin(self, obs: ObsIn) -> None:
        self._s = s = StepState(obs.step, obs, self.cfg.step_round_budget)
        self._tree_buf.clear()
        self._admm_buf.clear()
        for k in [k for k in self._future if k < obs.step]:
            self.dropped_stale += len(self._future.pop(k))
        for p in self._future.pop(obs.step, []):
            self._absorb(s, p)

    def _absorb(self, s: StepState, ev: Event) -> None:
        if isinstance(ev, RoundClosed):
            s.closed.add((ev.phase, ev.round))
        elif isinstance(ev, BeaconIn):
            if ev.sender != self.rid:
                if isinstance(s.phase, IdlePhase | BeaconPhase):  # the neighbour table: in before the round closed
                    s.beacons[ev.sender] = ev
                self.last_beacons[ev.sender] = ev
        elif isinstance(ev, TreeIn):
            self._tree_buf[ev.msg.round][ev.msg.sender] = ev.msg
        elif isinstance(ev, AdmmIn):
            pkt = ev.packet
            self._admm_buf[pkt.round][pkt.sender] = pkt
            if pkt.tree is None or pkt.done:  # (overlapped tree) it sends no tree message from this round on
                first = s.tree_left.get(pkt.sender)
                if first is None or pkt.round < first:
                    s.tree_left[pkt.sender] = pkt.round
            if pkt.done:
                s.finals[pkt.sender] = pkt

    # ------------------------------------------------------------------------------------ phases
    def _advance(self) -> list[Effect]:
        out: list[Effect] = []
        s = self._s
        while s is not None:
            before = _progress(s)
            p = s.phase
            if isinstance(p, IdlePhase):
                out += self._start_step(s)
            elif isinstance(p, BeaconPhase):
                if s.shell_closed("beacon", 0) or self._beacons_in(s) or s.expired(self.now_ns) \
                        or s.over_budget(self.now_ns, 0):  # (only the clock can end the budget here)
                    out += self._start_tree(s, p)
            elif isinstance(p, TreePhase):
                out += self._tree_round(s, p)
            elif isinstance(p, AdmmPhase):
                out += self._admm_round(s, p)
            if _progress(s) == before:
                break  # no phase change and no completed round: wait for input (a finished round may find
                #        the next round's messages already buffered, so progress loops on)
        if s is not None and isinstance(s.phase, BeaconPhase | TreePhase | AdmmPhase):
            out.append(WakeAt(s.deadline_ns if s.budget_ns is None else min(s.deadline_ns, s.budget_ns)))
        return out

    def _arm(self, s: StepState) -> None:
        s.deadline_ns = self.now_ns + self.timing.round_timeout_ns

    def _heard(self, s: StepState) -> list[int]:
        """This step's neighbour table: robots whose beacon arrived before the beacon round closed, sorted."""
        return sorted(j for j in s.beacons if j not in self.lost)

    def _stale(self, s: StepState) -> dict[int, BeaconIn]:
        """Live previous-tree partners not heard this step, with their last beacon (``agent_rows``)."""
        return agent_rows.stale_partners(self.rid, self.prev_tree, self.lost, s.beacons, self.last_beacons)

    def _estimate(self, obs: ObsIn) -> tuple[F, F]:
        """The step's estimate: the estimator's update with the measurement, or, when the step's measurement
        was unusable, the last estimate moved by the last command with its covariance grown by one step of
        possible motion error (alpha * dt per axis, squared)."""
        if obs.x_meas is not None and obs.cov_meas is not None:
            est = self.estimator.update(obs.x_meas, obs.cov_meas, self.last_u)
            return est.x_hat, est.cov
        self.bad_measurements += 1
        if self.last_est is None:
            raise NoEstimate(f"robot {self.rid}: no usable measurement yet")
        x, c = self.last_est
        u = self.last_u if self.last_u is not None else np.zeros(2)
        grow = (self.cfg.alpha_mps * self.cfg.dt_s) ** 2
        return x + self.cfg.dt_s * u, c + grow * np.eye(2)

    # ----------------------------------------------------------------------------------- beacon
    def _start_step(self, s: StepState) -> list[Effect]:
        try:
            x_hat, cov = self._estimate(s.obs)
        except NoEstimate:
            s.enter(DonePhase())  # nothing to act on: no command (the driver's stand-in applies)
            return []
        self.last_est = (x_hat, cov)
        u_nom = problem.nominal_control(x_hat[None, :], s.obs.target[None, :], self.cfg)[0]
        s.enter(BeaconPhase(Own(x_hat, cov, u_nom)))
        if self.timing.step_budget_ns is not None:
            s.budget_ns = self.now_ns + self.timing.step_budget_ns
        self._arm(s)
        beacon = BeaconOut(s.step, x_hat, cov, u_nom, self.group, tuple(e for e in self.prev_tree if self.rid in e))
        return [PublishBeacon(s.step, beacon)] * self.cfg.beacon_copies

    def _beacons_in(self, s: StepState) -> bool:
        """Early close (``AgentTiming.early_close``): every robot heard last step has answered."""
        if not self.timing.early_close:
            return False
        expected = self.prev_heard - self.lost
        return bool(expected) and expected <= s.beacons.keys()

    # ------------------------------------------------------------------------------------- tree
    def _start_tree(self, s: StepState, p: BeaconPhase) -> list[Effect]:
        heard = self._heard(s)
        self.prev_heard = frozenset(heard)
        x, c, u = agent_rows.arrays(self.n, self.rid, p.own, s.beacons)
        nbrs: list[int] = []
        weights: list[float] = []
        if heard:
            pairs = [canonical(self.rid, j) for j in heard]
            close = problem.candidate_edges(x, self.cfg.r_comm_m, pairs)
            w = problem.edge_weights(self.cfg, self.spec, close, x, c, u)
            for e in close:
                nbrs.append(e[0] if e[1] == self.rid else e[1])
            nbrs.sort()
            weights = [w[canonical(self.rid, j)] for j in nbrs]
        record = NodeRecord(self.rid, self.group, tuple(nbrs), tuple(weights))
        live = frozenset(r for r in range(self.n) if r not in self.lost)
        t = TreePhase(p.own, TreeProtocol(self.rid, record, live, self.prev_tree))
        s.enter(t)
        return self._tree_send(s, t)

    def _tree_send(self, s: StepState, t: TreePhase) -> list[Effect]:
        self._arm(s)
        return [PublishTree(s.step, t.proto.outgoing())]

    def _tree_round(self, s: StepState, t: TreePhase) -> list[Effect]:
        proto = t.proto
        if self._tree_over(s, proto):
            return self._start_admm(s, t)
        r = proto.round
        got = dict(self._tree_buf.get(r, {}))
        needed = [j for j in proto.waiting_for() if j not in self.lost]
        if not all(j in got for j in needed) and not s.shell_closed("tree", r) and not s.expired(self.now_ns):
            if s.over_budget(self.now_ns, s.tree_rounds + 2):
                return self._start_admm(s, t)
            return []
        # late messages of earlier rounds still carry records: absorb the newest per sender
        for rr in sorted(k for k in self._tree_buf if k < r):
            for snd, m in self._tree_buf.pop(rr).items():
                got.setdefault(snd, m)
        self._tree_buf.pop(r, None)
        for j in needed:
            t.silent[j] = 0 if j in got else t.silent.get(j, 0) + 1
        proto.on_round(got)
        s.tree_rounds += 1
        if self._tree_over(s, proto, silent=t.silent):
            return self._start_admm(s, t)
        if self.cfg.tree_overlap:  # the rest of the agreement rides in the C-ADMM packets
            return self._start_admm(s, t, tree_live=True)
        return self._tree_send(s, t)

    def _left_tree(self) -> set[int]:
        """Robots that will send no more tree messages this step and have none buffered here: lost peers, and
        those whose C-ADMM packet of this step arrived after all their tree messages were absorbed."""
        unread = {snd for buf in self._tree_buf.values() for snd in buf}
        return ({snd for buf in self._admm_buf.values() for snd in buf} - unread) | self.lost

    def _tree_over(self, s: StepState, proto: TreeProtocol, a: AdmmPhase | None = None,
                   silent: Mapping[int, int] | None = None) -> bool:
        """Done, out of budget, or (after a round deadline fired or the shell closed a tree or C-ADMM round: a
        message was lost) complete and said so, with every neighbour
        still counted as incomplete gone from the protocol (``_left_tree``, or silent for more than
        ``admm_tau_max`` rounds in a row): its final tree message was lost and it sends no other, so the rest of
        the budget would be spent waiting a deadline per round. ``a``: the C-ADMM phase the agreement runs inside
        (overlapped tree). ``silent``: per neighbour, the rounds in a row without its message."""
        if proto.done or s.tree_rounds >= self.cfg.tree_round_budget:
            return True
        if a is not None and a.tree_live:  # tree messages ride in C-ADMM packets: one without, its sender is through
            gone = a.through(s.tree_left) | self.lost
            if all(j in gone for j in proto.neighbours):
                return True  # no neighbour will send another tree message
            return proto.complete and proto.sent_complete and all(j in gone for j in proto.waiting_for())
        if s.over_budget(self.now_ns, s.tree_rounds + 2):
            return True  # (the budget leaves the beacon round and one C-ADMM round for the deadline answer)
        # only once a round deadline has fired this step: tree messages and C-ADMM packets travel on different
        # keys and may arrive in either order, so on a network that loses nothing the robot waits for the
        # tree message, which keeps a lockstep run the same function of the seed over Zenoh and in memory
        if s.timeouts + s.lossy_closes == 0 or not (proto.complete and proto.sent_complete):
            return False
        # A neighbour still in the agreement sends every round, so one silent for more than tau_max rounds has
        # left it (its final message was lost): its C-ADMM packets, the other sign, may never come, since it
        # waits in C-ADMM for this robot's (docs/algorithms.md, "Dec-LCT tree agreement").
        gone = self._left_tree() | {j for j, n in (silent or {}).items() if n > self.cfg.admm_tau_max}
        return all(j in gone for j in proto.waiting_for())

    def _enforced_edges(self, s: StepState, proto: TreeProtocol) -> tuple[Edge, ...]:
        """The handshake: the enforced incident edges (the previous tree's when the agreement found none)."""
        return proto.enforced(heard=self._heard(s) + list(self._stale(s)))

    # ------------------------------------------------------------------------------------- admm
    def _start_admm(self, s: StepState, t: TreePhase, tree_live: bool = False) -> list[Effect]:
        """Build the step's rows and start C-ADMM. ``tree_live``: the tree agreement goes on inside the C-ADMM
        rounds; the rows are those of the tree in force until it ends (``_tree_settle``)."""
        proto, own = t.proto, t.own
        enforced = self._enforced_edges(s, proto)
        x, c, u = agent_rows.arrays(self.n, self.rid, own, s.beacons)
        agent_rows.with_stale(self.cfg, own, s.step, self._stale(s), x, c, u)
        mutual = [j for j in proto.neighbours
                  if (rec := proto.records.get(j)) is not None and self.rid in rec.nbrs and j not in self.lost]
        one_sided = [j for j in proto.neighbours if j not in mutual]
        bodies, n_dead, n_silent = agent_rows.static_bodies(self.cfg, self.rid, s.step, own, s.beacons,
                                                            self.last_beacons, self.lost)
        base = RowsBase(x, c, u, tuple(mutual), tuple(one_sided), bodies)
        local = agent_rows.local_problem(self.cfg, self.spec, self.rid, self.n, self.lost, own, base, enforced)
        stop = proto.diameter() + 2
        # copies start at the partners' nominal controls, or at last step's values where we have them
        values = {j: u[j] for j in local.partners}
        values[self.rid] = own.u_nom
        warm = AdmmWarm(values=values)
        if self.warm is not None:
            values.update({k: v for k, v in self.warm.values.items() if k in values})
            if self.cfg.admm_warm_duals:
                warm = AdmmWarm(values, self.warm.copy_duals, self.warm.own_duals, self.warm.splits)
        agent = AdmmAgent(self.cfg, local, warm, stop_streak=stop, relaxation=self.cfg.admm_relaxation)
        agent.held = tree_live
        a = AdmmPhase(own, proto, agent, base, enforced, pre_rounds=s.tree_rounds, tree_live=tree_live,
                      half_split=len(one_sided), static_bodies=n_dead, silent=n_silent)
        s.enter(a)
        self._arm(s)
        if s.over_budget(self.now_ns, s.tree_rounds + 2):
            a.tree_live = False
            return self._deadline_answer(s, a, {})  # one round left: the shares held now (the half split)
        first = agent.start()
        if first is None:
            a.tree_live = False
            return self._admm_done(s, a)
        a.round = first.round
        return [PublishAdmm(s.step, a.with_tree(first))]

    def _tree_step(self, s: StepState, a: AdmmPhase, packets: dict[int, AdmmPacket],
                   older: list[dict[int, AdmmPacket]]) -> None:
        """One round of the overlapped tree agreement from the tree messages in a C-ADMM round's packets (and,
        for senders missing from it, the newest late one); settles the tree when the agreement ends."""
        msgs = {snd: p.tree for snd, p in packets.items() if p.tree is not None}
        for buf in reversed(older):
            for snd, p in buf.items():
                if p.tree is not None:
                    msgs.setdefault(snd, p.tree)
        a.proto.on_round(msgs)
        s.tree_rounds += 1
        if self._tree_over(s, a.proto, a):
            self._tree_settle(s, a)

    def _tree_settle(self, s: StepState, a: AdmmPhase) -> None:
        """The overlapped agreement ended: C-ADMM goes on over the agreed tree's rows (if they differ from the
        rows it started on) and may stop from now on."""
        agent = a.agent
        a.tree_live = False
        new = self._enforced_edges(s, a.proto)
        if new != a.enforced:
            a.enforced = new
            local = agent_rows.local_problem(self.cfg, self.spec, self.rid, self.n, self.lost, a.own, a.base, new)
            agent.rebase(local, values={j: a.base.u[j] for j in local.partners}, finals=s.finals)
            agent.min_iter = agent.iteration + self.cfg.admm_after_rebase
            a.needed = None
            a.rebased += 1
        agent.set_stop_streak(a.proto.diameter() + 2)
        agent.held = False

    def _admm_round(self, s: StepState, a: AdmmPhase) -> list[Effect]:
        agent = a.agent
        if agent.finished:
            return self._admm_done(s, a)
        r = a.round
        got = self._admm_buf.get(r, {})
        if a.needed is None or a.rebased:
            if a.rebased and s.finals:  # new partners that stopped before we rebased send nothing more
                agent.take_finals(s.finals)
            a.needed = frozenset(agent.waiting_for()) - self.lost
        pre = 1 + a.pre_rounds  # the beacon and the tree rounds before C-ADMM
        if not (a.needed | a.tree_needed(s.tree_left, self.lost)) <= got.keys() and not s.shell_closed("admm", r) \
                and not s.expired(self.now_ns) and not s.over_budget(self.now_ns, pre + r):  # (only the clock, here)
            return []
        if a.tree_live and a.tree_round_taken != r:
            a.tree_round_taken = r
            older = [self._admm_buf.pop(k) for k in sorted(k for k in self._admm_buf if k < r)]
            rebased = a.rebased
            self._tree_step(s, a, got, older)
            if a.rebased != rebased:  # new rows: this round now waits for the new partners' packets too
                return self._admm_round(s, a)
        # a budget spent mid-round stays spent: the check below answers with what came
        a.needed = None
        packets = dict(self._admm_buf.pop(r, {}))
        for k in [k for k in self._admm_buf if k < r]:
            del self._admm_buf[k]
        if s.over_budget(self.now_ns, pre + r + 1):  # beacon, tree, r rounds and the final
            a.tree_live = False
            return self._deadline_answer(s, a, packets)  # this round's gifts count; no further iteration
        nxt = agent.on_round(packets)
        if nxt is not None:
            a.round = nxt.round
            nxt = a.with_tree(nxt)
        self._arm(s)
        if nxt is None or agent.finished:
            a.tree_live = False
            out: list[Effect] = [] if nxt is None else [PublishAdmm(s.step, nxt)]
            return out + self._admm_done(s, a)
        return [PublishAdmm(s.step, nxt)]

    def _deadline_answer(self, s: StepState, a: AdmmPhase, packets: dict[int, AdmmPacket]) -> list[Effect]:
        """Stop C-ADMM now and answer from the shares held (docs/algorithms.md, "The certified answer"); the
        final packet tells the partners (and the channel) that we stopped."""
        final = a.agent.interrupt(packets)
        return ([] if final is None else [PublishAdmm(s.step, final)]) + self._admm_done(s, a)

    # ------------------------------------------------------------------------------------- done
    def _admm_done(self, s: StepState, a: AdmmPhase) -> list[Effect]:
        agent = a.agent
        res = agent.result()
        self.warm = res.warm
        self.prev_tree = a.enforced
        diag = StepDiag(
            admm_iterations=res.iterations, admm_rounds=res.rounds, admm_residual=res.primal_residual_local,
            admm_status=res.status, tree_rounds=s.tree_rounds, tree_rebased=a.rebased,
            gifts_rejected=0 if agent.ledger is None else agent.ledger.rejected,
            step_rounds=1 + a.pre_rounds + res.rounds, tree_fallback=a.proto.tree_status() != "ok",
            tree_edges_incident=len(a.enforced), half_split_partners=len(res.half_split_partners) + a.half_split,
            static_bodies=a.static_bodies, silent_neighbours=a.silent, applied=res.applied,
            deadline_answer=res.interrupted, timeouts=s.timeouts, rounds_closed_by_shell=s.shell_closes,
            bad_measurements=self.bad_measurements, stale_dropped=self.dropped_stale,
            estimate=EstimateDiag.of(a.own.x_hat, a.own.cov))
        s.enter(DonePhase(a))
        self.last_u = np.asarray(res.u, dtype=np.float64)
        return [SendCommand(s.step, self.last_u, a.own.u_nom, diag)]

    # -------------------------------------------------------------------------------- inspection
    def ignores(self, kind: str, sender: int, step: int) -> bool:
        """True when a ``kind`` message ("tree" or "admm") of ``sender`` for ``step`` cannot change anything:
        this robot is at that step and the partners of that phase are fixed without ``sender`` (the tree
        protocol reads its graph neighbours' messages only, C-ADMM its coupled partners' only). A shell may
        skip decoding and delivering such a message; the outcome is the same. Conservative: False whenever
        the partners are not known yet."""
        s = self._s
        if s is None or s.step != step:
            return False
        p = s.phase.after if isinstance(s.phase, DonePhase) else s.phase
        if kind == "admm":
            return isinstance(p, AdmmPhase) and sender not in p.agent.problem.partners \
                and not (p.tree_live and sender in p.proto.own.nbrs)
        if kind == "tree":
            return isinstance(p, TreePhase | AdmmPhase) and sender not in p.proto.own.nbrs
        return False

    def awaiting(self) -> Awaiting | None:
        """The round this robot is in and whom it still waits for, or None when it waits for no round (idle,
        done). The shell closes the round (:class:`RoundClosed`) once the channel will deliver nothing more
        of it."""
        s = self._s
        if s is None:
            return None
        p = s.phase
        if isinstance(p, BeaconPhase):
            return Awaiting(s.step, "beacon", 0, None)
        if isinstance(p, TreePhase):
            r = p.proto.round
            got = self._tree_buf.get(r, {})
            return Awaiting(s.step, "tree", r,
                            frozenset(j for j in p.proto.waiting_for() if j not in self.lost and j not in got))
        if isinstance(p, AdmmPhase) and not p.agent.finished:
            r = p.round
            have = self._admm_buf.get(r, {})
            needed = p.needed if p.needed is not None else frozenset(p.agent.waiting_for()) - self.lost
            needed |= p.tree_needed(s.tree_left, self.lost)
            return Awaiting(s.step, "admm", r, frozenset(j for j in needed if j not in have))
        return None

    @property
    def step(self) -> int | None:
        """The step this robot is in (its newest measurement's), None before the first."""
        return None if self._s is None else self._s.step

    @property
    def phase(self) -> Phase:
        return "idle" if self._s is None else self._s.phase.name

    @property
    def heard(self) -> frozenset[int]:
        """This step's beacons that arrived before the beacon round closed (lost robots included)."""
        return frozenset(() if self._s is None else self._s.beacons)

    @property
    def admm(self) -> AdmmAgent | None:
        """This step's C-ADMM agent, once C-ADMM started (read it, do not drive it)."""
        p = None if self._s is None else self._s.phase
        p = p.after if isinstance(p, DonePhase) else p
        return p.agent if isinstance(p, AdmmPhase) else None

    def enforced_tree(self) -> tuple[Edge, ...]:
        return self.prev_tree


def _progress(s: StepState) -> tuple[Phase, int, int]:
    """What changes when a step makes progress: its phase, its tree rounds, its C-ADMM round."""
    p = s.phase
    return p.name, s.tree_rounds, p.round if isinstance(p, AdmmPhase) else 0
