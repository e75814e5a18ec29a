"""Monte-Carlo check of the chance constraints (docs/algorithms.md, "The Monte-Carlo check", and the meaning of a
chance constraint in "Notation and conventions").

For every feasible u of a certified row set, the posterior probability that the true-state CBF condition
holds must be at least sigma. The test draws measured positions, builds the rows with the core, picks
controls on the boundary of the row set (random unit direction per robot, largest t <= alpha keeping
every row >= 0, closed form) and the QP solution for a random nominal control, then samples M true
positions x = x_hat - eps, eps ~ N(0, Sigma), and evaluates the true-state condition with this file's own
code. Faithful rows (F-S, F-C) are reported with ``print`` (run ``pytest -s``), not asserted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_agents.core import barrier

from . import _reference as ref

SIGMA = 0.9
M = 100_000
ALPHA = 0.5
SE = math.sqrt(SIGMA * (1.0 - SIGMA) / M)
GAMMAS = (1.0, 2.0, 5.0, 20.0)
SEEDS = range(5)
R_S, R_O = 0.06, 0.23
COV = ref.COV
L = np.linalg.cholesky(COV)
Z = ref.quantile(SIGMA)
CONSTRUCTIONS = ("slin", "olin", "cbox-rc0.6", "cbox-rc0.8")


def unit(rng: np.random.Generator) -> np.ndarray:
    th = rng.uniform(0.0, 2.0 * math.pi)
    return np.array([math.cos(th), math.sin(th)])


def boundary_scale(ai: np.ndarray, aj: np.ndarray | None, b: np.ndarray, di: np.ndarray,
                   dj: np.ndarray | None) -> tuple[float, bool]:
    """Largest t <= alpha with every row a_i^T (t d_i) + a_j^T (t d_j) + b >= 0 (needs b >= 0); and whether a
    row rather than alpha stops it."""
    slope = ai @ di + (0.0 if aj is None else aj @ dj)
    t = ALPHA
    lim = np.where(slope < 0, b / np.where(slope < 0, -slope, 1.0), np.inf)
    t_row = float(np.min(lim))
    return (t_row, True) if t_row < t else (t, False)


def noise(rng: np.random.Generator) -> np.ndarray:
    return rng.standard_normal((M, 2)) @ L.T


def qp_control(rng: np.random.Generator, G: np.ndarray, g: np.ndarray, n: int) -> np.ndarray:
    """QP solution (daqp) for a random nominal control of norm <= alpha cos(pi/8)."""
    u_nom = np.stack([rng.uniform(0.0, ALPHA * math.cos(math.pi / 8)) * unit(rng) for _ in range(n)])
    u, flag = ref.dense_qp(u_nom, G, g, ALPHA)
    assert flag == 1
    assert np.all(G @ u.reshape(-1) + g >= -1e-9)
    return u


# ---------------------------------------------------------------- one case per construction


def _pair(rng: np.random.Generator, d_lo: float, d_hi: float, d: float | None = None) -> tuple[np.ndarray, ...]:
    xj = rng.uniform(-1.0, 1.0, 2)
    d = rng.uniform(d_lo, d_hi) if d is None else d
    return xj + d * unit(rng), xj


def _p_slin(xi: np.ndarray, xj: np.ndarray, ui: np.ndarray, uj: np.ndarray, gamma: float,
            ei: np.ndarray, ej: np.ndarray) -> float:
    n = (xi - xj) / np.linalg.norm(xi - xj)  # frozen measured direction
    xij = (xi - ei) - (xj - ej)
    c = n @ (ui - uj) + gamma * (xij @ n - R_S)
    return float(np.mean(c >= 0))


def _p_olin(xi: np.ndarray, xo: np.ndarray, ui: np.ndarray, gamma: float, ei: np.ndarray) -> float:
    n = (xi - xo) / np.linalg.norm(xi - xo)
    c = n @ ui + gamma * ((xi - ei - xo) @ n - R_O)
    return float(np.mean(c >= 0))


def _p_conn(xi: np.ndarray, xj: np.ndarray, ui: np.ndarray, uj: np.ndarray, gamma: float, r_c: float,
            ei: np.ndarray, ej: np.ndarray) -> float:
    xij = (xi - ei) - (xj - ej)
    c = -2.0 * xij @ (ui - uj) + gamma * (r_c**2 - np.einsum("mk,mk->m", xij, xij))
    return float(np.mean(c >= 0))


def _p_fs(xi: np.ndarray, xj: np.ndarray, ui: np.ndarray, uj: np.ndarray, gamma: float,
          ei: np.ndarray, ej: np.ndarray) -> float:
    xij = (xi - ei) - (xj - ej)
    c = 2.0 * xij @ (ui - uj) + gamma * (np.einsum("mk,mk->m", xij, xij) - R_S**2)
    return float(np.mean(c >= 0))


def run_case(construction: str, gamma: float, rng: np.random.Generator) -> list[tuple[str, float, bool]]:
    """Build rows for one random case and return (control kind, p_hat, row active) for each test control."""
    cov = COV[None]
    out: list[tuple[str, float, bool]] = []
    if construction == "olin":
        xo = rng.uniform(-1.0, 1.0, 2)
        while True:
            xi = xo + rng.uniform(R_O + 0.12, R_O + 0.5) * unit(rng)
            a, b = barrier.olin(xi[None], cov, xo[None], R_O, gamma, SIGMA)
            if b[0] >= 0:
                break
        ei = noise(rng)
        for k in range(2):
            di = unit(rng)
            t, active = boundary_scale(a, None, b, di, None)
            assert a[0] @ (t * di) + b[0] >= -1e-12
            out.append((f"boundary{k}", _p_olin(xi, xo, t * di, gamma, ei), active))
        u = qp_control(rng, a, b, 1)
        out.append(("qp", _p_olin(xi, xo, u[0], gamma, ei), False))
        return out
    if construction == "slin":
        xi, xj = _pair(rng, 0.2, 0.5)
        ai, aj, b = barrier.slin(xi[None], xj[None], cov, cov, R_S, gamma, SIGMA)
        assert b[0] >= 0
        rows = (ai, aj, b)

        def p_of(ui: np.ndarray, uj: np.ndarray, ei: np.ndarray, ej: np.ndarray) -> float:
            return _p_slin(xi, xj, ui, uj, gamma, ei, ej)
    else:
        r_c = float(construction.split("rc")[1])
        while True:
            xi, xj = _pair(rng, 0.25, 0.5)
            ci, cj, cb = barrier.cbox(xi[None], xj[None], cov, cov, r_c, gamma, SIGMA)
            if np.all(cb >= 0):  # step 2: skip cases with a negative constant
                break
        rows = (ci[0], cj[0], cb[0])

        def p_of(ui: np.ndarray, uj: np.ndarray, ei: np.ndarray, ej: np.ndarray) -> float:
            return _p_conn(xi, xj, ui, uj, gamma, r_c, ei, ej)
    ai, aj, b = rows
    ei, ej = noise(rng), noise(rng)
    for k in range(2):
        di, dj = unit(rng), unit(rng)
        t, active = boundary_scale(ai, aj, b, di, dj)
        assert np.all(ai @ (t * di) + aj @ (t * dj) + b >= -1e-12)
        out.append((f"boundary{k}", p_of(t * di, t * dj, ei, ej), active))
    u = qp_control(rng, np.hstack([ai, aj]), b, 2)
    out.append(("qp", p_of(u[0], u[1], ei, ej), False))
    return out


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
@pytest.mark.parametrize("gamma", GAMMAS, ids=lambda g: f"gamma{g:g}")
@pytest.mark.parametrize("construction", CONSTRUCTIONS)
def test_certified_rows_hold_with_probability_sigma_at_boundary_controls(construction: str, gamma: float,
                                                                          seed: int) -> None:
    rng = np.random.default_rng([seed, int(gamma), CONSTRUCTIONS.index(construction)])
    for kind, p_hat, active in run_case(construction, gamma, rng):
        assert p_hat >= SIGMA - 4.0 * SE, (kind, p_hat)
        if active and construction in ("slin", "olin"):  # 3.6 step 7: tight when the row is active
            assert abs(p_hat - SIGMA) <= 4.0 * SE, (kind, p_hat)


# ---------------------------------------------------------------- tightness (3.6 step 7) with forced active rows


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
@pytest.mark.parametrize("gamma", GAMMAS, ids=lambda g: f"gamma{g:g}")
def test_slin_and_olin_are_tight_when_the_row_is_active(gamma: float, seed: int) -> None:
    """Measured distance just above the probabilistic safe distance, robots heading towards each other (or the
    obstacle): the row, not alpha, stops t, and p_hat equals sigma."""
    rng = np.random.default_rng([seed, int(gamma), 99])
    cov = COV[None]
    # S-LIN
    xj = rng.uniform(-1.0, 1.0, 2)
    n = unit(rng)
    s_n = math.sqrt(n @ (2.0 * COV) @ n)
    xi = xj + (R_S + Z * s_n + rng.uniform(0.005, 0.5 * ALPHA) / gamma) * n
    ai, aj, b = barrier.slin(xi[None], xj[None], cov, cov, R_S, gamma, SIGMA)

    def rot(v: np.ndarray, phi: float) -> np.ndarray:
        return np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]]) @ v

    di, dj = rot(-n, rng.uniform(-1.0, 1.0)), rot(n, rng.uniform(-1.0, 1.0))
    t, active = boundary_scale(ai, aj, b, di, dj)
    assert active and t < ALPHA
    assert ai[0] @ (t * di) + aj[0] @ (t * dj) + b[0] == pytest.approx(0.0, abs=1e-12)
    p_hat = _p_slin(xi, xj, t * di, t * dj, gamma, noise(rng), noise(rng))
    assert abs(p_hat - SIGMA) <= 4.0 * SE, p_hat
    # O-LIN
    xo = rng.uniform(-1.0, 1.0, 2)
    n = unit(rng)
    s = math.sqrt(n @ COV @ n)
    xi = xo + (R_O + Z * s + rng.uniform(0.005, 0.4 * ALPHA) / gamma) * n
    a, b = barrier.olin(xi[None], cov, xo[None], R_O, gamma, SIGMA)
    di = rot(-n, rng.uniform(-1.0, 1.0))
    t, active = boundary_scale(a, None, b, di, None)
    assert active and t < ALPHA
    p_hat = _p_olin(xi, xo, t * di, gamma, noise(rng))
    assert abs(p_hat - SIGMA) <= 4.0 * SE, p_hat


# ---------------------------------------------------------------- faithful rows: reported, not asserted

FAITHFUL_CASES = 50


def test_faithful_rows_report_p_hat_table() -> None:
    """Prints min / 5th percentile / fraction below sigma of p_hat at boundary controls for F-S and F-C."""
    cov = COV[None]
    lines = [f"{'construction':<14}{'gamma':>6}{'min p':>9}{'p5':>9}{'frac<sigma':>12}"]
    for name in ("F-S", "F-C rc0.6", "F-C rc0.8"):
        for gamma in GAMMAS:
            rng = np.random.default_rng([int(gamma), len(name), 7])
            ps = []
            while len(ps) < FAITHFUL_CASES:
                if name == "F-S":
                    xi, xj = _pair(rng, 0.2, 0.5)
                    ai, aj, b = barrier.faithful_safety(xi[None], xj[None], cov, cov, R_S, gamma, SIGMA)
                else:
                    r_c = float(name.split("rc")[1])
                    xi, xj = _pair(rng, 0.25, 0.5)
                    ai, aj, b = barrier.faithful_connectivity(xi[None], xj[None], cov, cov, r_c, gamma, SIGMA)
                    ai, aj, b = ai[0], aj[0], b[0]
                if np.any(b < 0):
                    continue
                di, dj = unit(rng), unit(rng)
                t, _ = boundary_scale(ai, aj, b, di, dj)
                assert np.all(ai @ (t * di) + aj @ (t * dj) + b >= -1e-12)
                ei, ej = noise(rng), noise(rng)
                if name == "F-S":
                    p = _p_fs(xi, xj, t * di, t * dj, gamma, ei, ej)
                else:
                    p = _p_conn(xi, xj, t * di, t * dj, gamma, r_c, ei, ej)
                assert 0.0 <= p <= 1.0
                ps.append(p)
            arr = np.array(ps)
            lines.append(f"{name:<14}{gamma:>6g}{arr.min():>9.3f}{np.percentile(arr, 5):>9.3f}"
                         f"{np.mean(arr < SIGMA):>12.2f}")
    print("\nfaithful rows, p_hat at boundary controls (sigma = 0.9, M = 1e5, "
          f"{FAITHFUL_CASES} cases each; reported, not asserted)")
    print("\n".join(lines))
