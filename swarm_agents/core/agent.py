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
   enforced tree partners, O-LIN, 8-gon); a neighbour that does not list us back is handled by the
   half-split row, one heard recently but not this step (a silent neighbour) and a lost robot by a row on
   our control alone. Rounds end when all live partners' packets arrived, the shell closed the round (the
   channel knows the rest was lost) or the deadline passed. With the tree overlapped, C-ADMM starts on the
   rows of the tree in force while the agreement runs (the previous tree's incident edges, exactly what the
   handshake keeps when the agreement fails), is held from stopping until the agreement ends, and then
   continues on the agreed tree's rows (:meth:`AdmmAgent.rebase`; docs/algorithms.md, "Tree and C-ADMM in
   the same rounds").
4. ``done``: send the command with the step's diagnostics (:class:`~agent_diag.StepDiag`); wait for the next
   observation.

Messages of later steps or rounds are buffered; messages of earlier steps are counted and dropped. In
lockstep simulation the shell closes every round from what the channel delivered or dropped, so no deadline
ever fires and the result is a deterministic function of the seed.

AgentCore runs ``dec-lct`` only: every other method fixes its structure centrally and runs in the central
planner (:mod:`central`; the runtime refuses them for agents), so the core has no fixed-structure rules.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from . import ownrows, problem
from .admm import AdmmAgent, AdmmPacket, AdmmWarm, LocalProblem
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
from .config import ConfigError, ControlConfig, MethodSpec
from .dmst import NodeRecord, TreeProtocol, TreeRound
from .estimator import Estimator, make_estimator
from .tree import Edge, canonical

__all__ = ["AdmmIn", "AdmmPacket", "AgentCore", "AgentTiming", "Awaiting", "BeaconIn", "BeaconOut", "Effect",
           "EstimateDiag", "Event", "NoEstimate", "ObsIn", "PeerFound", "PeerLost", "Phase", "Publish",
           "PublishAdmm", "PublishBeacon", "PublishTree", "RoundClosed", "RoundPhase", "SendCommand", "StepDiag",
           "Tick", "TreeIn", "WakeAt", "estimate_diag"]

F = NDArray[np.float64]
Phase = Literal["idle", "beacon", "tree", "admm", "done"]


class NoEstimate(ValueError):
    """The robot has no usable measurement and no earlier estimate to carry forward."""


@dataclass(frozen=True)
class _RowsBase:
    """What a step's rows are built from besides the tree: fixed when C-ADMM starts, so the rows rebuilt when
    the overlapped agreement ends differ from the first ones only in the tree's connectivity rows."""

    x: F
    c: F
    u: F
    mutual: tuple[int, ...]
    one_sided: tuple[int, ...]
    bodies: dict[int, tuple[F, F, float]]


@dataclass
class _StepState:
    step: int
    obs: ObsIn | None = None
    phase: Phase = "idle"
    deadline_ns: int = 0
    budget_ns: int | None = None  # real-time end of the step's budget (AgentTiming.step_budget_ns)
    out_of_budget: bool = False
    x_hat: F | None = None
    cov: F | None = None
    u_nom: F | None = None
    beacons: dict[int, BeaconIn] = field(default_factory=dict)
    tree: TreeProtocol | None = None
    tree_rounds: int = 0
    enforced: tuple[Edge, ...] = ()
    admm: AdmmAgent | None = None
    admm_round: int = 0
    admm_needed: frozenset[int] | None = None
    pre_admm_rounds: int = 0  # message rounds before C-ADMM's first (the beacon's excluded)
    tree_live: bool = False  # the tree agreement runs inside the C-ADMM rounds (cfg.tree_overlap)
    tree_left: dict[int, int] = field(default_factory=dict)  # sender -> first round of a C-ADMM packet without tree
    tree_round_taken: int = -1  # (overlapped tree) the C-ADMM round whose tree messages were absorbed last
    rows_base: _RowsBase | None = None
    rebased: int = 0
    finals: dict[int, AdmmPacket] = field(default_factory=dict)  # C-ADMM final packets received, by sender
    timeouts: int = 0
    closed: set[tuple[RoundPhase, int]] = field(default_factory=set)
    shell_closes: int = 0
    lossy_closes: int = 0
    half_split: int = 0
    static_bodies: int = 0
    silent: int = 0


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
        self.s: _StepState | None = None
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
        if isinstance(ev, PeerLost | PeerFound):
            if isinstance(ev, PeerLost):
                self.lost.add(ev.rid)
            else:
                self.lost.discard(ev.rid)
            if self.s is not None:
                self.s.admm_needed = None
            return
        cur = self.s.step if self.s is not None else -1
        if ev.step < cur:
            self.dropped_stale += 1
            return
        if ev.step > cur:
            if isinstance(ev, ObsIn):
                if self.s is not None and self.s.phase not in ("done", "idle"):
                    self.abandoned += 1  # the sim moved on (deadline): act on the newest observation
                self._begin(ev.step)
                self._absorb(ev)
            else:
                self._future[ev.step].append(ev)
            return
        assert self.s is not None
        if self.s.phase == "done" and not isinstance(ev, ObsIn):
            if isinstance(ev, BeaconIn):
                self.last_beacons[ev.sender] = ev  # heard, if too late for this step
            else:
                self.dropped_stale += 1
            return
        self._absorb(ev)

    def _begin(self, step: int) -> None:
        self.s = _StepState(step)
        self._tree_buf.clear()
        self._admm_buf.clear()
        for k in [k for k in self._future if k < step]:
            self.dropped_stale += len(self._future.pop(k))
        for p in self._future.pop(step, []):
            self._absorb(p)

    def _absorb(self, ev: Event) -> None:
        s = self.s
        assert s is not None
        if isinstance(ev, ObsIn):
            if s.obs is None:
                s.obs = ev
        elif isinstance(ev, RoundClosed):
            s.closed.add((ev.phase, ev.round))
        elif isinstance(ev, BeaconIn):
            if ev.sender != self.rid:
                if s.phase in ("idle", "beacon"):  # the neighbour table: beacons in before the round closed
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
        s = self.s
        while s is not None:
            before = (s.phase, s.tree_rounds, s.admm_round)
            if s.phase == "idle":
                if s.obs is not None:
                    out += self._start_step(s)
            elif s.phase == "beacon":
                if self._shell_closed(s, "beacon", 0) or self._beacons_in(s) or self._expired(s) \
                        or self._over_budget(s, 0):  # (only the clock can end the budget here)
                    out += self._start_tree(s)
            elif s.phase == "tree":
                out += self._tree_round(s)
            elif s.phase == "admm":
                out += self._admm_round(s)
            if (s.phase, s.tree_rounds, s.admm_round) == before:
                break  # no phase change and no completed round: wait for input (a finished round may find
                #        the next round's messages already buffered, so progress loops on)
        if s is not None and s.phase in ("beacon", "tree", "admm"):
            out.append(WakeAt(s.deadline_ns if s.budget_ns is None else min(s.deadline_ns, s.budget_ns)))
        return out

    def _over_budget(self, s: _StepState, rounds: int) -> bool:
        """The step's budget is spent: stopping now would use ``rounds`` message rounds in all (the final C-ADMM
        packet included) and that reaches ``cfg.step_round_budget`` (lockstep), or the real-time budget passed.
        Once spent it stays spent for the step."""
        if not s.out_of_budget:
            r = self.cfg.step_round_budget
            s.out_of_budget = (r > 0 and rounds >= r) or (s.budget_ns is not None and self.now_ns >= s.budget_ns)
        return s.out_of_budget

    def _expired(self, s: _StepState) -> bool:
        if self.now_ns >= s.deadline_ns:
            s.timeouts += 1
            return True
        return False

    def _shell_closed(self, s: _StepState, phase: RoundPhase, rnd: int) -> bool:
        if (phase, rnd) in s.closed:
            s.shell_closes += 1
            if phase != "beacon":  # in lockstep the shell closes every beacon round; a tree or C-ADMM close
                s.lossy_closes += 1  # means something the robot waited for will not come
            return True
        return False

    def _arm(self, s: _StepState) -> None:
        s.deadline_ns = self.now_ns + self.timing.round_timeout_ns

    def _heard(self, s: _StepState) -> list[int]:
        """This step's neighbour table: robots whose beacon arrived before the beacon round closed, sorted."""
        return sorted(j for j in s.beacons if j not in self.lost)

    def _estimate(self, s: _StepState) -> tuple[F, F]:
        """The step's estimate: the estimator's update with the measurement, or, when the step's measurement
        was unusable, the last estimate moved by the last command with its covariance grown by one step of
        possible motion error (alpha * dt per axis, squared)."""
        assert s.obs is not None
        if s.obs.x_meas is not None and s.obs.cov_meas is not None:
            est = self.estimator.update(s.obs.x_meas, s.obs.cov_meas, self.last_u)
            return est.x_hat, est.cov
        self.bad_measurements += 1
        if self.last_est is None:
            raise NoEstimate(f"robot {self.rid}: no usable measurement yet")
        x, c = self.last_est
        u = self.last_u if self.last_u is not None else np.zeros(2)
        grow = (self.cfg.alpha_mps * self.cfg.dt_s) ** 2
        return x + self.cfg.dt_s * u, c + grow * np.eye(2)

    def _start_step(self, s: _StepState) -> list[Effect]:
        assert s.obs is not None
        try:
            s.x_hat, s.cov = self._estimate(s)
        except NoEstimate:
            s.phase = "done"  # nothing to act on: no command (the driver's stand-in applies)
            return []
        self.last_est = (s.x_hat, s.cov)
        s.u_nom = problem.nominal_control(s.x_hat[None, :], s.obs.target[None, :], self.cfg)[0]
        s.phase = "beacon"
        if self.timing.step_budget_ns is not None:
            s.budget_ns = self.now_ns + self.timing.step_budget_ns
        self._arm(s)
        beacon = BeaconOut(s.step, s.x_hat, s.cov, s.u_nom, self.group,
                           tuple(e for e in self.prev_tree if self.rid in e))
        return [PublishBeacon(s.step, beacon)] * self.cfg.beacon_copies

    def _beacons_in(self, s: _StepState) -> bool:
        """Early close (``AgentTiming.early_close``): every robot heard last step has answered."""
        if not self.timing.early_close:
            return False
        expected = self.prev_heard - self.lost
        return bool(expected) and expected <= s.beacons.keys()

    def _arrays(self, s: _StepState) -> tuple[F, F, F]:
        """Swarm-indexed arrays holding what this robot knows (own estimate and neighbours' beacons)."""
        x = np.full((self.n, 2), np.nan)
        c = np.full((self.n, 2, 2), np.nan)
        u = np.full((self.n, 2), np.nan)
        assert s.x_hat is not None and s.cov is not None and s.u_nom is not None
        x[self.rid], c[self.rid], u[self.rid] = s.x_hat, s.cov, s.u_nom
        for j, b in s.beacons.items():
            x[j], c[j], u[j] = b.x_hat, b.cov, b.u_nom
        return x, c, u

    def _stale_partners(self, s: _StepState) -> dict[int, BeaconIn]:
        """Live previous-tree partners whose beacon did not arrive this step: their last beacon (docs/architecture.md,
        "What a robot knows": keep the edge's rows at the last received values, inflated by the possible motion)."""
        prev = {e[0] if e[1] == self.rid else e[1] for e in self.prev_tree if self.rid in e}
        return {j: self.last_beacons[j] for j in sorted(prev - self.lost)
                if j not in s.beacons and j in self.last_beacons}

    def _with_stale(self, s: _StepState, x: F, c: F, u: F) -> None:
        assert s.x_hat is not None
        for j, b in self._stale_partners(s).items():
            d = b.x_hat - s.x_hat
            nrm = float(np.hypot(d[0], d[1]))
            grow = self.cfg.alpha_mps * self.cfg.dt_s * (s.step - b.step)
            x[j] = b.x_hat + (d / nrm * grow if nrm > 0 else 0.0)
            c[j], u[j] = b.cov, b.u_nom

    def _start_tree(self, s: _StepState) -> list[Effect]:
        assert s.obs is not None
        heard = self._heard(s)
        self.prev_heard = frozenset(heard)
        x, c, u = self._arrays(s)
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
        s.tree = TreeProtocol(self.rid, record, live, self.prev_tree)
        s.phase = "tree"
        return self._tree_send(s)

    def _tree_send(self, s: _StepState) -> list[Effect]:
        assert s.tree is not None
        self._arm(s)
        return [PublishTree(s.step, s.tree.outgoing())]

    def _tree_round(self, s: _StepState) -> list[Effect]:
        proto = s.tree
        assert proto is not None
        if self._tree_over(s):
            return self._start_admm(s)
        r = proto.round
        got = {k: v for k, v in self._tree_buf.get(r, {}).items()}
        needed = [j for j in proto.waiting_for() if j not in self.lost]
        if not all(j in got for j in needed) and not self._shell_closed(s, "tree", r) and not self._expired(s):
            if self._over_budget(s, s.tree_rounds + 2):
                return self._start_admm(s)
            return []
        # late messages of earlier rounds still carry records: absorb the newest per sender
        for rr in sorted(k for k in self._tree_buf if k < r):
            for snd, m in self._tree_buf.pop(rr).items():
                got.setdefault(snd, m)
        self._tree_buf.pop(r, None)
        proto.on_round(got)
        s.tree_rounds += 1
        if self._tree_over(s):
            return self._start_admm(s)
        if self.cfg.tree_overlap:  # the rest of the agreement rides in the C-ADMM packets
            return self._start_admm(s, tree_live=True)
        return self._tree_send(s)

    def _left_tree(self) -> set[int]:
        """Robots that will send no more tree messages this step and have none buffered here: lost peers, and
        those whose C-ADMM packet of this step arrived after all their tree messages were absorbed."""
        unread = {snd for buf in self._tree_buf.values() for snd in buf}
        return ({snd for buf in self._admm_buf.values() for snd in buf} - unread) | self.lost

    def _tree_over(self, s: _StepState) -> bool:
        """Done, out of budget, or (after a round deadline fired or the shell closed a tree or C-ADMM round: a
        message was lost) complete and said so, with every neighbour
        still counted as incomplete gone from the protocol (``_left_tree``): its final tree message was lost
        and it sends no other, so the rest of the budget would be spent waiting a deadline per round."""
        proto = s.tree
        assert proto is not None
        if proto.done or s.tree_rounds >= self.cfg.tree_round_budget:
            return True
        if s.tree_live:  # tree messages ride in C-ADMM packets: a packet without one says its sender is through
            gone = self._through(s) | self.lost
            if all(j in gone for j in proto.neighbours):
                return True  # no neighbour will send another tree message
            return proto.complete and proto.sent_complete and all(j in gone for j in proto.waiting_for())
        if self._over_budget(s, s.tree_rounds + 2):
            return True  # (the budget leaves the beacon round and one C-ADMM round for the deadline answer)
        # only once a round deadline has fired this step: tree messages and C-ADMM packets travel on different
        # keys and may arrive in either order, so on a network that loses nothing the robot waits for the
        # tree message, which keeps a lockstep run the same function of the seed over Zenoh and in memory
        if s.timeouts + s.lossy_closes == 0 or not (proto.complete and proto.sent_complete):
            return False
        gone = self._left_tree()
        return all(j in gone for j in proto.waiting_for())

    def _enforced_edges(self, s: _StepState) -> tuple[Edge, ...]:
        """The handshake: the enforced incident edges (the previous tree's when the agreement found none)."""
        proto = s.tree
        assert proto is not None
        return proto.enforced(heard=self._heard(s) + list(self._stale_partners(s)))

    def _start_admm(self, s: _StepState, tree_live: bool = False) -> list[Effect]:
        """Build the step's rows and start C-ADMM. ``tree_live``: the tree agreement goes on inside the C-ADMM
        rounds; the rows are those of the tree in force until it ends (``_tree_settle``)."""
        proto = s.tree
        assert proto is not None and s.u_nom is not None
        s.enforced = self._enforced_edges(s)
        x, c, u = self._arrays(s)
        self._with_stale(s, x, c, u)
        mutual = [j for j in proto.neighbours
                  if (rec := proto.records.get(j)) is not None and self.rid in rec.nbrs and j not in self.lost]
        one_sided = [j for j in proto.neighbours if j not in mutual]
        s.half_split += len(one_sided)
        s.rows_base = _RowsBase(x, c, u, tuple(mutual), tuple(one_sided), self._static_bodies(s))
        local = self._local_problem(s, s.enforced)
        stop = proto.diameter() + 2
        # copies start at the partners' nominal controls, or at last step's values where we have them
        values = {j: u[j] for j in local.partners}
        values[self.rid] = s.u_nom
        warm = AdmmWarm(values=values)
        if self.warm is not None:
            values.update({k: v for k, v in self.warm.values.items() if k in values})
            if self.cfg.admm_warm_duals:
                warm = AdmmWarm(values, self.warm.copy_duals, self.warm.own_duals, self.warm.splits)
        s.admm = AdmmAgent(self.cfg, local, warm, stop_streak=stop, relaxation=self.cfg.admm_relaxation)
        for j in self._stale_partners(s):  # not heard this step: no packet of theirs to wait for
            if j in local.partners:
                s.admm.split_half(j)
        s.admm.held = s.tree_live = tree_live
        s.phase = "admm"
        s.admm_round = 0
        s.pre_admm_rounds = s.tree_rounds
        self._arm(s)
        if self._over_budget(s, s.tree_rounds + 2):
            s.tree_live = False
            return self._deadline_answer(s, {})  # one round left: the shares held now (the half split)
        first = s.admm.start()
        if first is None:
            s.tree_live = False
            return self._admm_done(s)
        s.admm_round = first.round
        return [PublishAdmm(s.step, self._with_tree(s, first))]

    def _local_problem(self, s: _StepState, enforced: tuple[Edge, ...]) -> LocalProblem:
        """The robot's rows for this step with ``enforced`` as its tree edges (everything else from
        ``s.rows_base``)."""
        b = s.rows_base
        assert b is not None and s.u_nom is not None
        tree_partners = [e[0] if e[1] == self.rid else e[1] for e in enforced]
        tree_partners = [j for j in tree_partners if not np.isnan(b.x[j, 0]) and j not in self.lost]
        conn = [canonical(self.rid, j) for j in sorted(tree_partners)]
        safety = [canonical(self.rid, j) for j in sorted(b.mutual)]
        rows = problem.build_rows(self.cfg, self.spec, b.x, b.c, safety, conn, robots=[self.rid], u_nom=b.u)
        rows = self._with_half_split(rows, b.x, b.c, list(b.one_sided))
        if b.bodies:
            assert s.x_hat is not None and s.cov is not None
            rows = ownrows.with_bodies(self.cfg, self.spec, self.rid, self.n, rows, s.x_hat, s.cov, b.bodies)
        return LocalProblem.from_rows(self.rid, rows, s.u_nom)

    def _with_tree(self, s: _StepState, pkt: AdmmPacket) -> AdmmPacket:
        """``pkt`` with this round's tree message, while the agreement runs inside the C-ADMM rounds."""
        if not s.tree_live or pkt.done:
            return pkt
        assert s.tree is not None
        return dataclasses.replace(pkt, tree=s.tree.outgoing())

    def _tree_needed(self, s: _StepState) -> frozenset[int]:
        """Senders whose message of the current round the overlapped tree agreement still waits for."""
        if not s.tree_live or s.tree is None:
            return frozenset()
        through = self._through(s)
        return frozenset(j for j in s.tree.waiting_for() if j not in self.lost and j not in through)

    def _through(self, s: _StepState) -> set[int]:
        """Senders known, from their packets of rounds up to the current one, to send no more tree messages.
        Only those rounds count: a sender that runs ahead of us must not change what this round waits for,
        or the outcome would depend on arrival times (lockstep runs must equal over Zenoh and in memory)."""
        r = s.admm_round
        return {j for j, first in s.tree_left.items() if first <= r}

    def _tree_step(self, s: _StepState, packets: dict[int, AdmmPacket], older: list[dict[int, AdmmPacket]]) -> None:
        """One round of the overlapped tree agreement from the tree messages in a C-ADMM round's packets (and,
        for senders missing from it, the newest late one); settles the tree when the agreement ends."""
        proto = s.tree
        assert proto is not None
        msgs = {snd: p.tree for snd, p in packets.items() if p.tree is not None}
        for buf in reversed(older):
            for snd, p in buf.items():
                if p.tree is not None:
                    msgs.setdefault(snd, p.tree)
        proto.on_round(msgs)
        s.tree_rounds += 1
        if self._tree_over(s):
            self._tree_settle(s)

    def _tree_settle(self, s: _StepState) -> None:
        """The overlapped agreement ended: C-ADMM goes on over the agreed tree's rows (if they differ from the
        rows it started on) and may stop from now on."""
        agent = s.admm
        assert agent is not None and s.tree is not None and s.rows_base is not None
        s.tree_live = False
        new = self._enforced_edges(s)
        if new != s.enforced:
            s.enforced = new
            local = self._local_problem(s, new)
            agent.rebase(local, values={j: s.rows_base.u[j] for j in local.partners}, finals=s.finals)
            agent.min_iter = agent.iteration + self.cfg.admm_after_rebase
            s.admm_needed = None
            s.rebased += 1
        agent.set_stop_streak(s.tree.diameter() + 2)
        agent.held = False

    def _with_half_split(self, rows: problem.RowSet, x: F, c: F, one_sided: list[int]) -> problem.RowSet:
        """Neighbours that did not hear us: their safety rows enter as our half of the split (3.5)."""
        return ownrows.with_own_share(self.cfg, self.spec, self.rid, rows, x, c, sorted(one_sided), theta=0.5)

    def _dead_bodies(self, s: _StepState) -> dict[int, BeaconIn]:
        """Robots lost by liveliness whose last beacon puts them within R_c: a dead robot stays where it
        stopped, so it is a static body to keep clear of."""
        assert s.obs is not None and s.x_hat is not None
        out: dict[int, BeaconIn] = {}
        for j, b in sorted(self.last_beacons.items()):
            if j == self.rid or j not in self.lost:
                continue
            d = b.x_hat - s.x_hat
            if float(np.hypot(d[0], d[1])) <= self.cfg.r_comm_m + self.cfg.alpha_mps * self.cfg.dt_s:
                out[j] = b
        return out

    def _silent_neighbours(self, s: _StepState) -> dict[int, BeaconIn]:
        """Robots heard recently (a beacon of the last ``cfg.silent_horizon_steps`` steps, or one of this step
        that came after the beacon round closed) but not in this step's table, not lost, and close enough
        that they could reach us: their beacon was lost, or they left range; a robot cannot tell which. They
        may not have heard us either, so no safety row couples us this step: we keep clear of them alone."""
        assert s.x_hat is not None
        out: dict[int, BeaconIn] = {}
        step_m = self.cfg.alpha_mps * self.cfg.dt_s
        for j, b in sorted(self.last_beacons.items()):
            if j == self.rid or j in s.beacons or j in self.lost or s.step - b.step > self.cfg.silent_horizon_steps:
                continue
            d = b.x_hat - s.x_hat
            # both may have moved towards each other since that beacon
            if float(np.hypot(d[0], d[1])) <= self.cfg.r_comm_m + 2.0 * step_m * (s.step - b.step + 1):
                out[j] = b
        return out

    def _static_bodies(self, s: _StepState) -> dict[int, tuple[F, F, float]]:
        """The robots we keep clear of alone this step (theta = 1, 3.5): id -> (estimate, covariance, how far it
        may have moved towards us), for ``ownrows.with_bodies``.

        A dead robot: its last beacon's estimate moved towards us by one step of motion (it applied one more
        command before the sim froze it), with that beacon's covariance. A silent live neighbour
        (``_silent_neighbours``): its last beacon's estimate moved towards us by the motion it may have made
        since then and during this step (alpha * dt per step), its control taken as zero; at most half the
        distance, so the row stays a separation row."""
        bodies = self._dead_bodies(s)
        silent = self._silent_neighbours(s)
        s.static_bodies, s.silent = len(bodies), len(silent)
        step_m = self.cfg.alpha_mps * self.cfg.dt_s
        moved = {j: (b.x_hat, b.cov, step_m) for j, b in bodies.items()}
        moved.update({j: (b.x_hat, b.cov, step_m * (s.step - b.step + 1)) for j, b in silent.items()})
        return moved

    def _admm_round(self, s: _StepState) -> list[Effect]:
        agent = s.admm
        assert agent is not None
        if agent.finished:
            return self._admm_done(s)
        r = s.admm_round
        got = self._admm_buf.get(r, {})
        if s.admm_needed is None or s.rebased:
            if s.rebased and s.finals:  # new partners that stopped before we rebased send nothing more
                agent.take_finals(s.finals)
            s.admm_needed = frozenset(agent.waiting_for()) - self.lost
        pre = 1 + s.pre_admm_rounds  # the beacon and the tree rounds before C-ADMM
        if not (s.admm_needed | self._tree_needed(s)) <= got.keys() and not self._shell_closed(s, "admm", r) \
                and not self._expired(s) and not self._over_budget(s, pre + r):  # (only the clock, here)
            return []
        if s.tree_live and s.tree_round_taken != r:
            s.tree_round_taken = r
            older = [self._admm_buf.pop(k) for k in sorted(k for k in self._admm_buf if k < r)]
            rebased = s.rebased
            self._tree_step(s, got, older)
            if s.rebased != rebased:  # new rows: this round now waits for the new partners' packets too
                return self._admm_round(s)
        # a budget spent mid-round stays spent: the check below answers with what came
        s.admm_needed = None
        packets = dict(self._admm_buf.pop(r, {}))
        for k in [k for k in self._admm_buf if k < r]:
            del self._admm_buf[k]
        if self._over_budget(s, pre + r + 1):  # beacon, tree, r rounds and the final
            s.tree_live = False
            return self._deadline_answer(s, packets)  # this round's gifts count; no further iteration
        nxt = agent.on_round(packets)
        if nxt is not None:
            s.admm_round = nxt.round
            nxt = self._with_tree(s, nxt)
        self._arm(s)
        if nxt is None or agent.finished:
            s.tree_live = False
            out: list[Effect] = [] if nxt is None else [PublishAdmm(s.step, nxt)]
            return out + self._admm_done(s)
        return [PublishAdmm(s.step, nxt)]

    def _deadline_answer(self, s: _StepState, packets: dict[int, AdmmPacket]) -> list[Effect]:
        """Stop C-ADMM now and answer from the shares held (docs/algorithms.md, "The certified answer"); the
        final packet tells the partners (and the channel) that we stopped."""
        assert s.admm is not None
        final = s.admm.interrupt(packets)
        return ([] if final is None else [PublishAdmm(s.step, final)]) + self._admm_done(s)

    def _admm_done(self, s: _StepState) -> list[Effect]:
        agent = s.admm
        assert agent is not None
        res = agent.result()
        self.warm = res.warm
        self.prev_tree = s.enforced
        assert s.tree is not None and s.x_hat is not None and s.cov is not None
        diag = StepDiag(
            admm_iterations=res.iterations, admm_rounds=res.rounds, admm_residual=res.primal_residual_local,
            admm_status=res.status, tree_rounds=s.tree_rounds, tree_rebased=s.rebased,
            gifts_rejected=0 if agent.ledger is None else agent.ledger.rejected,
            step_rounds=1 + s.pre_admm_rounds + res.rounds, tree_fallback=s.tree.tree_status() != "ok",
            tree_edges_incident=len(s.enforced), half_split_partners=len(res.half_split_partners) + s.half_split,
            static_bodies=s.static_bodies, silent_neighbours=s.silent, applied=res.applied,
            deadline_answer=res.interrupted, timeouts=s.timeouts, rounds_closed_by_shell=s.shell_closes,
            bad_measurements=self.bad_measurements, stale_dropped=self.dropped_stale,
            estimate=EstimateDiag.of(s.x_hat, s.cov))
        return self._finish(s, res.u, diag)

    def _finish(self, s: _StepState, u: F, diag: StepDiag) -> list[Effect]:
        assert s.u_nom is not None
        s.phase = "done"
        self.last_u = np.asarray(u, dtype=np.float64)
        return [SendCommand(s.step, self.last_u, s.u_nom, diag)]

    # -------------------------------------------------------------------------------- inspection
    def ignores(self, kind: str, sender: int, step: int) -> bool:
        """True when a ``kind`` message ("tree" or "admm") of ``sender`` for ``step`` cannot change anything:
        this robot is at that step and the partners of that phase are fixed without ``sender`` (the tree
        protocol reads its graph neighbours' messages only, C-ADMM its coupled partners' only). A shell may
        skip decoding and delivering such a message; the outcome is the same. Conservative: False whenever
        the partners are not known yet."""
        s = self.s
        if s is None or s.step != step:
            return False
        if kind == "admm":
            return s.admm is not None and sender not in s.admm.problem.partners \
                and not (s.tree_live and s.tree is not None and sender in s.tree.own.nbrs)
        if kind == "tree":
            return s.tree is not None and sender not in s.tree.own.nbrs
        return False

    def awaiting(self) -> Awaiting | None:
        """The round this robot is in and whom it still waits for, or None when it waits for no round (idle,
        done). The shell closes the round (:class:`RoundClosed`)
        once the channel will deliver nothing more of it."""
        s = self.s
        if s is None:
            return None
        if s.phase == "beacon":
            return Awaiting(s.step, "beacon", 0, None)
        if s.phase == "tree" and s.tree is not None:
            r = s.tree.round
            got = self._tree_buf.get(r, {})
            return Awaiting(s.step, "tree", r,
                            frozenset(j for j in s.tree.waiting_for() if j not in self.lost and j not in got))
        if s.phase == "admm" and s.admm is not None and not s.admm.finished:
            r = s.admm_round
            have = self._admm_buf.get(r, {})
            needed = s.admm_needed if s.admm_needed is not None else frozenset(s.admm.waiting_for()) - self.lost
            needed |= self._tree_needed(s)
            return Awaiting(s.step, "admm", r, frozenset(j for j in needed if j not in have))
        return None

    @property
    def phase(self) -> Phase:
        return "idle" if self.s is None else self.s.phase

    def enforced_tree(self) -> tuple[Edge, ...]:
        return self.prev_tree
