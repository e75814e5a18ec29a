"""The centralised QP and its soft-slack fallback, solved with OSQP (docs/algorithms.md, "The per-step problem",
"The control bound and the slack fallback").

    min sum_i |u_i - u_nom_i|^2   s.t.  pair rows, obstacle rows, 8-gon bound on every u_i

OSQP is set up once per sparsity structure and updated (q, A values, bounds) while the structure repeats,
warm-started. It first stops at a loose tolerance; its polished answer is taken only with an exact KKT
certificate (:func:`kkt_residual`), otherwise it goes on to the tight tolerance (docs/algorithms.md, "The
per-step problem"). A solve returns a status; infeasibility is a result, not an exception: the same QP is
re-solved with one slack s_r >= 0 per barrier row at cost ``slack_weight * sum s_r^2``, the control bound
kept hard. Kept out: which rows exist (:mod:`problem`).
"""

from __future__ import annotations

import math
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
QpStatus = Literal["optimal", "slack", "failed"]

_SETTINGS: dict[str, Any] = dict(verbose=False, eps_abs=1e-7, eps_rel=1e-7, eps_prim_inf=1e-5,
                                 eps_dual_inf=1e-5, polishing=True, max_iter=10000, warm_starting=True,
                                 check_termination=10)

# Solve loose, certify exactly: OSQP first stops at _LOOSE_EPS; its polished answer (the KKT system of the
# guessed active set) is taken only if it passes an exact KKT check (_KKT_TOL), else OSQP goes on from there to
# the tight tolerances above. Polishing is exact when the guess is right (residuals ~1e-16); a wrong guess
# leaves residuals of 1e-9 to 1e-3 even where OSQP reports the polish a success (measured, docs/benchmarks.md,
# "Scale (`swarm bench scale`)").
_LOOSE_EPS = 1e-3
_LOOSE_SETTINGS: dict[str, Any] = {**_SETTINGS, "eps_abs": _LOOSE_EPS, "eps_rel": _LOOSE_EPS}
_KKT_TOL = 1e-9

# The slack QP is badly conditioned (penalty 1e4 against unit cost): a stiffer rho converges ~2x faster.
_SLACK_SETTINGS: dict[str, Any] = {**_SETTINGS, "eps_abs": 1e-6, "eps_rel": 1e-6, "rho": 10.0,
                                   "adaptive_rho_interval": 25, "max_iter": 20000}
_DAQP_MAX_VARS = 1500


class _DaqpInfo:
    def __init__(self, flag: int) -> None:
        self.status_val = osqp.SolverStatus.OSQP_SOLVED if flag in (1, 2) else osqp.SolverStatus.OSQP_UNSOLVED
        self.iter = 0


class _DaqpResult:
    """daqp's answer dressed as an OSQP result (x, info.status_val, info.iter)."""

    def __init__(self, x: F, flag: int) -> None:
        self.x = x
        self.info = _DaqpInfo(flag)


@dataclass(frozen=True)
class QpResult:
    """u (N,2); status optimal | slack (soft fallback used) | failed (u = 0 applied); slack (m+k,) or None."""

    u: F
    status: QpStatus
    iterations: int
    max_slack: float


def _assemble(rows: RowSet, n: int, alpha: float, with_slack: bool,
              slack_scale: float = 1.0) -> tuple[sp.csc_matrix, F, F, int]:
    """Stack barrier rows, then the 8-gon rows; optional slack columns. Returns A, l, u, n_barrier."""
    m, k = rows.n_pair_rows, rows.si.shape[0]
    nb = m + k
    oct_a, oct_u = octagon(alpha)
    r_pair = np.repeat(np.arange(m), 4)
    c_pair = np.stack([2 * rows.pi, 2 * rows.pi + 1, 2 * rows.pj, 2 * rows.pj + 1], axis=1).reshape(-1)
    v_pair = np.concatenate([rows.ai, rows.aj], axis=1).reshape(-1)
    r_s = m + np.repeat(np.arange(k), 2)
    c_s = np.stack([2 * rows.si, 2 * rows.si + 1], axis=1).reshape(-1)
    v_s = rows.sa.reshape(-1)
    robots = np.arange(n)
    r_o = nb + (robots[:, None] * 8 + np.arange(8)[None, :]).repeat(2, axis=1).reshape(-1)
    c_o = np.tile(np.array([0, 1]), 8 * n) + np.repeat(2 * robots, 16)
    v_o = np.tile(oct_a.reshape(-1), n)
    rr, cc, vv = [r_pair, r_s, r_o], [c_pair, c_s, c_o], [v_pair, v_s, v_o]
    n_var = 2 * n
    if with_slack:  # slack column scaled by 1/sqrt(W): cost sum t^2 on t = sqrt(W) s keeps P = 2 I
        rr.append(np.arange(nb))
        cc.append(2 * n + np.arange(nb))
        vv.append(np.full(nb, slack_scale))
        rr.append(nb + 8 * n + np.arange(nb))  # s >= 0
        cc.append(2 * n + np.arange(nb))
        vv.append(np.ones(nb))
        n_var += nb
    n_rows = nb + 8 * n + (nb if with_slack else 0)
    A = sp.csc_matrix((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))), shape=(n_rows, n_var))
    lo = np.concatenate([-rows.b, -rows.sb, np.full(8 * n, -np.inf)] + ([np.zeros(nb)] if with_slack else []))
    hi = np.concatenate([np.full(nb, np.inf), np.tile(oct_u, n)] + ([np.full(nb, np.inf)] if with_slack else []))
    return A, lo, hi, nb


def kkt_residual(x: F, y: F, diag: F, q: F, A: sp.csc_matrix, lo: F, hi: F) -> float:
    """The largest violation of the KKT conditions of min x'diag(d)x/2 + q'x s.t. lo <= Ax <= hi at primal x and
    OSQP's dual y (y > 0: the upper bound is active, y < 0: the lower): primal feasibility, stationarity
    d x + q + A'y = 0, and complementarity with the right sign (a multiplier on an infinite bound is inf)."""
    ax = A @ x
    prim = max(float(np.max(lo - ax, initial=0.0)), float(np.max(ax - hi, initial=0.0)))
    stat = float(np.max(np.abs(diag * x + q + A.T @ y), initial=0.0))
    up, dn = y > 0.0, y < 0.0
    with np.errstate(invalid="ignore"):
        comp = max(float(np.max(y[up] * (hi[up] - ax[up]), initial=0.0)),
                   float(np.max(-y[dn] * (ax[dn] - lo[dn]), initial=0.0)))
    out = max(prim, stat, comp)
    return out if math.isfinite(out) else math.inf


class CentralQp:
    """OSQP for the swarm-wide QP, re-used across steps while the row structure repeats."""

    def __init__(self, alpha: float, slack_weight: float = 1e4) -> None:
        self.alpha = alpha
        self.slack_weight = slack_weight
        self._solver: osqp.OSQP | None = None
        self._structure: tuple[int, bytes] | None = None
        self.setups = 0
        self.certified_loose = 0  # solves answered by the loose, KKT-certified polish
        self.tightened = 0        # solves that went on to the tight tolerances

    def _solve(self, rows: RowSet, u_nom: F, with_slack: bool) -> tuple[Any, int]:
        n = u_nom.shape[0]
        A, lo, hi, nb = _assemble(rows, n, self.alpha, with_slack, 1.0 / np.sqrt(self.slack_weight))
        q = -2.0 * u_nom.reshape(-1)
        diag = np.full(2 * n, 2.0)
        if with_slack:
            q = np.concatenate([q, np.zeros(nb)])
            diag = np.concatenate([diag, np.full(nb, 2.0)])
            if A.shape[1] <= _DAQP_MAX_VARS:  # exact dense active set: ~50 ms at N = 48
                x, _, flag, _ = daqp.solve(np.diag(diag), q, A.toarray(), np.where(np.isinf(hi), 1e30, hi),
                                           np.where(np.isinf(lo), -1e30, lo))
                return _DaqpResult(np.asarray(x), int(flag)), nb
            solver = osqp.OSQP()
            solver.setup(sp.diags(diag, format="csc"), q, A, lo, hi, **_SLACK_SETTINGS)
            self.setups += 1
            return solver.solve(raise_error=False), nb
        key = (n, A.indices.tobytes() + A.indptr.tobytes())
        if self._solver is None or key != self._structure:
            self._solver = osqp.OSQP()
            self._solver.setup(sp.diags(diag, format="csc"), q, A, lo, hi, **_LOOSE_SETTINGS)
            self._structure = key
            self.setups += 1
        else:
            self._solver.update(q=q, l=lo, u=hi, Ax=A.data)
            self._solver.update_settings(eps_abs=_LOOSE_EPS, eps_rel=_LOOSE_EPS)
        res = self._solver.solve(raise_error=False)
        if res.info.status_val == osqp.SolverStatus.OSQP_SOLVED and res.info.status_polish == 1 \
                and kkt_residual(res.x, res.y, diag, q, A, lo, hi) <= _KKT_TOL:
            self.certified_loose += 1
            return res, nb
        # not certified: go on (warm, from the loose iterate) to the tight tolerances
        self._solver.update_settings(eps_abs=_SETTINGS["eps_abs"], eps_rel=_SETTINGS["eps_rel"])
        self.tightened += 1
        return self._solver.solve(raise_error=False), nb

    def solve(self, rows: RowSet, u_nom: F) -> QpResult:
        """Solve for u (N,2); fall back to the slack QP, then to u = 0 (flagged ``failed``)."""
        n = u_nom.shape[0]
        res, _ = self._solve(rows, u_nom, with_slack=False)
        if res.info.status_val in (osqp.SolverStatus.OSQP_SOLVED,):
            return QpResult(np.asarray(res.x[: 2 * n]).reshape(n, 2), "optimal", int(res.info.iter), 0.0)
        res, _ = self._solve(rows, u_nom, with_slack=True)
        ok = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
              osqp.SolverStatus.OSQP_MAX_ITER_REACHED)
        if res.info.status_val in ok and np.all(np.isfinite(res.x)):
            # an unfinished slack solve is still the best available compromise; the step is flagged anyway
            x = np.asarray(res.x)
            slack = float(np.max(x[2 * n:], initial=0.0)) / np.sqrt(self.slack_weight)
            return QpResult(x[: 2 * n].reshape(n, 2), "slack", int(res.info.iter), slack)
        return QpResult(np.zeros((n, 2)), "failed", int(res.info.iter), float("nan"))
