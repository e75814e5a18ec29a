"""C-ADMM for the coupled CBF-QP: one robot's sans-IO state machine and a synchronous harness (docs/algorithms.md,
"C-ADMM"; section numbers below: "Section numbers in the code").

Theory of operation
-------------------
An :class:`AdmmAgent` is robot i's C-ADMM for one control step. It owns no sockets and no clock: the shell
calls ``start()`` once, then ``on_round(packets)`` once per message round with whatever partner packets of
that round arrived (a missing partner is simply absent), and sends each returned :class:`AdmmPacket` to
all partners. ``on_round`` returns ``None`` once the agent has finished; ``result()`` then gives the control
to apply. Everything is iterated in sorted-id order, so the outcome does not depend on the order in which
packets arrive.

The agent keeps y_i = (u_i^(i), {u_v^(i)}) - its own control and a copy of each coupled partner's - and
solves a small QP (:mod:`localqp`) per iteration: the pair rows on (own, copy) tightened by delta (6.6.1),
its obstacle rows, and the 8-gon on the own control and on every copy (6.2). Two variants:

* ``one-exchange`` (6.7, default): ONE packet per iteration (own value, copies, copy duals), unscaled duals;
* ``two-exchange`` (6.3): a "copies" packet, the owners' consensus z, a "consensus" packet; scaled duals.

Each variant is a subclass (:mod:`admm_variants`: :class:`~admm_variants.OneExchange`,
:class:`~admm_variants.TwoExchange`) that says what its iteration computes and sends; this class holds
what they share (the partners, the local QP, the half split, the ledger, stopping and the answer), and
``AdmmAgent(cfg, ...)`` builds the one ``cfg.admm_variant`` names.

Over-relaxation [OURS, Boyd 3.4.3]: the dual and link/consensus updates use a u^(k+1) + (1 - a) z^k, with
a = ``DEFAULT_RELAXATION[variant]`` (1.8 / 1.5, measured by :mod:`swarm_agents.runtime.bench_admm`; a = 1
is 6.3 / 6.7 verbatim). The fixed point does not change. In one-exchange the link variable z_e, which is
the plain midpoint 1/2 (u^(i) + u^(v)) when a = 1, becomes a relaxed running midpoint that both ends compute
from the same values. Warm starts (:class:`AdmmWarm`) carry values and duals across control steps.

Missing partners (6.6.4): the last received value is reused. A partner silent for more than ``tau_max``
iterations is *half-split*: every row shared with it becomes a_own^T u_i + b/2 >= 0 (3.5), and its copy and
duals are dropped (a new QP structure, set up once). From then on packets omit that partner. A partner that
sees itself omitted half-splits the link too, so both ends hold complementary halves that sum to the row.

Stopping (6.4): fixed budget K = ``admm_max_iter``. Early stop uses a propagated streak. Each packet carries
streak_i = min(c_i, 1 + min_j streak_j), where c_i counts consecutive iterations whose local primal and dual
residual terms were within tolerance. Streak >= S at i implies every robot at hop distance d was within
tolerance for >= S - d iterations, so with S = diameter + 2 the whole swarm has converged. A stopping robot
sends one ``final`` packet (done=True) declaring its anchors. A robot that receives a final packet stops
too (the stop floods the graph), so no robot keeps iterating against a frozen partner.

Applying the result (6.6.2, 6.6.3): with ``admm_anchored`` the robot solves the anchored split (3.5) on the
untightened rows. Anchors are the owners' last published values: own values for one-exchange, z for
two-exchange. Both ends of a link must use the same anchors. A link's anchors are the ones declared by the
endpoint that stopped first (on a tie, the lower id), so the two anchored rows of a link sum exactly to the
pair row. If the anchored QP is infeasible, or ``admm_anchored`` is off, the robot applies its own copy
u_i^(i) from the last local QP, or 0 if that local QP failed.

Status: ``local_infeasible`` (the last local QP needed slacks or failed) > ``stalled`` (not converged, and the
local primal residual did not fall 10 % over the last max(5, K/5) iterations: the infeasible-joint-problem
signal of 6.5) > ``converged`` (local terms within tolerance when it stopped) > ``max_iter``.

:func:`admm_sync.run_sync` drives N agents in lock-step through the public API only, with optional dropped packets
and delivery permutations: the tests' and benchmarks' model of the runtime. Kept out: wire encoding,
timeouts and clocks (the runtime), which rows exist (:mod:`problem`), the data types (:mod:`admm_types`,
re-exported here), the variants' updates (:mod:`admm_variants`).

Past 400 lines: one state machine whose methods share its per-partner arrays; the variants, the data types
and the harness are out already, and what is left reads in the order a round runs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal, Self

import numpy as np
from numpy.typing import NDArray

from .admm_types import (
    AdmmPacket,
    AdmmProtocolError,
    AdmmResult,
    AdmmStatus,
    AdmmWarm,
    Applied,
    Phase,
    StopReason,
)
from .config import AdmmVariant, ControlConfig
from .ledger import SplitLedger
from .localqp import LocalProblem, LocalQp, LocalStatus, admm_constraints, anchored_constraints

__all__ = ["DEFAULT_RELAXATION", "AdmmAgent", "AdmmPacket", "AdmmProtocolError", "AdmmResult", "AdmmStatus",
           "AdmmWarm", "Applied", "LocalProblem", "Phase", "StopReason"]

F = NDArray[np.float64]
SlotStart = Literal["value", "own", "zero", "round"]
"""What a new partner's row of a per-partner array starts at (:meth:`AdmmAgent.rebase`): ``values[p]``, the own
value u_i^(i), zero, or the current round (``_heard``: not silent yet)."""

_STALL_GAIN = 0.9
# Over-relaxation alpha (Boyd 3.4.3), measured best per variant (see swarm_agents.runtime.bench_admm); 1 = plain
DEFAULT_RELAXATION: dict[AdmmVariant, float] = {"one-exchange": 1.8, "two-exchange": 1.5}


@dataclass(frozen=True)
class _Declaration:
    round: int
    own: F
    for_me: F | None


def _as_block(vectors: Sequence[object]) -> F | None:
    """Stack 2-vectors into (k,2) float64, or None when any of them is not a 2-vector of numbers."""
    try:
        out = np.array(vectors, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return out if out.shape == (len(vectors), 2) else None


def _as_cube(rows: Sequence[Sequence[object]], width: int) -> F | None:
    """Stack rows of ``width`` 2-vectors into (k, width, 2) float64, or None when any entry is not a 2-vector of
    numbers (one allocation for all of a round's packets)."""
    try:
        out = np.array(rows, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return out if out.shape == (len(rows), width, 2) else None


_ZERO2 = np.zeros(2)
_ZERO2.setflags(write=False)


def _sq(v: F) -> float:
    return float(v[0] * v[0] + v[1] * v[1])


class AdmmAgent:
    """Robot ``problem.rid``'s C-ADMM state machine for one control step (see the module docstring).

    ``warm`` maps ids ({rid} U partners) to initial values - the copies (one-exchange) or z (two-exchange)
    start there - or is an :class:`AdmmWarm` (values and duals, e.g. the previous step's ``result().warm``).
    Missing values default to u_nom for the own id and 0 for a partner (the runtime passes the partners'
    nominal controls for a cold start). ``stop_streak`` None means a fixed budget of K iterations.

    Per-partner state is kept in (m,2) arrays whose rows follow :attr:`coupled_partners` (id order).

    ``AdmmAgent(cfg, problem, ...)`` builds the variant ``cfg.admm_variant`` names (:mod:`admm_variants`);
    constructing :class:`~admm_variants.OneExchange` or :class:`~admm_variants.TwoExchange` directly picks
    that one whatever the config says. A variant provides the methods under "what a variant provides".
    """

    variant: ClassVar[AdmmVariant]
    rounds_per_iteration: ClassVar[int]
    """Message rounds per iteration (the silence limit tau_max counts iterations)."""
    _SLOTS: ClassVar[dict[str, SlotStart]] = {"_Y": "value", "_rx_streak": "zero", "_heard": "round"}
    """The per-coupled-partner arrays (row k belongs to ``self._coupled[k]``; a half split deletes the row), each
    with what a new partner's row starts at in :meth:`rebase`. A variant adds its own."""

    def __new__(cls, cfg: ControlConfig | None = None, *args: object, **kwargs: object) -> Self:
        if cls is AdmmAgent:
            from .admm_variants import VARIANTS  # (they subclass this one)

            if cfg is None:
                raise TypeError("AdmmAgent() needs a config, which names the variant")
            return object.__new__(VARIANTS[cfg.admm_variant])  # type: ignore[return-value]
        return object.__new__(cls)

    def __init__(self, cfg: ControlConfig, problem: LocalProblem, warm: Mapping[int, F] | AdmmWarm | None = None,
                 *, stop_streak: int | None = None, relaxation: float | None = None) -> None:
        if stop_streak is not None and stop_streak < 1:
            raise ValueError(f"stop_streak: must be >= 1 or None, got {stop_streak}")
        relax = DEFAULT_RELAXATION[self.variant] if relaxation is None else float(relaxation)
        if not 0.0 < relax < 2.0:
            raise ValueError(f"relaxation: must lie in (0, 2), got {relax}")
        self._relax = relax
        self.cfg = cfg
        self.problem = problem
        self.rid = problem.rid
        self._rho = float(cfg.admm_rho)
        self._stop_streak = stop_streak
        me, parts = self.rid, problem.partners
        m = len(parts)

        w0 = warm if isinstance(warm, AdmmWarm) else AdmmWarm(values={} if warm is None else warm)
        self._coupled: list[int] = list(parts)
        self._slot = {p: k for k, p in enumerate(parts)}
        self._half: list[int] = []
        own0 = self._warm_value(me, w0.values)
        part0 = np.array([self._warm_value(p, w0.values) for p in parts]).reshape(m, 2)
        self._own = own0.copy()
        self._Y = part0.copy()                          # copies u_p^(i)
        self._init_variant(w0, own0, part0)
        # bookkeeping
        self._rx_streak = np.zeros(m, dtype=np.int64)
        self._heard = np.zeros(m, dtype=np.int64)
        self._seen = dict.fromkeys(parts, 0)
        self._done: dict[int, _Declaration] = {}
        self._round = 0
        self._iter = 0
        self._count = 0
        self._streak = 0
        self._stopping = False
        self._stop_reason: StopReason = "max_iter"
        self._decl: dict[int, tuple[F, F]] = {}
        self._result: AdmmResult | None = None
        self._local_status: LocalStatus = "solved"
        self._hist_own: list[F] = []
        self._hist_r: list[float] = []
        self._hist_stop: list[float] = []
        self.rejected = 0
        self._f_last = np.zeros(0)
        self._qp = self._build_qp()
        self._ledger = SplitLedger(problem, alpha=cfg.alpha_mps, slack_weight=cfg.slack_weight) \
            if cfg.admm_certified else None
        if self._ledger is not None:
            self._ledger.warm_start(w0.splits)
        self._row_slot = self._rows_to_slots()
        self._short: set[int] = set()  # partners whose last packet said their shares are infeasible
        self.held = False
        """While True the agent does not stop (budget, streak or a partner's final packet): the runtime holds it
        while the step's rows may still change (:meth:`rebase`; the tree agreement runs in the same rounds)."""
        self.min_iter = 0
        """Nor does it stop before this many local solves (the runtime sets it after a :meth:`rebase`, so that the
        changed rows get iterations of their own)."""

    def _warm_value(self, v: int, table: Mapping[int, F], own_default: bool = True) -> F:
        """``table[v]`` as a fresh (2,) array; absent: u_nom for the own id (``own_default``), else 0."""
        if v in table:
            return np.array(table[v], dtype=np.float64).reshape(2)
        return self.problem.u_nom.copy() if (v == self.rid and own_default) else np.zeros(2)

    def _warm_rows(self, table: Mapping[int, F]) -> F:
        """One row per partner (id order) from ``table``, 0 where it has none: warm duals."""
        parts = self.problem.partners
        return np.array([self._warm_value(p, table) for p in parts]).reshape(len(parts), 2)

    # ----------------------------------------------------------------- public API
    @property
    def finished(self) -> bool:
        return self._result is not None

    @property
    def coupled_partners(self) -> tuple[int, ...]:
        """Partners whose rows are still fully coupled (not half-split), in id order."""
        return tuple(self._coupled)

    @property
    def iteration(self) -> int:
        """Local solves done so far."""
        return self._iter

    @property
    def own_value(self) -> F:
        """u_i^(i) from the last local solve (2,)."""
        return self._own.copy()

    @property
    def local_qp(self) -> LocalQp:
        """The current local QP solver (diagnostics and benchmarks)."""
        return self._qp

    @property
    def last_linear_term(self) -> F:
        """The linear term f of the last local solve (diagnostics and benchmarks)."""
        return self._f_last.copy()

    @property
    def ledger(self) -> SplitLedger | None:
        """The split ledger (None when ``admm_certified`` is off): read it, do not drive it."""
        return self._ledger

    def interrupt(self, packets: Mapping[int, AdmmPacket] | None = None) -> AdmmPacket | None:
        """Stop now (a deadline): take in ``packets`` (the current round's, if any: their gifts count), do not
        iterate, finish, and return the final packet to send (None without partners), which tells partners
        and the shell that this robot has stopped; partners that receive it stop too.

        The command (``result()``) is the ledger's answer over the shares held at this moment; without a
        ledger (or before the first solve) it is the answer of the half split (every pair row at b/2), the
        certified fallback of a robot that has no ledger."""
        if self._result is not None:
            return None
        final: AdmmPacket | None = None
        if packets and self._iter > 0:
            self._ingest(packets, self._round)
        if self.problem.partners:
            final = self._stop("deadline")
        if self._ledger is None:
            self._ledger = SplitLedger(self.problem, alpha=self.cfg.alpha_mps, slack_weight=self.cfg.slack_weight)
        self._stop_reason = "deadline"
        self._finish_with_ledger(self._ledger, interrupted=True)
        return final

    def set_stop_streak(self, streak: int | None) -> None:
        """Change the early-stop streak S (the runtime learns the graph's diameter after C-ADMM started)."""
        if streak is not None and streak < 1:
            raise ValueError(f"stop_streak: must be >= 1 or None, got {streak}")
        self._stop_streak = streak

    def rebase(self, problem: LocalProblem, values: Mapping[int, F] | None = None,
               finals: Mapping[int, AdmmPacket] | None = None) -> None:
        """Go on with ``problem``, this step's rows after a change (the tree agreement ended after C-ADMM
        started, docs/algorithms.md "Tree and C-ADMM in the same rounds"), keeping everything per partner
        that still applies: values, duals, what was received, and the ledger's split of every row that is
        unchanged (:meth:`SplitLedger.rebased`). A new partner starts as at a cold start, its copy at
        ``values[p]`` (default 0); a half-split partner stays half-split. The local stopping count restarts.
        ``finals``: final packets that arrived earlier from robots that are partners only now (they were
        ignored then; a partner that has stopped sends nothing more)."""
        if self._iter == 0 or self._result is not None or self._stopping:
            raise AdmmProtocolError("rebase() before start() or after the agent stopped")
        if problem.rid != self.rid:
            raise AdmmProtocolError(f"rebase() with robot {problem.rid}'s problem")
        vals = {} if values is None else values
        own = self._own
        coupled = [p for p in problem.partners if p not in self._half]
        slots = [self._slot.get(p, -1) for p in coupled]

        def fresh(start: SlotStart, p: int, arr: NDArray[np.generic]) -> object:
            if start == "value":
                return np.array(vals.get(p, _ZERO2), dtype=np.float64).reshape(2)
            if start == "own":
                return own.copy()
            if start == "round":
                return self._round  # not silent yet
            return np.zeros(arr.shape[1:], dtype=arr.dtype)

        for name, start in self._SLOTS.items():
            arr = getattr(self, name)
            rows = [arr[k] if k >= 0 else fresh(start, p, arr) for p, k in zip(coupled, slots, strict=True)]
            setattr(self, name, np.array(rows, dtype=arr.dtype).reshape((len(coupled), *arr.shape[1:])))
        self.problem = problem
        self._coupled = coupled
        self._slot = {p: k for k, p in enumerate(coupled)}
        self._half = [p for p in self._half if p in problem.partners]
        self._seen = {p: self._seen.get(p, 0) for p in problem.partners}
        self._done = {p: d for p, d in self._done.items() if p in self._seen}
        self._short &= set(problem.partners)
        self._qp = self._build_qp()
        self._row_slot = self._rows_to_slots()
        if self._ledger is not None:
            self._ledger = self._ledger.rebased(problem)
        self._count = self._streak = 0
        if finals:
            self.take_finals(finals)

    def take_finals(self, finals: Mapping[int, AdmmPacket]) -> None:
        """Final packets of earlier rounds from partners not known to have stopped (robots that became
        partners in :meth:`rebase` after they stopped: they send nothing more). A final of the current round
        is not taken here: it comes with the round's packets (:meth:`on_round`)."""
        late = {p: f for p, f in finals.items()
                if p in self._slot and p not in self._done and f.done and f.round < self._round}
        if late:
            self._ingest(late, self._round)

    def start(self) -> AdmmPacket | None:
        """Run the first local solve and return the first packet (round 1).

        A robot without partners has nothing to agree on: it finishes at once and returns None.
        """
        if self._round != 0 or self._iter != 0:
            raise AdmmProtocolError("start() called twice")
        self._solve_next()
        if not self.problem.partners:
            self._count, self._stop_reason = int(self._local_status == "solved"), "isolated"
            self._finish()
            return None
        return self._value_packet()

    def waiting_for(self) -> tuple[int, ...]:
        """Partners whose packet of the current round this robot still uses (coupled and not stopped)."""
        if self._result is not None:
            return ()
        return tuple(p for p in self._coupled if p not in self._done)

    def warm_start(self) -> AdmmWarm:
        """The carry-over for the next control step (values and duals), available once finished."""
        return self.result().warm

    def on_round(self, packets: Mapping[int, AdmmPacket]) -> AdmmPacket | None:
        """Consume the partner packets of the current round; return the next packet, or None when finished.

        Packets from non-partners, with the wrong phase, non-finite values or not newer than the last one
        from that sender are dropped (counted in ``rejected``). Older-round packets refresh stored values
        but do not trigger dual updates.
        """
        if self._iter == 0:
            raise AdmmProtocolError("on_round() before start()")
        if self._result is not None:
            raise AdmmProtocolError("on_round() after the agent finished")
        cur = self._round
        fresh, omitted = self._ingest(packets, cur)
        if self._stopping:
            self._finish()
            return None
        tau = self.cfg.admm_tau_max * self.rounds_per_iteration
        silent = [p for p, h in zip(self._coupled, self._heard.tolist(), strict=True)
                  if p not in self._done and cur - h > tau]
        for p in sorted(set(omitted) | set(silent)):
            self._to_half(p)
        mask = np.array([p in fresh for p in self._coupled], dtype=bool)
        return self._iterate(cur, mask, bool(self._done))

    def result(self) -> AdmmResult:
        if self._result is None:
            raise AdmmProtocolError("result() before the agent finished")
        return self._result

    # ----------------------------------------------------------------- what a variant provides
    def _init_variant(self, warm: AdmmWarm, own0: F, part0: F) -> None:
        """Set up the variant's own state from the warm start (own0: u_i^(i), part0 (m,2): the copies' start)."""
        raise NotImplementedError

    def _hessian(self, m: int) -> F:
        """The diagonal of the local QP's Hessian for m coupled partners (own control first, then the copies)."""
        raise NotImplementedError

    def _linear_term(self) -> tuple[F, F]:
        """The local QP's linear term from the current duals and received values: (own (2,), copies (m,2))."""
        raise NotImplementedError

    def _value_packet(self) -> AdmmPacket:
        """The packet that follows a local solve."""
        raise NotImplementedError

    def _expected_phase(self, rnd: int) -> Phase:
        """The phase of a partner's value packet of round ``rnd``."""
        raise NotImplementedError

    def _received(self, accepted: Sequence[AdmmPacket]) -> tuple[list[tuple[F, ...]], tuple[str, ...]]:
        """What this robot reads of the accepted value packets (one tuple of 2-vectors per packet) and the
        per-partner arrays that store them, in the same order."""
        raise NotImplementedError

    def _stored(self, slots: list[int] | slice, accepted: Sequence[AdmmPacket]) -> None:
        """After the accepted packets' values were stored at ``slots``: anything else the variant keeps of them."""

    def _update(self, fresh: NDArray[np.bool_]) -> None:
        """The dual update of an iteration (``fresh``: per coupled partner, its packet of this round arrived),
        then the local residual terms (:meth:`_record`)."""
        raise NotImplementedError

    def _iterate(self, cur: int, fresh: NDArray[np.bool_], partner_stopped: bool) -> AdmmPacket:
        """The rest of round ``cur`` once its packets are in: the dual update, the ledger's gifts, then the final
        packet (stopping) or the next local solve and its packet. A variant with more rounds per iteration
        adds its other rounds here."""
        self._update(fresh)
        self._give()
        return self._after_iteration(partner_stopped)

    def _anchors(self) -> tuple[F, F]:
        """The owners' last published values (own (2,), per coupled partner (m,2)): what the ledger moves
        towards and a stopping robot declares (6.6.3). Not copies: callers that keep them copy."""
        raise NotImplementedError

    def _duals_out(self) -> tuple[dict[int, F], dict[int, F]]:
        """The duals to carry over to the next step: (``AdmmWarm.copy_duals``, ``AdmmWarm.own_duals``), copies."""
        raise NotImplementedError

    # ----------------------------------------------------------------- packets
    def _packet(self, phase: Phase, own: F, copies: Mapping[int, F], duals: Mapping[int, F],
                done: bool = False) -> AdmmPacket:
        self._round += 1
        led = self._ledger
        gifts = {} if led is None else led.all_gifts()
        return AdmmPacket(self.rid, self._round, self._iter, phase, own.copy(), copies, self._streak, done, duals,
                          gifts, led is not None and led.short)

    def _ingest(self, packets: Mapping[int, AdmmPacket], cur: int) -> tuple[set[int], list[int]]:
        """Store every acceptable packet; return (partners fresh this round, partners that omitted us).

        The numeric fields this robot reads are checked in one batch (shape (2,), finite); a packet that
        fails is dropped whole and counted in ``rejected``.
        """
        omitted: list[int] = []
        me = self.rid
        accepted: list[AdmmPacket] = []
        gifts: list[tuple[int, F | None]] = []
        seen, slot, expected = self._seen, self._slot, self._expected_phase(cur)
        for p in self.problem.partners:
            pkt = packets.get(p)
            if pkt is None:
                continue
            rnd = pkt.round
            if rnd > cur:
                raise AdmmProtocolError(f"packet from {p} for round {rnd} delivered in round {cur}")
            if pkt.sender != p or rnd <= seen[p]:
                self.rejected += 1
                continue
            if self._ledger is not None:
                gifts.append((p, pkt.gifts.get(me)))
                if pkt.short:
                    self._short.add(p)
                else:
                    self._short.discard(p)
            if pkt.done:
                for_me = pkt.copies.get(me)
                vals = _as_block([pkt.own] if for_me is None else [pkt.own, for_me])
                if vals is None or not np.isfinite(vals).all():
                    self.rejected += 1
                    continue
                seen[p] = rnd
                self._done[p] = _Declaration(rnd, vals[0], None if for_me is None else vals[1])
                continue
            if pkt.phase != (expected if rnd == cur else self._expected_phase(rnd)):
                self.rejected += 1
                continue
            seen[p] = rnd
            if p not in slot:  # half-split partner: its values are no longer used
                continue
            if pkt.phase != "consensus" and me not in pkt.copies:
                omitted.append(p)
                continue
            accepted.append(pkt)
        if gifts and self._ledger is not None:
            self._ledger.receive_many(gifts)
        if not accepted:
            return set(), omitted
        rows, targets = self._received(accepted)
        width = len(targets)
        block = _as_cube(rows, width)
        if block is None:  # a malformed packet: check them one by one
            good = [_as_cube([r], width) is not None for r in rows]
            self.rejected += good.count(False)
            accepted = [q for q, g in zip(accepted, good, strict=True) if g]
            rows = [r for r, g in zip(rows, good, strict=True) if g]
            block = _as_cube(rows, width) if rows else np.zeros((0, width, 2))
            assert block is not None
        ok: NDArray[np.bool_] = np.asarray(np.isfinite(block).all(axis=(1, 2)))
        if not ok.all():
            self.rejected += int((~ok).sum())
            keep = [bool(g) for g in ok]
            accepted = [q for q, g in zip(accepted, keep, strict=True) if g]
            block = block[ok]
        if not accepted:
            return set(), omitted
        # every coupled partner sent: accepted follows the id order of the slots, so a slice does
        slots: list[int] | slice = slice(None) if len(accepted) == len(self._coupled) else \
            [slot[q.sender] for q in accepted]
        for t, name in enumerate(targets):
            getattr(self, name)[slots] = block[:, t]
        self._stored(slots, accepted)
        self._rx_streak[slots] = [q.streak for q in accepted]
        self._heard[slots] = [q.round for q in accepted]
        return {q.sender for q in accepted if q.round == cur}, omitted

    # ----------------------------------------------------------------- local QP
    def _build_qp(self) -> LocalQp:
        A, lo, hi, n_soft = admm_constraints(self.problem, self._coupled, self._half, alpha=self.cfg.alpha_mps,
                                             delta=self.cfg.admm_delta_mps)
        return LocalQp(self._hessian(len(self._coupled)), A, lo, hi, n_soft=n_soft, backend=self.cfg.local_solver,
                       slack_weight=self.cfg.slack_weight)

    def _to_half(self, p: int) -> None:
        """Replace every row shared with p by its half-split row (3.5, 6.6.4) and forget p's copy and duals."""
        k = self._slot.get(p)
        if k is None:
            return
        for name in self._SLOTS:
            setattr(self, name, np.delete(getattr(self, name), k, axis=0))
        self._coupled.remove(p)
        self._slot = {q: j for j, q in enumerate(self._coupled)}
        self._half = sorted([*self._half, p])
        self._qp = self._build_qp()
        self._row_slot = self._rows_to_slots()

    def _rows_to_slots(self) -> NDArray[np.int64]:
        """For each pair row, the slot of its partner among the coupled partners (-1: half-split partner)."""
        return np.array([self._slot.get(int(p), -1) for p in self.problem.row_partner], dtype=np.int64)

    def _give(self) -> None:
        """Move the ledger's shares towards the anchored split of the current iterate (:mod:`ledger`)."""
        led = self._ledger
        if led is None or not self._coupled:
            return
        z_own, z_part = self._anchors()
        rs = self._row_slot
        coupled = rs >= 0
        per_row = z_part[np.where(coupled, rs, 0)]
        rescue = None
        if self._short and self.cfg.admm_rescue:
            rescue = np.isin(self.problem.row_partner, np.fromiter(self._short, dtype=np.int64))
        led.give_towards(led.targets(z_own, per_row), coupled, rescue=rescue)

    def _solve_next(self) -> None:
        """One local QP: 6.7 step (1) or 6.3 step (1) with the current duals and received values."""
        m = len(self._coupled)
        f_own, f_cp = self._linear_term()
        f = np.concatenate([f_own, f_cp.reshape(-1)])
        self._f_last = f
        sol = self._qp.solve(f)
        self._local_status = sol.status
        self._own = sol.x[0:2].copy()
        self._Y = sol.x[2:].reshape(m, 2).copy()
        self._iter += 1
        self._hist_own.append(self._own)

    # ----------------------------------------------------------------- iteration steps
    def _record(self, *, r_copy: float, r_local: float, s: float, y_norm: float, z_norm: float,
                dual_norm: float) -> None:
        """Local stopping test of 6.4: r <= sqrt(p) eps_abs + eps_rel max(|y|, |z|), s <= sqrt(p) eps_abs
        + eps_rel |dual|, with p = 2 (1 + |N_i|) the size of y_i; updates the count and the streak."""
        cfg = self.cfg
        root_p = math.sqrt(2.0 * (1 + len(self._coupled)))
        eps_pri = root_p * cfg.admm_eps_abs + cfg.admm_eps_rel * max(y_norm, z_norm)
        eps_dual = root_p * cfg.admm_eps_abs + cfg.admm_eps_rel * dual_norm
        ok = r_local <= eps_pri and s <= eps_dual and self._local_status == "solved"
        self._count = self._count + 1 if ok else 0
        self._streak = min(self._count, 1 + int(self._rx_streak.min())) if self._coupled else self._count
        self._hist_r.append(r_copy)
        self._hist_stop.append(r_local)

    def _after_iteration(self, partner_stopped: bool) -> AdmmPacket:
        if not self.held and self._iter >= self.min_iter:
            if partner_stopped:
                return self._stop("partner")
            if self._stop_streak is not None and self._streak >= self._stop_streak:
                return self._stop("streak")
            if self._iter >= self.cfg.admm_max_iter:
                return self._stop("max_iter")
        self._solve_next()
        return self._value_packet()

    # ----------------------------------------------------------------- stopping and applying
    def _stop(self, reason: StopReason) -> AdmmPacket:
        """Declare the anchors (own values or z, 6.6.3) and send the final packet."""
        self._stopping = True
        self._stop_reason = reason
        z_me, z_part = (v.copy() for v in self._anchors())
        self._decl = {p: (z_me, z_part[k]) for k, p in enumerate(self._coupled)}
        return self._packet("final", z_me, {p: zp for p, (_, zp) in self._decl.items()}, {}, done=True)

    def _finish_with_ledger(self, ledger: SplitLedger, *, interrupted: bool = False) -> None:
        u, certified = ledger.answer()
        applied: Applied = "certified" if certified else "uncertified"
        if not certified and self.cfg.admm_uncertified == "iterate" and self._iter > 0 \
                and self._local_status != "failed":
            u = self._own.copy()  # no split can certify this state yet: C-ADMM's own iterate, closer to the joint
            #                       least-violating answer than a least-violating answer of our shares alone
        self._result = self._make_result(u, applied, tuple(self._half), interrupted=interrupted)

    def _make_result(self, u: F, applied: Applied, half: tuple[int, ...], *, interrupted: bool = False) -> AdmmResult:
        return AdmmResult(
            rid=self.rid, u=u, iterations=self._iter, rounds=self._round,
            primal_residual_local=self._hist_r[-1] if self._hist_r else 0.0,
            status=self._status(), stop_reason=self._stop_reason, applied=applied, anchored=applied == "anchored",
            half_split_partners=tuple(sorted(set(half))), local_status=self._local_status,
            own_history=np.array(self._hist_own).reshape(-1, 2), residual_history=np.array(self._hist_r),
            warm=self._carry_over(), interrupted=interrupted)

    def _finish(self) -> None:
        me = self.rid
        if self._ledger is not None:
            self._finish_with_ledger(self._ledger)
            return
        anchors: dict[int, tuple[F, F]] = {}
        half = list(self._half)
        for p in self._coupled:
            d = self._done.get(p)
            if d is not None and (d.round < self._round or (d.round == self._round and p < me)):
                if d.for_me is None:
                    half.append(p)
                else:
                    anchors[p] = (d.for_me, d.own)
            else:
                anchors[p] = self._decl[p]
        applied: Applied = "own_copy" if self._local_status != "failed" else "zero"
        u = self._own.copy() if applied == "own_copy" else np.zeros(2)
        if self.cfg.admm_anchored and applied == "own_copy":
            A, lo, hi, n_soft = anchored_constraints(self.problem, anchors, sorted(half), alpha=self.cfg.alpha_mps)
            qp = LocalQp(np.full(2, 2.0), A, lo, hi, n_soft=n_soft, backend=self.cfg.local_solver,
                         slack_weight=self.cfg.slack_weight, allow_slack=False)
            sol = qp.solve(-2.0 * self.problem.u_nom)
            if sol.status == "solved":
                u, applied = sol.x.copy(), "anchored"
        self._result = self._make_result(u, applied, tuple(half))

    def _carry_over(self) -> AdmmWarm:
        splits = {} if self._ledger is None else self._ledger.carry_over()
        z_me, z_part = self._anchors()
        vals = {self.rid: z_me.copy(), **{p: z_part[k].copy() for k, p in enumerate(self._coupled)}}
        copy_duals, own_duals = self._duals_out()
        return AdmmWarm(vals, copy_duals, own_duals, splits)

    def _status(self) -> AdmmStatus:
        if self._local_status != "solved":
            return "local_infeasible"
        if self._count >= 1:
            return "converged"
        h = self._hist_stop
        win = max(5, self.cfg.admm_max_iter // 5)
        if len(h) >= 2 * win and min(h[-win:]) >= _STALL_GAIN * min(h[:-win]):
            return "stalled"
        return "max_iter"


# --------------------------------------------------------------------------- synchronous harness
