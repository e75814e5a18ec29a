"""CentralQp (docs/algorithms.md, "The per-step problem", "The control bound and the slack fallback") against an
exact dense active-set solve (daqp) and a KKT check of our own; the loose solve is taken only with its exact KKT
certificate (``kkt_residual``), itself checked on near misses."""

from __future__ import annotations

import math
import warnings

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from scipy.optimize import nnls

from swarm_agents.core import problem
from swarm_agents.core import qp as qp_module
from swarm_agents.core.config import ControlConfig, MethodSpec
from swarm_agents.core.problem import CONNECTIVITY, SAFETY, RowSet
from swarm_agents.core.qp import CentralQp, kkt_residual
from swarm_agents.core.tree import lct

from . import _reference as ref

ALPHA = 0.5
GRID = {4: (2, 2), 12: (4, 3), 48: (8, 6)}


def instance(n: int, seed: int, with_obstacle: bool = True) -> tuple[ControlConfig, MethodSpec, np.ndarray,
                                                                     np.ndarray, np.ndarray, list[int]]:
    """Jittered grid (spacing 0.25), column-block subgroups, random targets; one obstacle beside the grid."""
    rng = np.random.default_rng(seed)
    cols, rows_ = GRID[n]
    gx, gy = np.meshgrid(np.arange(cols) * 0.25, np.arange(rows_) * 0.25)
    x = np.column_stack([gx.ravel(), gy.ravel()])
    x = x - x.mean(0) + rng.uniform(-0.03, 0.03, x.shape)
    n_groups = {4: 2, 12: 2, 48: 4}[n]
    groups = [int(c * n_groups // cols) for c in np.tile(np.arange(cols), rows_)]
    obstacles = ((float(x[:, 0].max() + 0.45), 0.0),) if with_obstacle else ()
    cfg = ControlConfig(alpha_mps=ALPHA, obstacles=obstacles)
    spec = MethodSpec.for_method("central-lct", cfg)
    targets = rng.uniform(-1.5, 1.5, (n, 2))
    u_nom = problem.nominal_control(x, targets, cfg)
    cov = np.tile(ref.COV, (n, 1, 1))
    return cfg, spec, x, cov, u_nom, groups


def rows_for(n: int, seed: int) -> tuple[RowSet, np.ndarray, ControlConfig]:
    cfg, spec, x, cov, u_nom, groups = instance(n, seed)
    edges = problem.candidate_edges(x, cfg.r_comm_m, None)
    weights = problem.edge_weights(cfg, spec, edges, x, cov, u_nom)
    tree = lct(list(range(n)), weights, groups)
    assert tree.status == "ok"
    return problem.build_rows(cfg, spec, x, cov, edges, tree.edges, u_nom=u_nom), u_nom, cfg


def dense_rows(rows: RowSet, n: int) -> tuple[np.ndarray, np.ndarray]:
    """G u + g >= 0 for every barrier row, over the stacked u (2n,)."""
    m, k = rows.n_pair_rows, rows.si.shape[0]
    G = np.zeros((m + k, 2 * n))
    for r in range(m):
        G[r, 2 * rows.pi[r]: 2 * rows.pi[r] + 2] += rows.ai[r]
        G[r, 2 * rows.pj[r]: 2 * rows.pj[r] + 2] += rows.aj[r]
    for r in range(k):
        G[m + r, 2 * rows.si[r]: 2 * rows.si[r] + 2] += rows.sa[r]
    return G, np.concatenate([rows.b, rows.sb])


def kkt(x: np.ndarray, grad: np.ndarray, J: np.ndarray, c: np.ndarray, tol: float = 1e-6) -> int:
    """KKT of min f(x) s.t. c(x) >= 0 (constraint Jacobian J) at x, with our own multipliers.

    Primal feasibility c >= -tol; stationarity grad f = J^T lam with lam >= 0 fitted by non-negative least
    squares on the near-active set; complementary slackness |lam_r c_r| <= tol. Returns the number of active rows.
    """
    assert c.min() >= -tol, c.min()
    active = c <= tol
    lam = np.zeros(c.shape)
    if active.any():
        lam[active], _ = nnls(J[active].T, grad, maxiter=50 * int(active.sum()) + 100)
    scale = max(1.0, float(np.max(np.abs(grad))))
    assert np.max(np.abs(J.T @ lam - grad)) <= 10 * tol * scale
    assert np.all(lam >= 0)
    assert np.max(np.abs(lam * c)) <= tol * scale
    return int(active.sum())


def check_kkt(u: np.ndarray, u_nom: np.ndarray, G: np.ndarray, g: np.ndarray, alpha: float) -> int:
    """KKT of the QP of 6.1: constraints G u + g >= 0 and h - C u >= 0 (8-gon)."""
    n = u.shape[0]
    C, h = ref.octagon_block(n, alpha)
    x = u.reshape(-1)
    return kkt(x, 2.0 * (x - u_nom.reshape(-1)), np.vstack([G, -C]), np.concatenate([G @ x + g, h - C @ x]))


def check_slack_kkt(u: np.ndarray, s: np.ndarray, u_nom: np.ndarray, G: np.ndarray, g: np.ndarray,
                    alpha: float, weight: float) -> None:
    """KKT of the slack QP of 3.7 over (u, s): G u + g + s >= 0, s >= 0, 8-gon hard."""
    n, r = u.shape[0], G.shape[0]
    C, h = ref.octagon_block(n, alpha)
    x = u.reshape(-1)
    J = np.block([[G, np.eye(r)], [np.zeros((r, 2 * n)), np.eye(r)], [-C, np.zeros((8 * n, r))]])
    c = np.concatenate([G @ x + g + s, s, h - C @ x])
    grad = np.concatenate([2.0 * (x - u_nom.reshape(-1)), 2.0 * weight * s])
    kkt(np.concatenate([x, s]), grad, J, c)


CASES = [(4, 0), (4, 1), (12, 2), (12, 3), (12, 4), (48, 5), (48, 6)]


@pytest.mark.parametrize(("n", "seed"), CASES, ids=[f"N{n}-seed{s}" for n, s in CASES])
def test_central_qp_matches_daqp_and_satisfies_kkt(n: int, seed: int) -> None:
    rows, u_nom, cfg = rows_for(n, seed)
    assert (rows.kind == SAFETY).any() and (rows.kind == CONNECTIVITY).any()
    G, g = dense_rows(rows, n)
    u_ref, flag = ref.dense_qp(u_nom, G, g, ALPHA)
    assert flag == 1
    res = CentralQp(ALPHA, cfg.slack_weight).solve(rows, u_nom)
    assert res.status == "optimal"
    assert res.max_slack == 0.0
    assert res.u.shape == (n, 2)
    np.testing.assert_allclose(res.u, u_ref, atol=1e-5, rtol=0)
    n_active = check_kkt(res.u, u_nom, G, g, ALPHA)
    if n >= 12:
        assert n_active > 0  # the instance is not trivially unconstrained
    # the core's own residual evaluation agrees with the dense rows
    pv, sv = rows.residuals(res.u)
    np.testing.assert_allclose(np.concatenate([pv, sv]), G @ res.u.reshape(-1) + g, atol=1e-12)


@pytest.mark.parametrize("case", ["feasible", "infeasible"])
def test_central_qp_solve_emits_no_warnings(case: str) -> None:
    """A solve returns a status; it must neither warn nor (once osqp flips raise_error's default) raise."""
    if case == "feasible":
        rows, u_nom, _ = rows_for(12, 2)
    else:
        rows, u_nom, _ = physical_infeasible_rows()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = CentralQp(ALPHA).solve(rows, u_nom)
    assert res.status == ("optimal" if case == "feasible" else "slack")


def test_instances_exercise_obstacle_rows() -> None:
    rows, _, _ = rows_for(48, 5)
    assert rows.si.shape[0] > 0


# ---------------------------------------------------------------- infeasible instances and the slack QP (3.7)


def contradictory_rows() -> RowSet:
    """Robot 0 must move right at >= 0.3 m/s (row 1) and left at >= 0.2 m/s (row 2); robot 1 must outrun
    robot 2 by 0.8 m/s (row 3, feasible alone); plus an obstacle row on robot 2."""
    s = 1.0 / math.sqrt(2.0)
    pi = np.array([0, 0, 1])
    pj = np.array([3, 3, 2])
    ai = np.array([[1.0, 0.0], [-1.0, 0.0], [s, 0.0]])
    aj = np.array([[0.0, 0.0], [0.0, 0.0], [-s, 0.0]])
    b = np.array([-0.3, -0.2, -0.8 * s])
    kind = np.array([SAFETY, SAFETY, CONNECTIVITY])
    return RowSet(pi, pj, ai, aj, b, kind, np.array([2]), np.array([[0.0, 1.0]]), np.array([0.1]))


def physical_infeasible_rows() -> tuple[RowSet, np.ndarray, ControlConfig]:
    """Two robots 0.19 m apart with R_c = 0.2: C-BOX demands closing at ~0.3 m/s along n, S-LIN allows 0.06."""
    cfg = ControlConfig(alpha_mps=ALPHA, r_comm_m=0.2, conn_split="fixed")  # the docstring's numbers
    spec = MethodSpec.for_method("central-lct", cfg)
    x = np.array([[0.19, 0.0], [0.0, 0.0]])
    cov = np.tile(ref.COV, (2, 1, 1))
    edges = problem.candidate_edges(x, cfg.r_comm_m, None)
    assert edges == [(0, 1)]
    rows = problem.build_rows(cfg, spec, x, cov, edges, edges)
    return rows, np.array([[0.1, 0.0], [-0.1, 0.2]]), cfg


def stretched_fallback_edge() -> tuple[RowSet, np.ndarray]:
    """9a fallback: a kept tree edge at d_hat = 1.2 m > R_c = 0.6 m gets its C-BOX rows only; closing the gap
    at the demanded rate needs |u_i - u_j| > 2 alpha cos(pi/8), so the hard QP is infeasible."""
    cfg = ControlConfig(alpha_mps=ALPHA, conn_split="fixed")
    spec = MethodSpec.for_method("central-lct", cfg)
    x = np.array([[1.2, 0.0], [0.0, 0.0]])
    rows = problem.build_rows(cfg, spec, x, np.tile(ref.COV, (2, 1, 1)), [], [(0, 1)])
    return rows, np.array([[0.1, 0.0], [0.0, 0.2]])


INFEASIBLE = ["contradictory", "physical", "stretched-fallback-edge"]


def infeasible_case(case: str) -> tuple[RowSet, np.ndarray]:
    if case == "contradictory":
        return contradictory_rows(), np.array([[0.1, 0.0], [0.2, 0.1], [0.0, 0.0], [-0.1, 0.3]])
    if case == "physical":
        rows, u_nom, _ = physical_infeasible_rows()
        return rows, u_nom
    return stretched_fallback_edge()


@pytest.mark.parametrize("case", INFEASIBLE)
def test_infeasible_qp_returns_the_slack_qp_solution(case: str) -> None:
    rows, u_nom = infeasible_case(case)
    n = u_nom.shape[0]
    G, g = dense_rows(rows, n)
    _, flag = ref.dense_qp(u_nom, G, g, ALPHA)
    assert flag == -1  # daqp certifies infeasibility of the hard QP
    u_ref, s_ref, sflag = ref.dense_slack_qp(u_nom, G, g, ALPHA, 1e4)
    assert sflag == 1
    res = CentralQp(ALPHA, 1e4).solve(rows, u_nom)
    assert res.status == "slack"
    assert res.max_slack > 1e-3
    assert res.max_slack == pytest.approx(float(s_ref.max()), abs=1e-5)
    np.testing.assert_allclose(res.u, u_ref, atol=1e-5, rtol=0)
    # the control bound stays hard
    C, h = ref.octagon_block(n, ALPHA)
    assert np.all(C @ res.u.reshape(-1) <= h + 1e-6)
    # and the returned u is the u-part of a KKT point of the slack QP (slacks recovered from the rows)
    s = np.maximum(0.0, -(G @ res.u.reshape(-1) + g))
    check_slack_kkt(res.u, s, u_nom, G, g, ALPHA, 1e4)


@pytest.mark.parametrize("case", INFEASIBLE)
def test_slack_qp_reference_satisfies_kkt(case: str) -> None:
    """The daqp slack reference itself is checked by our own KKT code (independent of the core)."""
    rows, u_nom = infeasible_case(case)
    G, g = dense_rows(rows, u_nom.shape[0])
    u_ref, s_ref, _ = ref.dense_slack_qp(u_nom, G, g, ALPHA, 1e4)
    check_slack_kkt(u_ref, s_ref, u_nom, G, g, ALPHA, 1e4)


# ---------------------------------------------------------------- re-use of the OSQP setup


@pytest.mark.parametrize(("n", "seed"), [(12, 7), (48, 8)], ids=["N12-seed7", "N48-seed8"])
def test_repeated_structure_reuses_the_setup_and_matches_a_fresh_solver(n: int, seed: int) -> None:
    rows, u_nom, cfg = rows_for(n, seed)
    rng = np.random.default_rng(seed)
    u_nom2 = problem.barrier.saturate(u_nom + rng.normal(0.0, 0.1, u_nom.shape), ALPHA * math.cos(math.pi / 8))
    rows2 = RowSet(rows.pi, rows.pj, rows.ai, rows.aj, rows.b + rng.uniform(0.0, 0.01, rows.b.shape),
                   rows.kind, rows.si, rows.sa, rows.sb)
    qp = CentralQp(ALPHA, cfg.slack_weight)
    first = qp.solve(rows, u_nom)
    second = qp.solve(rows2, u_nom2)
    third = qp.solve(rows, u_nom)
    assert qp.setups == 1
    assert first.status == second.status == third.status == "optimal"
    fresh = CentralQp(ALPHA, cfg.slack_weight).solve(rows2, u_nom2)
    np.testing.assert_allclose(second.u, fresh.u, atol=1e-7, rtol=0)
    np.testing.assert_allclose(third.u, first.u, atol=1e-7, rtol=0)
    G, g = dense_rows(rows2, n)
    u_ref, _ = ref.dense_qp(u_nom2, G, g, ALPHA)
    np.testing.assert_allclose(second.u, u_ref, atol=1e-5, rtol=0)
    assert not np.allclose(first.u, second.u, atol=1e-4)  # the update really changed the problem


# ---------------------------------------------------------------- solve loose, certify exactly


@pytest.mark.parametrize(("n", "seed"), [(12, 2), (48, 5), (48, 6)], ids=["N12-seed2", "N48-seed5", "N48-seed6"])
def test_a_loose_answer_is_taken_only_when_its_kkt_certificate_holds(n: int, seed: int,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """Either path (the loose polished answer, certified; or the tight solve it goes on to) equals the exact
    dense active-set answer; the certified one to 1e-9, since polishing solves the active set's KKT system."""
    rows, u_nom, cfg = rows_for(n, seed)
    G, g = dense_rows(rows, n)
    u_ref, flag = ref.dense_qp(u_nom, G, g, ALPHA)
    assert flag == 1
    qp = CentralQp(ALPHA, cfg.slack_weight)
    res = qp.solve(rows, u_nom)
    assert res.status == "optimal" and qp.certified_loose + qp.tightened == 1
    tol = 1e-9 if qp.certified_loose else 1e-5
    np.testing.assert_allclose(res.u, u_ref, atol=tol, rtol=0)
    monkeypatch.setattr(qp_module, "_KKT_TOL", -1.0)  # nothing is certified: every solve goes on to tight
    tight_qp = CentralQp(ALPHA, cfg.slack_weight)
    tight = tight_qp.solve(rows, u_nom)
    assert tight_qp.tightened == 1 and tight_qp.certified_loose == 0 and tight.status == "optimal"
    np.testing.assert_allclose(tight.u, u_ref, atol=1e-5, rtol=0)


def test_the_kkt_residual_accepts_the_exact_answer_and_rejects_near_misses() -> None:
    """kkt_residual at the exact answer (daqp's x, and OSQP's polished dual) is ~1e-15; moving x by 1e-6, or
    flipping the sign of one active multiplier, or putting a multiplier on an infinite bound, fails it."""
    rows, u_nom, _ = rows_for(48, 5)
    n = u_nom.shape[0]
    A, lo, hi, _ = qp_module._assemble(rows, n, ALPHA, False)
    q, d = -2.0 * u_nom.reshape(-1), np.full(2 * n, 2.0)
    solver = osqp.OSQP()
    solver.setup(sp.diags(d, format="csc"), q, A, lo, hi, **qp_module._SETTINGS)
    res = solver.solve(raise_error=False)
    assert res.info.status_polish == 1
    G, g = dense_rows(rows, n)
    u_ref, _ = ref.dense_qp(u_nom, G, g, ALPHA)
    x, y = u_ref.reshape(-1), np.asarray(res.y)
    assert kkt_residual(x, y, d, q, A, lo, hi) <= 1e-12
    bumped = x.copy()
    bumped[0] += 1e-6
    assert kkt_residual(bumped, y, d, q, A, lo, hi) > 1e-7
    active = np.flatnonzero(y != 0.0)
    assert active.size > 0
    flipped = y.copy()
    flipped[active[0]] = -flipped[active[0]]
    assert kkt_residual(x, flipped, d, q, A, lo, hi) > 1e-3
    on_inf = y.copy()
    free = np.flatnonzero(np.isinf(hi) & (y == 0.0))[0]
    on_inf[free] = 1e-3
    assert kkt_residual(x, on_inf, d, q, A, lo, hi) == math.inf
