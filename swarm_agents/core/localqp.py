"""One robot's share of the coupled QP, and the small QP solver C-ADMM calls every iteration.

What is here (docs/algorithms.md, "Splitting a pair row", "The control bound and the slack fallback",
"C-ADMM"; section numbers below: "Section numbers in the code"):

- :class:`LocalProblem`: the rows one robot holds for one control step, re-oriented so that the robot's own
  coefficient comes first, grouped by partner, plus its single-robot (obstacle) rows.
- :func:`admm_constraints`: the constraint set C_i of 6.2 on the stacked variable
  y_i = (u_i^(i), u_p1^(i), u_p2^(i), ...) (own control, then one copy per coupled partner in id order):
  every coupled pair row on (own, copy) with its constant tightened by delta (6.6.1), half-split rows (3.5,
  theta = 1/2) for partners that fell back, the own obstacle rows, and the inscribed 8-gon (3.7) on the own
  control and on every copy.
- :func:`anchored_constraints`: the anchored split of 3.5 / 6.6.3 on the own control only (untightened).
- :class:`LocalQp`: min 1/2 x^T diag(h) x + f^T x s.t. lo <= A x <= hi, set up once per structure and
  re-solved with a new f each iteration. Backends ``daqp`` (dense dual active set; exact, H and A cached,
  warm-started from the previous active set) and ``osqp`` (set up once, ``update(q=...)``, warm-started).
  A solve returns a status, never raises: if the QP is infeasible it is re-solved, now and for the rest of
  its life, with one slack s_r >= 0 per barrier row at cost ``slack_weight * sum s_r^2`` (3.7, 6.6.5); if
  that fails too the solution is x = 0 with status ``failed``.

Kept out: the ADMM iteration itself (:mod:`admm`), which rows exist (:mod:`problem`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import daqp
import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from .barrier import octagon
from .problem import RowSet

F = NDArray[np.float64]
I = NDArray[np.int64]
B = NDArray[np.bool_]
Backend = Literal["daqp", "osqp"]
LocalStatus = Literal["solved", "slack", "failed"]

_DAQP_SETTINGS: dict[str, Any] = dict(primal_tol=1e-10, iter_limit=2000)
_OSQP_SETTINGS: dict[str, Any] = dict(verbose=False, eps_abs=1e-10, eps_rel=1e-10, eps_prim_inf=1e-9,
                                      eps_dual_inf=1e-9, polishing=False, max_iter=50000, warm_starting=True)


@dataclass(frozen=True, eq=False)
class LocalProblem:
    """Robot ``rid``'s data for one control step.

    Pair rows (m of them) are sorted by partner (stable, so each partner's rows keep the RowSet order) and
    written from the robot's side: ``a_own^T u_rid + a_other^T u_partner + b >= 0``. ``own_first[r]`` is
    True when rid was the first endpoint (pi) of the original row, so the canonical row can be rebuilt
    bit-identically on both ends. Shapes: u_nom (2,), row_partner (m,), a_own, a_other (m,2), b (m,),
    single_a (k,2), single_b (k,).
    """

    rid: int
    u_nom: F
    partners: tuple[int, ...]
    row_partner: I
    a_own: F
    a_other: F
    b: F
    own_first: B
    single_a: F
    single_b: F
    row_kind: I | None = None  # SAFETY / CONNECTIVITY per pair row (problem.py), None when unknown

    @classmethod
    def from_rows(cls, rid: int, rows: RowSet, u_nom_i: F) -> LocalProblem:
        """Select the rows of ``rows`` that involve robot ``rid`` (pi == rid or pj == rid, or si == rid)."""
        first = rows.pi == rid
        second = rows.pj == rid
        sel = np.flatnonzero(first | second)
        partner = np.where(first[sel], rows.pj[sel], rows.pi[sel]).astype(np.int64)
        order = np.argsort(partner, kind="stable")
        sel, partner = sel[order], partner[order]
        own_first = first[sel]
        a_own = np.where(own_first[:, None], rows.ai[sel], rows.aj[sel])
        a_other = np.where(own_first[:, None], rows.aj[sel], rows.ai[sel])
        single = rows.si == rid
        return cls(rid=int(rid), u_nom=np.array(u_nom_i, dtype=np.float64).reshape(2),
                   partners=tuple(int(p) for p in np.unique(partner)), row_partner=partner,
                   a_own=a_own, a_other=a_other, b=rows.b[sel].copy(), own_first=own_first,
                   single_a=rows.sa[single].copy(), single_b=rows.sb[single].copy(),
                   row_kind=rows.kind[sel].copy())

    def rows_of(self, partner: int) -> slice:
        """The contiguous block of pair rows shared with ``partner``."""
        lo = int(np.searchsorted(self.row_partner, partner, side="left"))
        hi = int(np.searchsorted(self.row_partner, partner, side="right"))
        return slice(lo, hi)

    def pair_values(self, u_own: F, u_partner: Mapping[int, F]) -> F:
        """Untightened pair-row values a_own^T u_own + a_other^T u_p + b (m,), in canonical (pi, pj) order."""
        out = np.empty(self.b.shape[0])
        for p in self.partners:
            s = self.rows_of(p)
            out[s] = _canonical_value(self.a_own[s], self.a_other[s], self.b[s], self.own_first[s],
                                      u_own, np.asarray(u_partner[p], dtype=np.float64))
        return out


def _canonical_value(a_own: F, a_other: F, b: F, own_first: B, z_own: F, z_other: F) -> F:
    """a_pi^T z_pi + a_pj^T z_pj + b, summed in the canonical order so both endpoints get the same bits.
    ``z_other`` is the partner's value (2,), or one per row (m,2)."""
    po = a_own[:, 0] * z_own[0] + a_own[:, 1] * z_own[1]
    pt = a_other[:, 0] * z_other[..., 0] + a_other[:, 1] * z_other[..., 1]
    out: F = np.where(own_first, po + pt, pt + po) + b
    return out


def _octagon_block(n_slots: int, alpha: float) -> tuple[F, F, F]:
    """8-gon rows (8 n_slots, 2 n_slots) on every 2-vector slot: A x <= alpha cos(pi/8) (3.7)."""
    oa, ou = octagon(alpha)
    A = np.zeros((8 * n_slots, 2 * n_slots))
    for s in range(n_slots):
        A[8 * s: 8 * s + 8, 2 * s: 2 * s + 2] = oa
    return A, np.full(8 * n_slots, -np.inf), np.tile(ou, n_slots)


def admm_constraints(problem: LocalProblem, coupled: Sequence[int], half: Sequence[int], *, alpha: float,
                     delta: float) -> tuple[F, F, F, int]:
    """Rows of C_i (6.2) on y = (own, copies of ``coupled`` in the given order): returns A, lo, hi, n_soft.

    Coupled partner p, pair row r:  a_own^T u_own + a_other^T u_p^(i) >= -(b - delta)      (6.6.1)
    Half-split partner p:            a_own^T u_own >= -b / 2                                  (3.5)
    Obstacle row:                    a^T u_own >= -b
    8-gon on own and on every copy:  (cos t_l, sin t_l)^T v <= alpha cos(pi/8)              (3.7)
    The first ``n_soft`` rows are the barrier rows (softened by the slack fallback).
    """
    n_slots = 1 + len(coupled)
    blocks: list[F] = []
    los: list[F] = []
    for slot, p in enumerate(coupled, start=1):
        s = problem.rows_of(p)
        blk = np.zeros((s.stop - s.start, 2 * n_slots))
        blk[:, 0:2] = problem.a_own[s]
        blk[:, 2 * slot: 2 * slot + 2] = problem.a_other[s]
        blocks.append(blk)
        los.append(-(problem.b[s] - delta))
    for p in half:
        s = problem.rows_of(p)
        blk = np.zeros((s.stop - s.start, 2 * n_slots))
        blk[:, 0:2] = problem.a_own[s]
        blocks.append(blk)
        los.append(-0.5 * problem.b[s])
    blk = np.zeros((problem.single_b.shape[0], 2 * n_slots))
    blk[:, 0:2] = problem.single_a
    blocks.append(blk)
    los.append(-problem.single_b)
    A_bar = np.concatenate(blocks, axis=0)
    n_soft = A_bar.shape[0]
    A_oct, lo_oct, hi_oct = _octagon_block(n_slots, alpha)
    A = np.ascontiguousarray(np.concatenate([A_bar, A_oct], axis=0))
    lo = np.concatenate([*los, lo_oct])
    hi = np.concatenate([np.full(n_soft, np.inf), hi_oct])
    return A, lo, hi, n_soft


def anchored_constraints(problem: LocalProblem, anchors: Mapping[int, tuple[F, F]], half: Sequence[int], *,
                         alpha: float) -> tuple[F, F, F, int]:
    """Anchored split (3.5, 6.6.3) on the own control: returns A (r,2), lo, hi, n_soft.

    For a partner p with shared anchors (z_own, z_p) and each untightened pair row, with
    s = a_pi^T z_pi + a_pj^T z_pj + b:   a_own^T u >= a_own^T z_own - s/2.
    Half-split partners keep a_own^T u >= -b/2; then the own obstacle rows and the 8-gon.
    """
    blocks: list[F] = []
    los: list[F] = []
    for p in problem.partners:
        s = problem.rows_of(p)
        a = problem.a_own[s]
        if p in anchors:
            z_own, z_p = anchors[p]
            sv = _canonical_value(a, problem.a_other[s], problem.b[s], problem.own_first[s], z_own, z_p)
            blocks.append(a)
            los.append(a[:, 0] * z_own[0] + a[:, 1] * z_own[1] - 0.5 * sv)
        elif p in half:
            blocks.append(a)
            los.append(-0.5 * problem.b[s])
        else:
            raise ValueError(f"partner {p}: neither anchored nor half-split")
    blocks.append(problem.single_a)
    los.append(-problem.single_b)
    A_bar = np.concatenate(blocks, axis=0)
    n_soft = A_bar.shape[0]
    A_oct, lo_oct, hi_oct = _octagon_block(1, alpha)
    A = np.ascontiguousarray(np.concatenate([A_bar, A_oct], axis=0))
    return A, np.concatenate([*los, lo_oct]), np.concatenate([np.full(n_soft, np.inf), hi_oct]), n_soft


@dataclass(frozen=True)
class LocalSolution:
    """x (n,) and the status: solved | slack (soft fallback in use) | failed (x = 0)."""

    x: F
    status: LocalStatus


class LocalQp:
    """min 1/2 x^T diag(h) x + f^T x  s.t.  lo <= A x <= hi, for a fixed (h, A, lo, hi) and changing f.

    The first ``n_soft`` rows are barrier rows; once the QP proves infeasible (and ``allow_slack``) they get slacks
    (cost ``slack_weight * sum s^2``, s >= 0) for the rest of the object's life, the other rows (8-gon)
    stay hard. Both backends solve the same problem; ``daqp`` is exact (active set), ``osqp`` polished.
    """

    def __init__(self, h: F, A: F, lo: F, hi: F, *, n_soft: int, backend: Backend, slack_weight: float,
                 allow_slack: bool = True) -> None:
        if backend not in ("daqp", "osqp"):
            raise ValueError(f"backend: daqp or osqp, got {backend!r}")
        self.backend: Backend = backend
        self.n = int(h.shape[0])
        self._slack_weight = float(slack_weight)
        self._n_soft = int(n_soft)
        self._allow_slack = allow_slack
        self._h, self._A, self._lo, self._hi = (np.asarray(h, np.float64), np.asarray(A, np.float64),
                                                np.asarray(lo, np.float64), np.asarray(hi, np.float64))
        self.slack_mode = False
        self._setup(self._h, self._A, self._lo, self._hi)

    @property
    def data(self) -> tuple[F, F, F, F, int]:
        """(h, A, lo, hi, n_soft) as given at construction (before any slack fallback)."""
        return self._h, self._A, self._lo, self._hi, self._n_soft

    def with_backend(self, backend: Backend) -> LocalQp:
        """A fresh solver for the same QP with another backend (benchmarks, cross-checks)."""
        return LocalQp(self._h, self._A, self._lo, self._hi, n_soft=self._n_soft, backend=backend,
                       slack_weight=self._slack_weight, allow_slack=self._allow_slack)

    def _setup(self, h: F, A: F, lo: F, hi: F) -> None:
        self._cur = (h, np.ascontiguousarray(A), lo, hi)
        if self.backend == "daqp":
            self._H = np.ascontiguousarray(np.diag(h))
            self._sense = np.zeros(A.shape[0], dtype=np.int32)
        else:
            self._osqp = osqp.OSQP()
            self._osqp.setup(sp.diags(h, format="csc"), np.zeros(h.shape[0]), sp.csc_matrix(A), lo, hi,
                             **_OSQP_SETTINGS)

    def _enter_slack_mode(self) -> None:
        ns, n = self._n_soft, self.n
        m = self._A.shape[0]
        A = np.zeros((m + ns, n + ns))
        A[:m, :n] = self._A
        A[:ns, n:] = np.eye(ns)
        A[m:, n:] = np.eye(ns)
        h = np.concatenate([self._h, np.full(ns, 2.0 * self._slack_weight)])
        lo = np.concatenate([self._lo, np.zeros(ns)])
        hi = np.concatenate([self._hi, np.full(ns, np.inf)])
        self.slack_mode = True
        self._setup(h, A, lo, hi)

    def _raw(self, f: F) -> tuple[F, bool]:
        _, A, lo, hi = self._cur
        if self.backend == "daqp":
            x, _, flag, info = daqp.solve(self._H, f, A, hi, lo, self._sense.copy(), **_DAQP_SETTINGS)
            if flag not in (1, 2) and self._sense.any():  # retry cold before giving up
                x, _, flag, info = daqp.solve(self._H, f, A, hi, lo, np.zeros_like(self._sense), **_DAQP_SETTINGS)
            ok = flag in (1, 2)
            if ok:  # warm start the next solve from this active set: bit 1 active, bit 2 at the lower bound
                lam = np.asarray(info["lam"], dtype=np.float64)
                sense = np.zeros(lam.shape[0], dtype=np.int32)
                sense[lam > 0.0] = 1
                sense[lam < 0.0] = 3
                self._sense = sense
            return np.asarray(x, dtype=np.float64), ok
        self._osqp.update(q=f)
        res = self._osqp.solve(raise_error=False)
        ok = res.info.status_val in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        return np.asarray(res.x, dtype=np.float64), ok

    def solve(self, f: F) -> LocalSolution:
        """Solve for the linear term f (n,); falls back to slacks, then to x = 0 (6.6.5)."""
        f = np.ascontiguousarray(f, dtype=np.float64)
        if not self.slack_mode:
            x, ok = self._raw(f)
            if ok and np.all(np.isfinite(x)):
                return LocalSolution(x, "solved")
            if not self._allow_slack:
                return LocalSolution(np.zeros(self.n), "failed")
            self._enter_slack_mode()
        fs = np.concatenate([f, np.zeros(self._n_soft)])
        x, ok = self._raw(fs)
        if ok and np.all(np.isfinite(x)):
            return LocalSolution(x[: self.n].copy(), "slack")
        return LocalSolution(np.zeros(self.n), "failed")
