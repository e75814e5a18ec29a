"""Constraint rows: probabilistic safety, obstacle and connectivity barriers (docs/algorithms.md, "Safety rows" to
"The control bound and the slack fallback"; section numbers below: "Section numbers in the code").

Every function is vectorised over m pairs (or m robot-obstacle pairs) and uses only elementwise
arithmetic, so building one pair alone or inside a batch gives bit-identical floats: both endpoints of an
edge, and the central planner, hold exactly the same rows (9a "canonical order").

Row convention (section 0): a pair row (a_i, a_j, b) means a_i^T u_i + a_j^T u_j + b >= 0; a single
row (a, b) means a^T u_i + b >= 0. Rows come out unnormalised; :func:`normalize` scales them to unit
coefficient norm (constants in m/s) before they enter a solver.

Families:
- certified (default): S-LIN (3.2), O-LIN (3.3), C-BOX (3.4), with a fixed or a per-pair chosen split;
- faithful: F-S, F-O, F-C (3.1), optional ``quirk2r``;
- deterministic: C-DET connectivity and S-LIN with z = 0 (8.4, the MCCST baseline).
Kept out: which pairs get rows (see :mod:`problem`), solvers.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .gaussian import z

F = NDArray[np.float64]

_DEGENERATE_M = 1e-9


def _quad(S: F, v: F) -> F:
    """v^T S v for S (m,2,2), v (m,2), elementwise (no BLAS reductions)."""
    return (S[:, 0, 0] * v[:, 0] * v[:, 0] + (S[:, 0, 1] + S[:, 1, 0]) * v[:, 0] * v[:, 1]
            + S[:, 1, 1] * v[:, 1] * v[:, 1])


def directions(dx: F, fallback: F | None = None) -> tuple[F, F, F]:
    """Measured distance d (m,), unit direction n (m,2) and normal t (m,2) of relative positions dx (m,2).

    Where d < 1e-9 the direction is taken from ``fallback`` (the previous step's n) or (1, 0).
    """
    d = np.sqrt(dx[:, 0] * dx[:, 0] + dx[:, 1] * dx[:, 1])
    safe = d >= _DEGENERATE_M
    n = np.empty_like(dx)
    n[safe] = dx[safe] / d[safe, None]
    if not safe.all():
        fb = np.tile([1.0, 0.0], (int((~safe).sum()), 1)) if fallback is None else fallback[~safe]
        n[~safe] = fb
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    return d, n, t


def slin(xi: F, xj: F, Si: F, Sj: F, r_safe: float, gamma: float, sigma: float,
         *, use_z: bool = True, fallback: F | None = None) -> tuple[F, F, F]:
    """S-LIN (3.2): a_i = n, a_j = -n, b = gamma (n^T x_ij - R_s - z(sigma) s_n). Shapes (m,2),(m,2),(m,)."""
    dx = xi - xj
    _, n, _ = directions(dx, fallback)
    s_n = np.sqrt(_quad(Si + Sj, n))
    zz = z(sigma) if use_z else 0.0
    proj = n[:, 0] * dx[:, 0] + n[:, 1] * dx[:, 1]
    b = gamma * (proj - r_safe - zz * s_n)
    return n.copy(), -n, b


def olin(xi: F, Si: F, xo: F, r_obs: float, gamma: float, sigma: float,
         *, use_z: bool = True) -> tuple[F, F]:
    """O-LIN (3.3): a = n_o, b = gamma (n_o^T (x_i - x_o) - R_o - z(sigma) sqrt(n_o^T S_i n_o))."""
    dx = xi - xo
    _, n, _ = directions(dx)
    s = np.sqrt(_quad(Si, n))
    zz = z(sigma) if use_z else 0.0
    proj = n[:, 0] * dx[:, 0] + n[:, 1] * dx[:, 1]
    return n, gamma * (proj - r_obs - zz * s)


def cbox(xi: F, xj: F, Si: F, Sj: F, r_comm: float, gamma: float, sigma: float,
         split: tuple[float, float, float] = (0.475, 0.05, 0.475), margin: float = 0.0,
         fallback: F | None = None) -> tuple[F, F, F]:
    """C-BOX (3.4): four vertex rows per pair, a_i = -2v, a_j = 2v, b = gamma (R_c^2 - |v|^2) - margin.

    The box is centred at (n^T x_ij, t^T x_ij) in the measured frame (9a). ``margin`` is the discrete-time
    reduction dt (2 alpha)^2 (0 when off). Shapes: a_i (m,4,2), a_j (m,4,2), b (m,4); vertex order
    (hi,+), (hi,-), (lo,+), (lo,-).
    """
    eps = 1.0 - sigma
    e_hi, e_lo, e_b = (f * eps for f in split)
    dx = xi - xj
    _, n, t = directions(dx, fallback)
    S = Si + Sj
    s_n = np.sqrt(_quad(S, n))
    s_t = np.sqrt(_quad(S, t))
    c_n = n[:, 0] * dx[:, 0] + n[:, 1] * dx[:, 1]
    c_t = t[:, 0] * dx[:, 0] + t[:, 1] * dx[:, 1]
    a_hi = c_n + z(1.0 - e_hi) * s_n
    a_lo = c_n - z(1.0 - e_lo) * s_n
    beta = z(1.0 - e_b / 2.0) * s_t
    m = dx.shape[0]
    v = np.empty((m, 4, 2))
    for k, (a, s) in enumerate(((a_hi, 1.0), (a_hi, -1.0), (a_lo, 1.0), (a_lo, -1.0))):
        tt = c_t + s * beta
        v[:, k, 0] = a * n[:, 0] + tt * t[:, 0]
        v[:, k, 1] = a * n[:, 1] + tt * t[:, 1]
    b = gamma * (r_comm * r_comm - (v[:, :, 0] * v[:, :, 0] + v[:, :, 1] * v[:, :, 1])) - margin
    return -2.0 * v, 2.0 * v, b


def cbox_composed(xi: F, xj: F, Si: F, Sj: F, ui: F, uj: F, r_comm: float, gamma: float, sigma: float,
                  splits: tuple[tuple[float, float, float], ...], margin: float = 0.0,
                  fallback: F | None = None) -> tuple[F, F, F, NDArray[np.int64]]:
    """C-BOX with each pair's split chosen from ``splits`` ("optimal composition", docs/algorithms.md).

    For every candidate split the pair's four rows are built with :func:`cbox` and scored by their
    :func:`edge_weight` at the nominal controls ui, uj (m,2): the signed normalised violation of the most
    violated row. The smallest score wins, ties going to the earlier split. Everything is elementwise, so a
    pair gets the same split and the same bits alone or in any batch. Returns the rows of :func:`cbox` and the
    chosen index into ``splits`` (m,).
    """
    built = [cbox(xi, xj, Si, Sj, r_comm, gamma, sigma, sp, margin, fallback) for sp in splits]
    score = np.stack([edge_weight(ai, aj, b, ui, uj) for ai, aj, b in built], axis=1)  # (m, K)
    pick = np.argmin(score, axis=1).astype(np.int64)
    rows = np.arange(pick.shape[0])
    ai = np.stack([r[0] for r in built], axis=1)[rows, pick]
    aj = np.stack([r[1] for r in built], axis=1)[rows, pick]
    b = np.stack([r[2] for r in built], axis=1)[rows, pick]
    return ai, aj, b, pick


def cdet(xi: F, xj: F, r_comm: float, gamma: float, margin: float = 0.0) -> tuple[F, F, F]:
    """C-DET (8.4): a_i = -2 x_ij, a_j = 2 x_ij, b = gamma (R_c^2 - d^2). Shapes (m,1,2),(m,1,2),(m,1)."""
    dx = xi - xj
    d2 = dx[:, 0] * dx[:, 0] + dx[:, 1] * dx[:, 1]
    b = gamma * (r_comm * r_comm - d2) - margin
    return (-2.0 * dx)[:, None, :], (2.0 * dx)[:, None, :], b[:, None]


def _closest_bound(dx: F, s: F, q: float) -> F:
    """Per-axis PrSBC bound (2.2 with Gaussian quantiles): l if l > 0, r if r < 0, else 0."""
    lo = dx - q * s
    hi = dx + q * s
    return np.where(lo > 0, lo, np.where(hi < 0, hi, 0.0))


def faithful_safety(xi: F, xj: F, Si: F, Sj: F, r_safe: float, gamma: float, sigma: float,
                    quirk2r: bool = False) -> tuple[F, F, F]:
    """F-S (3.1): a_i = 2b, a_j = -2b, constant gamma (|b|^2 - R_s^2) (2 R_s^2 with quirk2r)."""
    S = Si + Sj
    s = np.sqrt(np.stack([S[:, 0, 0], S[:, 1, 1]], axis=1))
    bb = _closest_bound(xi - xj, s, z(sigma))
    r2 = (2.0 if quirk2r else 1.0) * r_safe * r_safe
    const = gamma * (bb[:, 0] * bb[:, 0] + bb[:, 1] * bb[:, 1] - r2)
    return 2.0 * bb, -2.0 * bb, const


def faithful_obstacle(xi: F, Si: F, xo: F, r_obs: float, gamma: float, sigma: float,
                      quirk2r: bool = False) -> tuple[F, F]:
    """F-O (3.1): the F-S construction against a static obstacle centre with S_i alone."""
    s = np.sqrt(np.stack([Si[:, 0, 0], Si[:, 1, 1]], axis=1))
    bb = _closest_bound(xi - xo, s, z(sigma))
    r2 = (2.0 if quirk2r else 1.0) * r_obs * r_obs
    return 2.0 * bb, gamma * (bb[:, 0] * bb[:, 0] + bb[:, 1] * bb[:, 1] - r2)


def faithful_connectivity(xi: F, xj: F, Si: F, Sj: F, r_comm: float, gamma: float, sigma: float,
                          margin: float = 0.0) -> tuple[F, F, F]:
    """F-C (3.1): farther bound per axis c = x_ij + sign(x_ij) q s; a_i = -2c, a_j = 2c. (m,1,2),(m,1,2),(m,1)."""
    S = Si + Sj
    s = np.sqrt(np.stack([S[:, 0, 0], S[:, 1, 1]], axis=1))
    dx = xi - xj
    c = dx + np.where(dx >= 0, 1.0, -1.0) * z(sigma) * s
    b = gamma * (r_comm * r_comm - (c[:, 0] * c[:, 0] + c[:, 1] * c[:, 1])) - margin
    return (-2.0 * c)[:, None, :], (2.0 * c)[:, None, :], b[:, None]


def normalize(ai: F, aj: F | None, b: F) -> tuple[F, F | None, F]:
    """Scale rows to unit coefficient norm |(a_i, a_j)| = 1 (section 0). Works on (...,2) arrays."""
    sq = ai[..., 0] ** 2 + ai[..., 1] ** 2
    if aj is not None:
        sq = sq + aj[..., 0] ** 2 + aj[..., 1] ** 2
    norm = np.sqrt(sq)
    norm = np.where(norm > 0, norm, 1.0)
    return ai / norm[..., None], (None if aj is None else aj / norm[..., None]), b / norm


def octagon(alpha: float) -> tuple[F, F]:
    """Inscribed regular 8-gon of the disc |u| <= alpha (3.7): rows A (8,2), A u <= alpha cos(pi/8)."""
    th = 2.0 * math.pi * np.arange(8) / 8.0
    return np.stack([np.cos(th), np.sin(th)], axis=1), np.full(8, alpha * math.cos(math.pi / 8.0))


def saturate(u: F, limit: float) -> F:
    """Scale each row of u (m,2) down to norm <= limit."""
    nrm = np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2)
    scale = np.where(nrm > limit, limit / np.where(nrm > 0, nrm, 1.0), 1.0)
    return u * scale[:, None]


def half_split(ai: F, aj: F, b: F, theta: float = 0.5) -> tuple[tuple[F, F], tuple[F, F]]:
    """Responsibility split (3.5): robot i: a_i^T u_i + theta b >= 0, robot j: a_j^T u_j + (1-theta) b >= 0."""
    return (ai, theta * b), (aj, (1.0 - theta) * b)


def anchored_split(ai: F, aj: F, b: F, zi: F, zj: F) -> tuple[tuple[F, F], tuple[F, F]]:
    """Anchored split (3.5): with s = a_i^T z_i + a_j^T z_j + b, robot i enforces a_i^T u_i >= a_i^T z_i - s/2.

    Returned as rows in the (a, b) convention: robot i (a_i, s/2 - a_i^T z_i), robot j likewise. They sum
    to the pair row for any anchors.
    """
    pi = ai[..., 0] * zi[..., 0] + ai[..., 1] * zi[..., 1]
    pj = aj[..., 0] * zj[..., 0] + aj[..., 1] * zj[..., 1]
    s = pi + pj + b
    return (ai, s / 2.0 - pi), (aj, s / 2.0 - pj)


def edge_weight(ai: F, aj: F, b: F, ui: F, uj: F) -> F:
    """Edge weight (4.2): max over an edge's unnormalised rows of -(a_i^T u_i + a_j^T u_j + b)/|(a_i, a_j)|.

    ai, aj (m,k,2), b (m,k), ui, uj (m,2) nominal controls; returns (m,).
    """
    val = (ai[..., 0] * ui[:, None, 0] + ai[..., 1] * ui[:, None, 1]
           + aj[..., 0] * uj[:, None, 0] + aj[..., 1] * uj[:, None, 1] + b)
    nrm = np.sqrt(ai[..., 0] ** 2 + ai[..., 1] ** 2 + aj[..., 0] ** 2 + aj[..., 1] ** 2)
    out: F = np.max(-val / nrm, axis=1)
    return out
