"""The split ledger: each robot's share of every pair row it holds, safe at every C-ADMM iterate (docs/algorithms.md,
"The certified answer").

Theory of operation
-------------------
A pair row a_i^T u_i + a_j^T u_j + b >= 0 is enforced by its two robots as two halves: robot i keeps
a_i^T u_i + c_i >= 0 and robot j keeps a_j^T u_j + c_j >= 0. Whenever c_i + c_j <= b, any pair of commands
that satisfy their own halves satisfies the row. The ledger keeps that sum bounded by b under any message
loss, delay or reordering, at every moment of the protocol:

    c_i = b/2 - given_i + received_i

``given_i`` is the slack robot i has handed to its partner on that row, cumulative; it only grows, and it is
committed *before* the packet that announces it is sent. ``received_i`` is the largest cumulative ``given_j``
that reached robot i. Since every value that reaches i was committed by j, received_i <= given_j and
received_j <= given_i, so c_i + c_j = b - (given_i - received_j) - (given_j - received_i) <= b. A lost packet
wastes slack (until a later packet repeats the cumulative value); it never double-spends it.

A robot gives only what it can afford: one small QP chooses every row's gift so that its own half-rows,
obstacle rows and the 8-gon keep a common point afterwards (:meth:`SplitLedger.give_towards`). Receiving only
loosens. So a
robot whose share was feasible stays feasible, and the command it applies - the solution of its own QP over
its current shares - satisfies its share of every pair row it holds. Together the commands satisfy every pair
row both endpoints hold, whatever the iterate, the round budget or the channel.

Where the slack goes is decided by C-ADMM: the target of a row is the anchored split (section 3.5) at the
robot's current iterate and its partner's last value, s = a_i^T z_i + a_j^T z_j + b and c_i* = s/2 - a_i^T z_i
(both ends compute the same s, summed in canonical order, so the targets of a row sum to b). A robot holding
more than its target gives the difference; the partner that is owed it learns of it with the next packet. When
C-ADMM has converged the shares equal the anchored split, and the answer equals the anchored answer.

The start is the half split (c = b/2 on both ends). If a robot's half split is already infeasible (the current
state violates rows that only a joint move can repair), it gives nothing and applies the least-violating
command of its QP with slacks: that step is reported as ``uncertified``.

Kept out: the ADMM iteration (:mod:`admm`), which rows exist (:mod:`problem`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import daqp
import numpy as np
from numpy.typing import NDArray

from .barrier import octagon
from .localqp import _DAQP_SETTINGS, LocalProblem, LocalQp, _canonical_value

F = NDArray[np.float64]

_BIG = 1e30
_PROX = 1e-3        # proximal weight of the gift QP (makes it strictly convex; the gifts dominate)
_MIN_GIFT = 1e-5    # smaller excesses are not worth a QP (rows are normalised: slack in m/s)
_GIFT_MARGIN = 1e-9  # a gift is committed a hair below the QP's value, against its feasibility tolerance
_RESCUE = 0.2       # extra slack offered on a row whose partner is short (normalised rows: m/s)


class SplitLedger:
    """Robot ``problem.rid``'s shares of its pair rows for one control step (see the module docstring).

    Arrays follow the problem's pair-row order (grouped by partner, :meth:`LocalProblem.rows_of`).
    """

    def __init__(self, problem: LocalProblem, *, alpha: float, slack_weight: float) -> None:
        self.problem = problem
        m = problem.b.shape[0]
        self.given = np.zeros(m)
        self.received = np.zeros(m)
        self.rejected = 0
        self._alpha = float(alpha)
        self._slack_weight = float(slack_weight)
        oa, ou = octagon(alpha)
        k = problem.single_b.shape[0]
        self._A = np.ascontiguousarray(np.concatenate([problem.a_own, problem.single_a, oa], axis=0))
        self._hi = np.concatenate([np.full(m + k, _BIG), ou])
        self._lo_fixed = np.concatenate([-problem.single_b, np.full(8, -_BIG)])
        self._H = 2.0 * np.eye(2)
        self._f = -2.0 * problem.u_nom
        self._m = m
        self._slices = {p: problem.rows_of(p) for p in problem.partners}
        self._partner_list = list(problem.partners)
        self._lengths = [sl.stop - sl.start for sl in self._slices.values()]
        self._point: F | None = None  # the last point found inside our shares (the gift QP's reference)
        self.short = False  # our shares were infeasible at the last gift QP or answer (announced to partners)
        # the gift QP's constraint matrix with a gift column for every pair row (a call takes the columns it
        # needs): row r of a pair row is a_own^T u - g_r
        ga = np.zeros((self._A.shape[0], m + 2))
        ga[np.arange(m), np.arange(m)] = -1.0
        ga[:, m:] = self._A
        self._gift_A = ga
        self._u_cols = np.array([m, m + 1])

    # ------------------------------------------------------------------ shares
    def shares(self) -> F:
        """c (m,): this robot keeps a_own^T u + c >= 0 on every pair row."""
        out: F = 0.5 * self.problem.b - self.given + self.received
        return out

    def all_gifts(self) -> dict[int, F]:
        """partner -> the cumulative slack given on each shared row (what the next packet announces)."""
        return {p: self.given[s].copy() for p, s in self._slices.items()}

    def receive(self, partner: int, gifts: F | None) -> None:
        """Take a partner's announced cumulative gifts (an older or equal announcement changes nothing).

        A vector whose length is not the number of rows we share with that partner is ignored and counted in
        ``rejected``: the two ends hold different rows for that link, so the gift cannot be attributed."""
        s = self._slices.get(partner)
        if s is None or gifts is None:
            return
        if gifts.shape != (s.stop - s.start,):
            self.rejected += 1
            return
        if not math.isfinite(float(gifts.sum())):
            self.rejected += 1
            return
        np.maximum(self.received[s], gifts, out=self.received[s])

    def receive_many(self, announcements: Sequence[tuple[int, F | None]]) -> None:
        """:meth:`receive` for a round's packets, (partner, gifts) in partner order. When every partner sent
        a vector of the right length, all are taken in one vector operation."""
        vecs = [v for _, v in announcements if isinstance(v, np.ndarray) and v.ndim == 1]
        if len(vecs) == len(self._slices) and [p for p, _ in announcements] == self._partner_list \
                and [v.shape[0] for v in vecs] == self._lengths:
            flat = np.concatenate(vecs) if vecs else np.zeros(0)
            if math.isfinite(float(flat.sum())):
                np.maximum(self.received, flat, out=self.received)
                return
        for p, v in announcements:
            self.receive(p, _as_vector(v))

    # ------------------------------------------------------------------ within a step: new rows
    def rebased(self, problem: LocalProblem) -> SplitLedger:
        """This ledger for ``problem``, the same step's rows after a change (the tree agreement ended while
        C-ADMM ran: a link's connectivity rows came or went, a partner was lost).

        A row of the new problem that is bit-identical to a row of the old one with the same partner (the
        k-th such copy matched to the k-th) keeps its ``given`` and ``received``; every other row starts at
        the half split. So no row's ``given`` ever shrinks and no ``received`` grows without its gift, and
        c_i + c_j <= b still holds on every row, whether the partner has switched yet or not. While the two
        ends hold different rows for a link their announcements differ in length and are ignored both ways
        (:meth:`receive`): slack is wasted, never double-spent. The two ends then agree again as soon as both
        switched (the announcements are cumulative)."""
        new = SplitLedger(problem, alpha=self._alpha, slack_weight=self._slack_weight)
        old = self.problem
        new.rejected, new.short = self.rejected, self.short
        if np.array_equal(old.single_a, problem.single_a) and np.array_equal(old.single_b, problem.single_b):
            new._point = self._point  # (the shortcut of give_towards assumes unchanged single-robot rows)
        for p, s_new in new._slices.items():
            s_old = self._slices.get(p)
            if s_old is None:
                continue
            pool: dict[tuple[float, ...], list[int]] = {}
            for r in range(s_old.start, s_old.stop):
                pool.setdefault(_row_key(old, r), []).append(r)
            for r in range(s_new.start, s_new.stop):
                same = pool.get(_row_key(problem, r))
                if same:
                    k = same.pop(0)
                    new.given[r], new.received[r] = self.given[k], self.received[k]
        return new

    # ------------------------------------------------------------------ across steps
    def carry_over(self) -> dict[int, tuple[tuple[int, ...], F]]:
        """partner -> (row kinds, net received - given per row): this step's split, for the next step."""
        kinds = self.problem.row_kind
        if kinds is None:
            return {}
        net = self.received - self.given
        return {p: (tuple(int(k) for k in kinds[s]), net[s].copy()) for p, s in self._slices.items()}

    def warm_start(self, splits: Mapping[int, tuple[tuple[int, ...], F]]) -> float:
        """Re-give, on links whose rows are the same kinds as last step, the net slack we gave last step.

        Only our own gifts are re-committed (a unilateral tightening, checked for feasibility like any gift);
        what we received comes back with the partner's first packet. Returns the slack committed."""
        kinds = self.problem.row_kind
        if kinds is None or not splits:
            return 0.0
        want = np.zeros(self._m)
        for p, s in self._slices.items():
            prev = splits.get(p)
            if prev is None or prev[0] != tuple(int(k) for k in kinds[s]) or prev[1].shape != (s.stop - s.start,):
                continue
            want[s] = np.maximum(-prev[1], 0.0)
        if not (want > 0.0).any():
            return 0.0
        return self.give_towards(self.shares() - want)

    # ------------------------------------------------------------------ targets
    def targets(self, z_own: F, z_partner_per_row: F) -> F:
        """Anchored-split shares s/2 - a_own^T z_own for anchors z_own (2,) and each row's partner value (m,2)."""
        pb = self.problem
        s = _canonical_value(pb.a_own, pb.a_other, pb.b, pb.own_first, z_own, z_partner_per_row)
        out: F = 0.5 * s - (pb.a_own[:, 0] * z_own[0] + pb.a_own[:, 1] * z_own[1])
        return out

    def give_towards(self, target: F, rows: NDArray[np.bool_] | None = None,
                     rescue: NDArray[np.bool_] | None = None) -> float:
        """Give, on the selected rows (default all), as much as we can afford of what we hold above ``target``.

        One small QP decides every row's gift g_r in [0, excess_r] at once: maximise sum g_r subject to our
        halves with the gifts taken out (a_own^T u + c_r - g_r >= 0), our obstacle rows and the 8-gon, with a
        tiny proximal term so the problem is strictly convex. Its solution is a common point of the tightened
        shares, so what is committed is affordable by construction. A robot whose shares are infeasible already
        gives, on each row, at most the slack its least-violating command leaves there. Returns the total slack
        committed."""
        c = self.shares()
        excess = c - target
        if rescue is not None:  # a partner is short of slack: offer it up to _RESCUE more than the target asks
            excess = np.where(rescue, np.maximum(excess, 0.0) + _RESCUE, excess)
        sel = excess > _MIN_GIFT
        if rows is not None:
            sel &= rows
        q = int(sel.sum())
        if q == 0:
            self.short = not self._inside(c)
            return 0.0
        ex = excess[sel]
        idx = np.flatnonzero(sel)
        after = c.copy()
        after[idx] -= ex
        if self._point_holds(after):  # the whole gift leaves the last known point inside our halves: no QP
            self.given[idx] += ex
            self.short = False
            return float(ex.sum())
        # variables x = (g_1..g_q, u_x, u_y); daqp's simple bounds cover the first q (the gifts)
        A = self._gift_A[:, np.concatenate([idx, self._u_cols])]
        lo_rows = self._lo(c)
        blower = np.concatenate([np.zeros(q), lo_rows])
        bupper = np.concatenate([ex, self._hi])
        ref = self._point if self._point is not None else np.zeros(2)
        H = np.full(q + 2, _PROX)
        f = np.concatenate([np.full(q, -1.0), -_PROX * ref])
        sense = np.zeros(q + lo_rows.shape[0], dtype=np.int32)
        x, _, flag, _ = daqp.solve(np.diag(H), f, A, bupper, blower, sense, **_DAQP_SETTINGS)
        x = np.asarray(x, dtype=np.float64)
        if flag not in (1, 2) or not np.isfinite(x).all():
            self.short = True
            # g = 0 is always allowed, so our shares are infeasible already. Give, on each row, the slack our
            # least-violating command leaves there: the violation does not grow, and a partner waiting for this
            # slack can afford the slack we are owed (otherwise two robots could each wait for the other).
            u_soft = self._soft(c)
            room = self.problem.a_own[idx] @ u_soft + c[idx]
            g = np.where(room > _MIN_GIFT, np.minimum(room, ex) * (1.0 - _GIFT_MARGIN), 0.0)
            self.given[idx] += g
            return float(g.sum())
        self.short = False
        g = np.clip(x[:q], 0.0, ex)
        g = np.where(g > _MIN_GIFT, g * (1.0 - _GIFT_MARGIN), 0.0)
        self.given[idx] += g
        self._point = x[q:].copy()
        return float(g.sum())

    def _point_holds(self, c: F) -> bool:
        """Whether the last point found inside our halves is inside the halves of shares c too (the obstacle
        rows and the 8-gon do not change within a step, so it satisfies those already)."""
        p = self._point
        return p is not None and bool((self.problem.a_own @ p + c >= 0.0).all())

    def _inside(self, c: F) -> bool:
        """Whether shares c have a common point with the obstacle rows and the 8-gon (remembered)."""
        if self._point_holds(c):
            return True
        x, ok = self._solve(c)
        if ok:
            self._point = x
        return ok

    # ------------------------------------------------------------------ answers
    def _lo(self, c: F) -> F:
        return np.concatenate([-c, self._lo_fixed])

    def _solve(self, c: F) -> tuple[F, bool]:
        lo = self._lo(c)
        sense = np.zeros(lo.shape[0], dtype=np.int32)
        x, _, flag, _ = daqp.solve(self._H, self._f, self._A, self._hi, lo, sense, **_DAQP_SETTINGS)
        x = np.asarray(x, dtype=np.float64)
        return x, bool(flag in (1, 2) and np.isfinite(x).all())

    def answer(self) -> tuple[F, bool]:
        """The command: argmin |u - u_nom|^2 over our shares, obstacle rows and the 8-gon; True when it
        satisfies them all (certified). Otherwise the least-violating command (slacks on the barrier rows)."""
        c = self.shares()
        x, ok = self._solve(c)
        self.short = not ok
        if ok:
            self._point = x
            return x, True
        return self._soft(c), False

    def _soft(self, c: F) -> F:
        """The least-violating command for shares c: slacks on the barrier rows (LocalQp's fallback)."""
        lo = self._lo(c)
        n_soft = self._m + self.problem.single_b.shape[0]
        hi = np.where(self._hi >= _BIG, np.inf, self._hi)
        lo = np.where(lo <= -_BIG, -np.inf, lo)
        qp = LocalQp(np.full(2, 2.0), self._A, lo, hi, n_soft=n_soft, backend="daqp",
                     slack_weight=self._slack_weight)
        return qp.solve(self._f).x.copy()

    def values_at(self, u: F) -> F:
        """Our halves a_own^T u + c (m,) at command u (tests and diagnostics)."""
        out: F = self.problem.a_own @ u + self.shares()
        return out


def _row_key(problem: LocalProblem, r: int) -> tuple[float, ...]:
    """Pair row ``r`` of ``problem`` as exact values: the same row rebuilt from the same estimates is equal."""
    a, o = problem.a_own[r], problem.a_other[r]
    return (float(a[0]), float(a[1]), float(o[0]), float(o[1]), float(problem.b[r]), float(problem.own_first[r]))


def _as_vector(v: object) -> F | None:
    """A partner's gift announcement as a float64 vector, or None when absent or not a flat vector."""
    if v is None:
        return None
    try:
        out = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return out if out.ndim == 1 else None


def row_partner_values(problem: LocalProblem, values: Mapping[int, F]) -> F:
    """(m,2): for each pair row, ``values`` of that row's partner (zeros for a partner not in ``values``)."""
    out = np.zeros((problem.b.shape[0], 2))
    for p in problem.partners:
        v = values.get(p)
        if v is not None:
            out[problem.rows_of(p)] = v
    return out


__all__ = ["SplitLedger", "row_partner_values"]
