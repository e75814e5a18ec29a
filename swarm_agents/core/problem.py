"""The per-step problem: which pairs are coupled, their rows, the edge weights.

docs/algorithms.md, "The per-step problem" and "Edge weights".

Shared by the central planner (all robots at once) and by each agent (its own pairs only). Pair data are
always evaluated in canonical order (i < j) with the elementwise row builders of :mod:`barrier`, so an
agent's rows and weights are bit-identical to the central planner's.

Conventions of this implementation (docs/algorithms.md, "The communication graph"): the communication graph
is the set of pairs measured within range (d_hat <= R_c) and, with ``graph = "measured-and-heard"`` (the
default, and always for dec-lct), linked by the radio: robots can only couple with robots they hear. With
``graph = "measured"`` (central methods) the radio plays no part. Safety pairs are the graph's edges (8.2 "all
pairs with d_hat <= R_c"). With a line-of-sight radius (``los_radius_m``, docs/algorithms.md "Line of sight")
an edge whose measured segment is blocked by an obstacle disc keeps its safety rows but is not eligible for
the tree: its weight is ``INELIGIBLE`` (+inf), which :mod:`tree` never picks. Fallback tree edges farther than
R_c keep their connectivity rows only (9a).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import barrier, graph
from .config import ROW_FAMILIES, ControlConfig, MethodSpec, RowFamily
from .tree import Edge

F = NDArray[np.float64]
I = NDArray[np.int64]

SAFETY, CONNECTIVITY = 0, 1
INELIGIBLE = float("inf")
"""The edge weight of a pair the tree may not use (its measured line of sight is blocked)."""


def nominal_control(x_hat: F, target: F, cfg: ControlConfig) -> F:
    """u_nom = sat(-k (x_hat - c)) with the inscribed 8-gon radius alpha cos(pi/8) (9a). Shapes (m,2)."""
    return barrier.saturate(-cfg.gain * (x_hat - target), cfg.alpha_mps * float(np.cos(np.pi / 8.0)))


def candidate_edges(x_hat: F, r_comm: float, links: Iterable[Edge] | None) -> list[Edge]:
    """Graph edges, sorted (i < j): the radio links with measured distance <= R_c, or, when links is None, every
    pair measured within R_c (:func:`graph.measured_pairs`; x_hat must then be finite)."""
    if links is None:
        return graph.measured_pairs(x_hat, r_comm)
    lst = sorted({(min(a, b), max(a, b)) for a, b in links if a != b})
    pairs = np.array(lst, dtype=np.int64).reshape(-1, 2)
    if pairs.shape[0] == 0:
        return []
    keep = graph.pair_distance(x_hat[pairs[:, 0]], x_hat[pairs[:, 1]]) <= r_comm
    return [(int(a), int(b)) for a, b in pairs[keep]]


def los_blocked(cfg: ControlConfig, x_hat: F, edges: Sequence[Edge]) -> NDArray[np.bool_]:
    """(len(edges),) True where an edge's measured segment is blocked by an obstacle disc of radius
    ``cfg.los_radius_m`` (all False without a line-of-sight radius or obstacles)."""
    if cfg.los_radius_m <= 0.0 or not cfg.obstacles:
        return np.zeros(len(edges), dtype=bool)
    return graph.blocked_edges(x_hat, edges, cfg.obstacles, cfg.los_radius_m)


def tree_eligible(cfg: ControlConfig, x_hat: F, edges: Sequence[Edge]) -> list[Edge]:
    """The edges the tree may use: those whose measured line of sight is clear (all of them without LOS)."""
    blocked = los_blocked(cfg, x_hat, edges)
    return [e for e, b in zip(edges, blocked.tolist(), strict=True) if not b]


PairRows = tuple[F, F, F]


@dataclass(frozen=True)
class Family:
    """The builders of one row family (docs/algorithms.md, "Safety rows", "Obstacle rows", "Connectivity rows",
    "Faithful and deterministic rows"), on m pairs / k robot-obstacle pairs at once, unnormalised."""

    safety: Callable[[ControlConfig, MethodSpec, F, F, F, F], PairRows]
    """(cfg, spec, xi, xj, Si, Sj) -> (m,2), (m,2), (m,)."""
    obstacle: Callable[[ControlConfig, MethodSpec, F, F, F], tuple[F, F]]
    """(cfg, spec, xi, Si, xo) -> a (k,2), b (k,)."""
    connectivity: Callable[[ControlConfig, MethodSpec, F, F, F, F, F | None, F | None], PairRows]
    """(cfg, spec, xi, xj, Si, Sj, ui, uj) -> (m,k,2), (m,k,2), (m,k); k = 4 (C-BOX) or 1."""


def _slin(cfg: ControlConfig, spec: MethodSpec, xi: F, xj: F, Si: F, Sj: F) -> PairRows:
    return barrier.slin(xi, xj, Si, Sj, cfg.r_safe_m, cfg.gamma_s, cfg.sigma_s, use_z=spec.safety_z)


def _olin(cfg: ControlConfig, spec: MethodSpec, xi: F, Si: F, xo: F) -> tuple[F, F]:
    return barrier.olin(xi, Si, xo, cfg.r_obs_m, cfg.gamma_o, cfg.sigma_o, use_z=spec.safety_z)


def _cbox(cfg: ControlConfig, spec: MethodSpec, xi: F, xj: F, Si: F, Sj: F, ui: F | None,
          uj: F | None) -> PairRows:
    margin = cfg.cbox_discrete_margin
    if cfg.conn_split == "fixed":
        return barrier.cbox(xi, xj, Si, Sj, cfg.r_comm_m, cfg.gamma_c, cfg.sigma_c, cfg.eps_split, margin)
    if ui is None or uj is None:
        raise ValueError("conn_split = optimal: the connectivity rows need the pairs' nominal controls")
    ai, aj, b, _ = barrier.cbox_composed(xi, xj, Si, Sj, ui, uj, cfg.r_comm_m, cfg.gamma_c, cfg.sigma_c,
                                         cfg.conn_splits, margin)
    return ai, aj, b


def _cdet(cfg: ControlConfig, spec: MethodSpec, xi: F, xj: F, Si: F, Sj: F, ui: F | None,
          uj: F | None) -> PairRows:
    return barrier.cdet(xi, xj, cfg.r_comm_m, cfg.gamma_c, cfg.cbox_discrete_margin)


def _faithful_safety(cfg: ControlConfig, spec: MethodSpec, xi: F, xj: F, Si: F, Sj: F) -> PairRows:
    return barrier.faithful_safety(xi, xj, Si, Sj, cfg.r_safe_m, cfg.gamma_s, cfg.sigma_s, cfg.quirk2r)


def _faithful_obstacle(cfg: ControlConfig, spec: MethodSpec, xi: F, Si: F, xo: F) -> tuple[F, F]:
    return barrier.faithful_obstacle(xi, Si, xo, cfg.r_obs_m, cfg.gamma_o, cfg.sigma_o, cfg.quirk2r)


def _faithful_conn(cfg: ControlConfig, spec: MethodSpec, xi: F, xj: F, Si: F, Sj: F, ui: F | None,
                   uj: F | None) -> PairRows:
    return barrier.faithful_connectivity(xi, xj, Si, Sj, cfg.r_comm_m, cfg.gamma_c, cfg.sigma_c,
                                         cfg.cbox_discrete_margin)


FAMILIES: Mapping[RowFamily, Family] = {
    "certified": Family(_slin, _olin, _cbox),
    "faithful": Family(_faithful_safety, _faithful_obstacle, _faithful_conn),
    "deterministic": Family(_slin, _olin, _cdet),  # MCCST: the certain connectivity rows (safety: spec.safety_z)
}
assert tuple(FAMILIES) == ROW_FAMILIES


def conn_rows(cfg: ControlConfig, spec: MethodSpec, xi: F, xj: F, Si: F, Sj: F, ui: F | None = None,
              uj: F | None = None) -> PairRows:
    """Unnormalised connectivity rows of m pairs: (m,k,2), (m,k,2), (m,k); k = 4 (C-BOX) or 1.

    ``ui``, ``uj`` (m,2) are the pairs' nominal controls, which ``cfg.conn_split = "optimal"`` needs to choose
    each C-BOX split (docs/algorithms.md, "Optimal composition"); the other rows do not use them.
    """
    return FAMILIES[spec.conn_rows].connectivity(cfg, spec, xi, xj, Si, Sj, ui, uj)


def safety_rows(cfg: ControlConfig, spec: MethodSpec, xi: F, xj: F, Si: F, Sj: F) -> PairRows:
    """Unnormalised safety rows of m pairs: (m,2), (m,2), (m,)."""
    return FAMILIES[spec.conn_rows].safety(cfg, spec, xi, xj, Si, Sj)


def obstacle_rows(cfg: ControlConfig, spec: MethodSpec, x_hat: F, cov: F,
                  robots: Sequence[int]) -> tuple[I, F, F]:
    """Normalised obstacle rows for ``robots``: robot index (k,), a (k,2), b (k,); obstacles within 1 m (9a)."""
    if not cfg.obstacles or not len(robots):
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0)
    obs = np.asarray(cfg.obstacles, dtype=np.float64)
    rid = np.repeat(np.asarray(robots, dtype=np.int64), obs.shape[0])
    xo = np.tile(obs, (len(robots), 1))
    xi = x_hat[rid]
    dx = xi - xo
    keep = dx[:, 0] * dx[:, 0] + dx[:, 1] * dx[:, 1] <= cfg.obstacle_filter_m ** 2
    rid, xo, xi = rid[keep], xo[keep], xi[keep]
    Si = cov[rid]
    a, b = FAMILIES[spec.conn_rows].obstacle(cfg, spec, xi, Si, xo)
    a_n, _, b_n = barrier.normalize(a, None, b)
    return rid, a_n, b_n


def edge_weights(cfg: ControlConfig, spec: MethodSpec, edges: Sequence[Edge], x_hat: F, cov: F,
                 u_nom: F) -> dict[Edge, float]:
    """w_ij of 4.2 for every edge (i < j), from the method's unnormalised connectivity rows; ``INELIGIBLE``
    (+inf) where the measured line of sight is blocked (:func:`los_blocked`)."""
    if not edges:
        return {}
    e = np.asarray(edges, dtype=np.int64)
    i, j = e[:, 0], e[:, 1]
    ai, aj, b = conn_rows(cfg, spec, x_hat[i], x_hat[j], cov[i], cov[j], u_nom[i], u_nom[j])
    w = barrier.edge_weight(ai, aj, b, u_nom[i], u_nom[j])
    w = np.where(los_blocked(cfg, x_hat, edges), INELIGIBLE, w)
    return {(int(a), int(c)): float(x) for a, c, x in zip(i, j, w, strict=True)}


@dataclass(frozen=True)
class RowSet:
    """Normalised rows of one step. Pair rows: endpoints pi, pj (m,), coefficients ai, aj (m,2), constants
    b (m,), kind (m,) SAFETY or CONNECTIVITY. Single rows (obstacles): robot si (k,), sa (k,2), sb (k,)."""

    pi: I
    pj: I
    ai: F
    aj: F
    b: F
    kind: I
    si: I
    sa: F
    sb: F

    @property
    def n_pair_rows(self) -> int:
        return int(self.pi.shape[0])

    def residuals(self, u: F) -> tuple[F, F]:
        """Row values a_i^T u_i + a_j^T u_j + b (m,) and a^T u_i + b (k,) at controls u (N,2)."""
        ui, uj = u[self.pi], u[self.pj]
        pv = (self.ai[:, 0] * ui[:, 0] + self.ai[:, 1] * ui[:, 1] + self.aj[:, 0] * uj[:, 0]
              + self.aj[:, 1] * uj[:, 1] + self.b)
        us = u[self.si]
        sv = self.sa[:, 0] * us[:, 0] + self.sa[:, 1] * us[:, 1] + self.sb
        return pv, sv


def build_pair_rows(cfg: ControlConfig, spec: MethodSpec, x_hat: F, cov: F, safety_pairs: Sequence[Edge],
                    conn_edges: Sequence[Edge], u_nom: F | None = None) -> tuple[I, I, F, F, F, I]:
    """Normalised pair rows for the given safety pairs and enforced connectivity edges (all i < j); ``u_nom``
    (N,2), the nominal controls, is needed for connectivity edges with ``cfg.conn_split = "optimal"``."""
    parts: list[tuple[I, I, F, F, F, I]] = []
    if safety_pairs:
        e = np.asarray(safety_pairs, dtype=np.int64)
        i, j = e[:, 0], e[:, 1]
        ai, aj, b = safety_rows(cfg, spec, x_hat[i], x_hat[j], cov[i], cov[j])
        ai_n, aj_n, b_n = barrier.normalize(ai, aj, b)
        assert aj_n is not None
        parts.append((i, j, ai_n, aj_n, b_n, np.full(len(i), SAFETY, np.int64)))
    if conn_edges:
        e = np.asarray(conn_edges, dtype=np.int64)
        i, j = e[:, 0], e[:, 1]
        ui, uj = (None, None) if u_nom is None else (u_nom[i], u_nom[j])
        ai, aj, b = conn_rows(cfg, spec, x_hat[i], x_hat[j], cov[i], cov[j], ui, uj)
        k = b.shape[1]
        ai_n, aj_n, b_n = barrier.normalize(ai, aj, b)
        assert aj_n is not None
        parts.append((np.repeat(i, k), np.repeat(j, k), ai_n.reshape(-1, 2), aj_n.reshape(-1, 2),
                      b_n.reshape(-1), np.full(len(i) * k, CONNECTIVITY, np.int64)))
    if not parts:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), z
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]),
            np.concatenate([p[4] for p in parts]), np.concatenate([p[5] for p in parts]))


def build_rows(cfg: ControlConfig, spec: MethodSpec, x_hat: F, cov: F, safety_pairs: Sequence[Edge],
               conn_edges: Sequence[Edge], robots: Sequence[int] | None = None, u_nom: F | None = None) -> RowSet:
    """Every row of the central QP (6.1) for one step (``u_nom``: see :func:`build_pair_rows`)."""
    pi, pj, ai, aj, b, kind = build_pair_rows(cfg, spec, x_hat, cov, safety_pairs, conn_edges, u_nom)
    rob = list(range(x_hat.shape[0])) if robots is None else list(robots)
    si, sa, sb = obstacle_rows(cfg, spec, x_hat, cov, rob)
    return RowSet(pi, pj, ai, aj, b, kind, si, sa, sb)
