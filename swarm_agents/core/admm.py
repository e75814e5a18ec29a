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

* ``one-exchange`` (6.7, default): solve -> ONE packet (own value, copies, copy duals) -> local dual update ->
  solve. Unscaled duals lambda_{i,v}. The owner-side dual lambda_{i,i} is the sum of per-link terms
  mu_{ij} that must equal -lambda_{j,i} (the copy holder's dual). Each packet therefore also carries the
  sender's copy duals, and the owner re-derives mu_{ij} from j's last dual plus the increment j applies
  when it receives the owner's current value. Under perfect delivery this is exactly 6.7. When packets are
  lost the owner's term is corrected by the next packet that arrives, so sum_i lambda_{i,v} = 0 is restored
  and cannot drift. A link's duals are updated only on the iteration's fresh packet. A stale (reused)
  value only enters the penalty terms.
* ``two-exchange`` (6.3): solve -> packet "copies" (u_v^(i) + w_{i,v} to each owner) -> every owner
  computes z_v = mean over {v} U N_v (summed in id order) -> packet "consensus" (z_v) -> scaled dual update
  w_{i,v} += u_v^(i) - z_v (only for z values received fresh this iteration) -> solve. Two rounds per iteration.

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
re-exported here).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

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
    """

    # per-coupled-partner arrays (row k belongs to self._coupled[k]); a half-split deletes the row
    _SLOT_ARRAYS = ("_Y", "_lam", "_mu", "_rx_own", "_rx_copy", "_rx_dual", "_rx_has_dual", "_mid_c", "_mid_o",
                    "_Z", "_W", "_Z_last", "_rx_a", "_rx_streak", "_heard")

    def __init__(self, cfg: ControlConfig, problem: LocalProblem, warm: Mapping[int, F] | AdmmWarm | None = None,
                 *, stop_streak: int | None = None, relaxation: float | None = None) -> None:
        if stop_streak is not None and stop_streak < 1:
            raise ValueError(f"stop_streak: must be >= 1 or None, got {stop_streak}")
        relax = DEFAULT_RELAXATION[cfg.admm_variant] if relaxation is None else float(relaxation)
        if not 0.0 < relax < 2.0:
            raise ValueError(f"relaxation: must lie in (0, 2), got {relax}")
        self._relax = relax
        self.cfg = cfg
        self.problem = problem
        self.variant: AdmmVariant = cfg.admm_variant
        self.rid = problem.rid
        self._rho = float(cfg.admm_rho)
        self._stop_streak = stop_streak
        self._rpi = 1 if self.variant == "one-exchange" else 2  # message rounds per iteration
        me, parts = self.rid, problem.partners
        m = len(parts)

        w0 = warm if isinstance(warm, AdmmWarm) else AdmmWarm(values={} if warm is None else warm)

        def init(v: int, table: Mapping[int, F] = w0.values, own_default: bool = True) -> F:
            if v in table:
                return np.array(table[v], dtype=np.float64).reshape(2)
            return problem.u_nom.copy() if (v == me and own_default) else np.zeros(2)

        def duals(table: Mapping[int, F]) -> F:
            return np.array([init(p, table) for p in parts]).reshape(m, 2)

        self._coupled: list[int] = list(parts)
        self._slot = {p: k for k, p in enumerate(parts)}
        self._half: list[int] = []
        own0 = init(me)
        part0 = np.array([init(p) for p in parts]).reshape(m, 2)
        self._own = own0.copy()
        self._Y = part0.copy()                          # copies u_p^(i)
        # one-exchange: copy duals lambda_{i,p}, owner-side link terms mu_{ip}, values received from p
        self._lam = duals(w0.copy_duals)
        self._mu = duals(w0.own_duals)
        self._rx_own = part0.copy()                     # u_p^(p)
        self._rx_copy = np.tile(own0, (m, 1))           # u_i^(p)
        self._rx_dual = -self._mu                       # lambda_{p,i}
        self._rx_has_dual = np.zeros(m, dtype=bool)
        self._mid_c = part0.copy()                      # edge variables z_e of the copy links (6.7)
        self._mid_o = np.tile(own0, (m, 1))             # and of the links to the holders of u_i
        # two-exchange: consensus values, scaled duals, holders' u_i^(p) + w_{p,i} received by this owner
        self._z_own, self._z_own_last = own0.copy(), own0.copy()
        self._w_own = init(me, w0.own_duals, own_default=False)
        self._Z = part0.copy()
        self._W = duals(w0.copy_duals)
        self._Z_last = part0.copy()
        self._rx_a = np.tile(own0, (m, 1))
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

        def fresh(name: str, p: int) -> object:
            if name in ("_Y", "_rx_own", "_mid_c", "_Z", "_Z_last"):
                return np.array(vals.get(p, _ZERO2), dtype=np.float64).reshape(2)
            if name in ("_rx_copy", "_mid_o", "_rx_a"):
                return own.copy()
            if name == "_heard":
                return self._round  # not silent yet
            if name == "_rx_has_dual":
                return False
            return 0 if name == "_rx_streak" else np.zeros(2)

        for name in self._SLOT_ARRAYS:
            arr = getattr(self, name)
            rows = [arr[k] if k >= 0 else fresh(name, p) for p, k in zip(coupled, slots, strict=True)]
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
        tau = self.cfg.admm_tau_max * self._rpi
        silent = [p for p, h in zip(self._coupled, self._heard.tolist(), strict=True)
                  if p not in self._done and cur - h > tau]
        for p in sorted(set(omitted) | set(silent)):
            self._to_half(p)
        mask = np.array([p in fresh for p in self._coupled], dtype=bool)
        partner_stopped = bool(self._done)
        if self.variant == "one-exchange":
            self._one_exchange_update(mask)
            self._give()
            return self._after_iteration(partner_stopped)
        if cur % 2 == 1:  # message A received: owner computes z_i
            if partner_stopped and not self.held and self._iter >= self.min_iter:
                return self._stop("partner")
            self._consensus()
            return self._packet("consensus", self._z_own, {}, {})
        self._two_exchange_update(mask)
        self._give()
        return self._after_iteration(partner_stopped)

    def result(self) -> AdmmResult:
        if self._result is None:
            raise AdmmProtocolError("result() before the agent finished")
        return self._result

    # ----------------------------------------------------------------- packets
    def _packet(self, phase: Phase, own: F, copies: Mapping[int, F], duals: Mapping[int, F],
                done: bool = False) -> AdmmPacket:
        self._round += 1
        led = self._ledger
        gifts = {} if led is None else led.all_gifts()
        return AdmmPacket(self.rid, self._round, self._iter, phase, own.copy(), copies, self._streak, done, duals,
                          gifts, led is not None and led.short)

    def _value_packet(self) -> AdmmPacket:
        c = self._coupled
        if self.variant == "one-exchange":
            Y, lam = self._Y.copy(), self._lam.copy()
            return self._packet("exchange", self._own, dict(zip(c, Y, strict=True)), dict(zip(c, lam, strict=True)))
        a = self._relax
        A = a * self._Y + (1.0 - a) * self._Z + self._W
        return self._packet("copies", self._own, {p: A[k] for k, p in enumerate(c)}, {})

    def _expected_phase(self, rnd: int) -> Phase:
        if self.variant == "one-exchange":
            return "exchange"
        return "copies" if rnd % 2 == 1 else "consensus"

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
        targets: tuple[str, ...]
        rows: list[tuple[F, ...]]
        if self.variant == "one-exchange":
            rows = [(q.own, q.copies[me], q.duals.get(me, _ZERO2)) for q in accepted]
            targets = ("_rx_own", "_rx_copy", "_rx_dual")
        elif accepted[0].phase == "copies":
            rows, targets = [(q.copies[me],) for q in accepted], ("_rx_a",)
        else:
            rows, targets = [(q.own,) for q in accepted], ("_Z",)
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
        if self.variant == "one-exchange":
            self._rx_has_dual[slots] = [me in q.duals for q in accepted]
        self._rx_streak[slots] = [q.streak for q in accepted]
        self._heard[slots] = [q.round for q in accepted]
        return {q.sender for q in accepted if q.round == cur}, omitted

    # ----------------------------------------------------------------- local QP
    def _build_qp(self) -> LocalQp:
        A, lo, hi, n_soft = admm_constraints(self.problem, self._coupled, self._half, alpha=self.cfg.alpha_mps,
                                             delta=self.cfg.admm_delta_mps)
        m, rho = len(self._coupled), self._rho
        if self.variant == "one-exchange":
            h = np.concatenate([np.full(2, 2.0 + 2.0 * rho * m), np.full(2 * m, 2.0 * rho)])
        else:
            h = np.concatenate([np.full(2, 2.0 + rho), np.full(2 * m, rho)])
        return LocalQp(h, A, lo, hi, n_soft=n_soft, backend=self.cfg.local_solver,
                       slack_weight=self.cfg.slack_weight)

    def split_half(self, p: int) -> None:
        """Before :meth:`start`: hold every row shared with partner ``p`` on the half split from the first
        iteration, as for a partner silent beyond tau_max, without waiting for it (a partner this robot cannot
        hear this step: docs/algorithms.md, "Rows on a robot's own control")."""
        if self._iter != 0:
            raise AdmmProtocolError("split_half() after start()")
        if p not in self.problem.partners:
            raise AdmmProtocolError(f"split_half({p}): not a partner")
        self._to_half(p)

    def _to_half(self, p: int) -> None:
        """Replace every row shared with p by its half-split row (3.5, 6.6.4) and forget p's copy and duals."""
        k = self._slot.get(p)
        if k is None:
            return
        for name in self._SLOT_ARRAYS:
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
        if self.variant == "one-exchange":
            z_own, z_part = self._own, self._rx_own
        else:
            z_own, z_part = self._z_own, self._Z
        rs = self._row_slot
        coupled = rs >= 0
        per_row = z_part[np.where(coupled, rs, 0)]
        rescue = None
        if self._short and self.cfg.admm_rescue:
            rescue = np.isin(self.problem.row_partner, np.fromiter(self._short, dtype=np.int64))
        led.give_towards(led.targets(z_own, per_row), coupled, rescue=rescue)

    def _solve_next(self) -> None:
        """One local QP: 6.7 step (1) or 6.3 step (1) with the current duals and received values."""
        rho, m = self._rho, len(self._coupled)
        if self.variant == "one-exchange":
            f_own = -2.0 * self.problem.u_nom + self._mu.sum(axis=0) - 2.0 * rho * self._mid_o.sum(axis=0)
            f_cp = self._lam - 2.0 * rho * self._mid_c
        else:
            f_own = -2.0 * self.problem.u_nom - rho * (self._z_own - self._w_own)
            f_cp = -rho * (self._Z - self._W)
        f = np.concatenate([f_own, f_cp.reshape(-1)])
        self._f_last = f
        sol = self._qp.solve(f)
        self._local_status = sol.status
        self._own = sol.x[0:2].copy()
        self._Y = sol.x[2:].reshape(m, 2).copy()
        self._iter += 1
        self._hist_own.append(self._own)

    # ----------------------------------------------------------------- iteration steps
    def _one_exchange_update(self, fresh: NDArray[np.bool_]) -> None:
        """6.7 step (3) on the links with a fresh packet, then the local residual terms (6.4)."""
        rho, own, a = self._rho, self._own, self._relax
        dc = self._Y - self._rx_own
        # the whole-array forms below do the same element operations as the masked ones (the common case)
        if fresh.all():
            self._lam += (a * rho) * dc
        else:
            self._lam[fresh] += (a * rho) * dc[fresh]
        mirror = fresh & self._rx_has_dual
        if mirror.all():
            self._mu[:] = -(self._rx_dual + (a * rho) * (self._rx_copy - own))
        else:
            self._mu[mirror] = -(self._rx_dual[mirror] + (a * rho) * (self._rx_copy[mirror] - own))
            plain = fresh & ~self._rx_has_dual  # partner sent no duals: accumulate locally (plain 6.7)
            if plain.any():
                self._mu[plain] += (a * rho) * (own - self._rx_copy[plain])
        do = own - self._rx_copy
        mc = (0.5 * a) * (self._Y + self._rx_own) + (1.0 - a) * self._mid_c
        mo = (0.5 * a) * (own + self._rx_copy) + (1.0 - a) * self._mid_o
        rc2 = float((dc * dc).sum())
        s2 = float(((mc - self._mid_c) ** 2).sum() + ((mo - self._mid_o) ** 2).sum())
        self._mid_c, self._mid_o = mc, mo
        lam_own = self._mu.sum(axis=0)
        self._record(r_copy=math.sqrt(rc2), r_local=math.sqrt(rc2 + float((do * do).sum())),
                     s=2.0 * rho * math.sqrt(s2),  # edge-based ADMM: penalty 2 rho, z = the link midpoints
                     y_norm=math.sqrt(_sq(own) + float((self._Y ** 2).sum())),
                     z_norm=math.sqrt(float((mc * mc).sum() + (mo * mo).sum())),
                     dual_norm=math.sqrt(float((self._lam ** 2).sum()) + _sq(lam_own)))

    def _consensus(self) -> None:
        """6.3 step (3) at owner i: z_i = mean over {i} U N_i of (u_i^(v) + w_{v,i}), summed in id order."""
        pos = int(np.searchsorted(np.asarray(self._coupled, dtype=np.int64), self.rid))
        a = self._relax
        vals = np.insert(self._rx_a, pos, a * self._own + (1.0 - a) * self._z_own_last + self._w_own, axis=0)
        self._z_own = vals.sum(axis=0) / vals.shape[0]

    def _two_exchange_update(self, fresh: NDArray[np.bool_]) -> None:
        """6.3 step (4) for the z values received fresh (and the own z), then the local residual terms."""
        rho, a = self._rho, self._relax
        d_own = self._own - self._z_own
        self._w_own = self._w_own + a * self._own + (1.0 - a) * self._z_own_last - self._z_own
        D = self._Y - self._Z
        self._W[fresh] += (a * self._Y + (1.0 - a) * self._Z_last - self._Z)[fresh]
        r = math.sqrt(_sq(d_own) + float((D * D).sum()))
        s2 = _sq(self._z_own - self._z_own_last) + float(((self._Z - self._Z_last) ** 2).sum())
        self._z_own_last, self._Z_last = self._z_own.copy(), self._Z.copy()
        self._record(r_copy=r, r_local=r, s=rho * math.sqrt(s2),
                     y_norm=math.sqrt(_sq(self._own) + float((self._Y ** 2).sum())),
                     z_norm=math.sqrt(_sq(self._z_own) + float((self._Z ** 2).sum())),
                     dual_norm=rho * math.sqrt(_sq(self._w_own) + float((self._W ** 2).sum())))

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
        if self.variant == "one-exchange":
            z_me, z_part = self._own.copy(), self._rx_own.copy()
        else:
            z_me, z_part = self._z_own.copy(), self._Z.copy()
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
        c = self._coupled
        splits = {} if self._ledger is None else self._ledger.carry_over()
        if self.variant == "one-exchange":
            vals = {self.rid: self._own.copy(), **{p: self._rx_own[k].copy() for k, p in enumerate(c)}}
            return AdmmWarm(vals, {p: self._lam[k].copy() for k, p in enumerate(c)},
                            {p: self._mu[k].copy() for k, p in enumerate(c)}, splits)
        vals = {self.rid: self._z_own.copy(), **{p: self._Z[k].copy() for k, p in enumerate(c)}}
        return AdmmWarm(vals, {p: self._W[k].copy() for k, p in enumerate(c)}, {self.rid: self._w_own.copy()},
                        splits)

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
