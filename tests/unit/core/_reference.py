"""Slow, independent reference implementations of the row formulas of docs/algorithms.md (from "Safety rows"
to "The control bound and the slack fallback", and "Edge weights"; for the section numbers below see
"Section numbers in the code").

Written from the specification only, one pair at a time with plain numpy linear algebra and
``scipy.stats.norm.ppf`` for quantiles; nothing here imports :mod:`swarm_agents.core`. The tests compare
the vectorised core against these functions and against the literal numeric test vectors of the spec.
"""

from __future__ import annotations

import math

import numpy as np
from _shared.geometry import blocked_exact as blocked_exact  # re-exported: the core tests use ref.*
from _shared.geometry import segment_disc_distance2_exact as segment_disc_distance2_exact
from numpy.typing import NDArray
from scipy.stats import norm

F = NDArray[np.float64]

COV = np.diag([0.003, 0.004])
SPLIT = (0.475, 0.05, 0.475)


def quantile(p: float) -> float:
    return float(norm.ppf(p))


def frame(dx: F) -> tuple[float, F, F]:
    """d = |dx|, n = dx/d, t = n rotated by +90 degrees."""
    d = float(np.linalg.norm(dx))
    n = np.asarray(dx, dtype=float) / d
    return d, n, np.array([-n[1], n[0]])


def slin(xi: F, xj: F, Si: F, Sj: F, r_safe: float, gamma: float, sigma: float,
         use_z: bool = True) -> tuple[F, F, float]:
    """S-LIN (3.2): (n, -n, gamma (d - R_s - z s_n))."""
    d, n, _ = frame(xi - xj)
    s_n = math.sqrt(n @ (Si + Sj) @ n)
    zz = quantile(sigma) if use_z else 0.0
    return n, -n, gamma * (d - r_safe - zz * s_n)


def olin(xi: F, Si: F, xo: F, r_obs: float, gamma: float, sigma: float, use_z: bool = True) -> tuple[F, float]:
    """O-LIN (3.3): (n_o, gamma (|x_i - x_o| - R_o - z sqrt(n_o^T S_i n_o)))."""
    d, n, _ = frame(xi - xo)
    zz = quantile(sigma) if use_z else 0.0
    return n, gamma * (d - r_obs - zz * math.sqrt(n @ Si @ n))


def cbox(xi: F, xj: F, Si: F, Sj: F, r_comm: float, gamma: float, sigma: float,
         split: tuple[float, float, float] = SPLIT, margin: float = 0.0) -> list[tuple[F, F, float]]:
    """C-BOX (3.4): four vertex rows (-2v, 2v, gamma (R_c^2 - |v|^2) - margin)."""
    d, n, t = frame(xi - xj)
    S = Si + Sj
    eps = 1.0 - sigma
    e_hi, e_lo, e_b = (f * eps for f in split)
    s_n, s_t = math.sqrt(n @ S @ n), math.sqrt(t @ S @ t)
    a_hi = d + quantile(1.0 - e_hi) * s_n
    a_lo = d - quantile(1.0 - e_lo) * s_n
    beta = quantile(1.0 - e_b / 2.0) * s_t
    rows = []
    for a in (a_hi, a_lo):
        for s in (1.0, -1.0):
            v = a * n + s * beta * t
            rows.append((-2.0 * v, 2.0 * v, gamma * (r_comm**2 - float(v @ v)) - margin))
    return rows


def cdet(xi: F, xj: F, r_comm: float, gamma: float) -> tuple[F, F, float]:
    """C-DET (8.4): (-2 x_ij, 2 x_ij, gamma (R_c^2 - d^2))."""
    dx = xi - xj
    return -2.0 * dx, 2.0 * dx, gamma * (r_comm**2 - float(dx @ dx))


def closest_bound(dx: F, S: F, sigma: float) -> F:
    """PrSBC per-axis bound with Gaussian quantiles (3.1): l if l > 0, r if r < 0, else 0."""
    q = quantile(sigma)
    out = np.zeros(2)
    for k in range(2):
        s = math.sqrt(S[k, k])
        lo, hi = dx[k] - q * s, dx[k] + q * s
        out[k] = lo if lo > 0 else (hi if hi < 0 else 0.0)
    return out


def faithful_safety(xi: F, xj: F, Si: F, Sj: F, r_safe: float, gamma: float, sigma: float,
                    quirk2r: bool = False) -> tuple[F, F, float]:
    """F-S (3.1): (2b, -2b, gamma (|b|^2 - R_s^2)), 2 R_s^2 with the quirk."""
    b = closest_bound(xi - xj, Si + Sj, sigma)
    r2 = (2.0 if quirk2r else 1.0) * r_safe**2
    return 2.0 * b, -2.0 * b, gamma * (float(b @ b) - r2)


def faithful_connectivity(xi: F, xj: F, Si: F, Sj: F, r_comm: float, gamma: float,
                          sigma: float) -> tuple[F, F, float]:
    """F-C (3.1): c = x_ij + sign(x_ij) q s per axis, sign(0) = +1; (-2c, 2c, gamma (R_c^2 - |c|^2))."""
    dx = xi - xj
    S = Si + Sj
    q = quantile(sigma)
    c = np.array([dx[k] + (1.0 if dx[k] >= 0 else -1.0) * q * math.sqrt(S[k, k]) for k in range(2)])
    return -2.0 * c, 2.0 * c, gamma * (r_comm**2 - float(c @ c))


def edge_weight(rows: list[tuple[F, F, float]], ui: F, uj: F) -> float:
    """4.2: max over rows of -(a_i^T u_i + a_j^T u_j + b) / |(a_i, a_j)|."""
    return max(-(float(ai @ ui + aj @ uj) + b) / float(np.linalg.norm(np.concatenate([ai, aj])))
               for ai, aj, b in rows)


def octagon(alpha: float) -> tuple[F, F]:
    """3.7: rows (cos theta_l, sin theta_l) u <= alpha cos(pi/8), theta_l = 2 pi l / 8."""
    th = np.array([2.0 * math.pi * k / 8.0 for k in range(8)])
    return np.column_stack([np.cos(th), np.sin(th)]), np.full(8, alpha * math.cos(math.pi / 8.0))


def unit_row(ai: F, aj: F | None, b: float) -> tuple[F, F | None, float]:
    """Scale a row to unit coefficient norm."""
    nrm = float(np.linalg.norm(ai if aj is None else np.concatenate([ai, aj])))
    return ai / nrm, (None if aj is None else aj / nrm), b / nrm


def octagon_block(n: int, alpha: float) -> tuple[F, F]:
    """The 8-gon on every one of n robots as dense rows C u <= h over the stacked u (2n,)."""
    A, h = octagon(alpha)
    C = np.zeros((8 * n, 2 * n))
    for i in range(n):
        C[8 * i: 8 * i + 8, 2 * i: 2 * i + 2] = A
    return C, np.tile(h, n)


def dense_qp(u_nom: F, G: F, g: F, alpha: float) -> tuple[F, int]:
    """min |u - u_nom|^2 s.t. G u + g >= 0 and the 8-gon on every robot, solved exactly with daqp.

    u_nom (n,2), G (r,2n), g (r,). Returns u (n,2) and daqp's exit flag (1 = optimal, -1 = infeasible).
    """
    import daqp

    n = u_nom.shape[0]
    C, h = octagon_block(n, alpha)
    A = np.ascontiguousarray(np.vstack([-G, C]))
    bu = np.concatenate([g, h])
    bl = np.full(bu.shape, -1e30)
    H = 2.0 * np.eye(2 * n)
    f = -2.0 * u_nom.reshape(-1)
    x, _, flag, _ = daqp.solve(H, f, A, bu, bl, np.zeros(bu.shape[0], dtype=np.int32))
    return np.asarray(x).reshape(n, 2), int(flag)


def dense_slack_qp(u_nom: F, G: F, g: F, alpha: float, weight: float) -> tuple[F, F, int]:
    """3.7 soft fallback: min |u - u_nom|^2 + weight |s|^2 s.t. G u + g + s >= 0, s >= 0, 8-gon hard (daqp)."""
    import daqp

    n, r = u_nom.shape[0], G.shape[0]
    C, h = octagon_block(n, alpha)
    A = np.zeros((2 * r + 8 * n, 2 * n + r))
    A[:r, : 2 * n] = -G
    A[:r, 2 * n:] = -np.eye(r)
    A[r: 2 * r, 2 * n:] = -np.eye(r)
    A[2 * r:, : 2 * n] = C
    bu = np.concatenate([g, np.zeros(r), h])
    bl = np.full(bu.shape, -1e30)
    H = np.diag(np.concatenate([np.full(2 * n, 2.0), np.full(r, 2.0 * weight)]))
    f = np.concatenate([-2.0 * u_nom.reshape(-1), np.zeros(r)])
    x, _, flag, _ = daqp.solve(H, f, A, bu, bl, np.zeros(bu.shape[0], dtype=np.int32))
    x = np.asarray(x)
    return x[: 2 * n].reshape(n, 2), x[2 * n:], int(flag)


# ------------------------------------------------------------------------------------- line of sight
def blocked_sampled(p: F, q: F, centres: F, radius: float, samples: int = 4001) -> bool | None:
    """Dense sampling along [p, q]: True if a sample lies strictly inside a disc by a margin, False if every
    point of the segment (a sample is within half a sample spacing of it) is outside by a margin, None when
    the segment passes too close to a circle for the sampling to tell."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    pts = np.asarray(p, dtype=float) + t * (np.asarray(q, dtype=float) - np.asarray(p, dtype=float))
    half = 0.5 * float(np.hypot(*(np.asarray(q, dtype=float) - np.asarray(p, dtype=float)))) / (samples - 1)
    d = min(float(np.min(np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]))) for c in centres) if len(centres) else math.inf
    if d < radius - 1e-12:
        return True
    if d - half > radius + 1e-12:
        return False
    return None
