"""The optimal composition of C-BOX (docs/algorithms.md, "Optimal composition"): per connectivity edge, the
miss-budget split whose rows the nominal controls violate least.

References, all independent of the code under test:

- bit identity: the same edge built from robot i's view, from robot j's view (swarm arrays holding only what
  each has heard, the way an agent fills them) and from the central planner's view, compared with ``==``; and
  the rows AgentCores hold after a lockstep step, against each other and against the central row builder;
- validity: Monte Carlo of the box event and of the true-state CBF condition at boundary controls where a row is
  active, for every candidate split, with a tolerance of 4 binomial standard errors (docs/algorithms.md,
  "Optimal composition": any split fixed before the QP keeps the guarantee);
- optimality: brute force over the candidate splits, written out here, with the slow reference rows and edge
  weight of ``_reference.py``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim_server.radio import neighbors_of
from sim_server.scenario import group_of, load_scenario
from sim_server.world import World
from swarm_agents.core import agent as core
from swarm_agents.core import barrier, problem
from swarm_agents.core.config import ConfigError, ControlConfig, MethodSpec
from swarm_agents.runtime.setup import control_config

from . import _reference as ref
from ._lockstep import run_step

SIGMA = 0.9
EPS = 1.0 - SIGMA
FIXED = (0.475, 0.05, 0.475)
# the candidates as docs/algorithms.md states them: the configured split, then eps_hi / eps = 0.2, ..., 0.8 with
# eps_lo / eps = 0.05 and eps_b the rest
CANDIDATES = [FIXED] + [(h, 0.05, 1.0 - h - 0.05) for h in (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)]
OPTIMAL = ControlConfig(conn_split="optimal")
SPEC = MethodSpec.for_method("central-lct", OPTIMAL)


def random_spd(rng: np.random.Generator) -> np.ndarray:
    """A covariance between 0.3x and 3x the paper's, randomly rotated."""
    th = rng.uniform(0.0, math.pi)
    r = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    return r @ np.diag(rng.uniform(0.001, 0.012, 2)) @ r.T


def swarm(seed: int, n: int = 14) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n robots in a 1.2 m square (so most pairs are within R_c = 0.6), random covariances and nominal controls
    inside the 8-gon disc."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.6, 0.6, (n, 2))
    cov = np.stack([random_spd(rng) for _ in range(n)])
    ang = rng.uniform(0.0, 2.0 * math.pi, n)
    u = rng.uniform(0.0, 0.5 * math.cos(math.pi / 8), n)[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    return x, cov, u


def view(rid: int, heard: list[int], x: np.ndarray, cov: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
    """Swarm-indexed arrays holding only what robot ``rid`` knows (NaN elsewhere), as an agent fills them."""
    xv, cv, uv = np.full_like(x, np.nan), np.full_like(cov, np.nan), np.full_like(u, np.nan)
    for j in [rid, *heard]:
        xv[j], cv[j], uv[j] = x[j], cov[j], u[j]
    return xv, cv, uv


# ---------------------------------------------------------------------------------------------- (a) bit identity


@pytest.mark.parametrize("seed", range(6), ids=lambda s: f"seed{s}")
def test_both_endpoints_and_the_central_planner_build_the_same_split_and_rows(seed: int) -> None:
    x, cov, u = swarm(seed)
    n = x.shape[0]
    central = problem.candidate_edges(x, OPTIMAL.r_comm_m, None)
    nbrs = {r: sorted({a if b == r else b for a, b in central if r in (a, b)}) for r in range(n)}
    w_central = problem.edge_weights(OPTIMAL, SPEC, central, x, cov, u)
    pi, pj, ai, aj, b, _ = problem.build_pair_rows(OPTIMAL, SPEC, x, cov, [], central, u)
    e = np.asarray(central)
    _, _, _, pick_central = barrier.cbox_composed(x[e[:, 0]], x[e[:, 1]], cov[e[:, 0]], cov[e[:, 1]], u[e[:, 0]],
                                                  u[e[:, 1]], OPTIMAL.r_comm_m, OPTIMAL.gamma_c, OPTIMAL.sigma_c,
                                                  OPTIMAL.conn_splits)
    assert len(set(pick_central.tolist())) >= 3  # the choice is not constant: the comparison is not vacuous
    for k, (i, j) in enumerate(central):
        got = []
        for rid in (i, j):
            xv, cv, uv = view(rid, nbrs[rid], x, cov, u)
            mine = [(min(rid, q), max(rid, q)) for q in nbrs[rid]]  # the robot's pairs in its own batch
            w = problem.edge_weights(OPTIMAL, SPEC, mine, xv, cv, uv)
            rows = problem.build_pair_rows(OPTIMAL, SPEC, xv, cv, [], mine, uv)
            sel = (rows[0] == i) & (rows[1] == j)
            got.append((w[(i, j)], *(a[sel] for a in rows[2:5])))
            me = np.asarray(mine)
            *_, pick = barrier.cbox_composed(xv[me[:, 0]], xv[me[:, 1]], cv[me[:, 0]], cv[me[:, 1]], uv[me[:, 0]],
                                             uv[me[:, 1]], OPTIMAL.r_comm_m, OPTIMAL.gamma_c, OPTIMAL.sigma_c,
                                             OPTIMAL.conn_splits)
            assert pick[mine.index((i, j))] == pick_central[k]  # the same split at i, at j and centrally
        ref_rows = (pi == i) & (pj == j)
        central_rows = (w_central[(i, j)], ai[ref_rows], aj[ref_rows], b[ref_rows])
        for at_i, at_j, cen in zip(got[0], got[1], central_rows, strict=True):
            assert np.array_equal(at_i, at_j) and np.array_equal(at_i, cen), (i, j)  # exact, not approx
        assert got[0][3].shape == (4,)
        # the weight is the chosen split's: the smallest over the candidates (brute force below checks which)
        best = min(ref.edge_weight(ref.cbox(x[i], x[j], cov[i], cov[j], OPTIMAL.r_comm_m, OPTIMAL.gamma_c, SIGMA,
                                            s), u[i], u[j]) for s in CANDIDATES)
        assert w_central[(i, j)] == pytest.approx(best, abs=1e-12)


N_AGENTS = 12


@pytest.mark.parametrize("seed", [0, 3])
def test_agents_hold_bit_identical_connectivity_rows_equal_to_the_central_rows(seed: int) -> None:
    """Step 0 of paper48 (12 robots) as AgentCores on a perfect lockstep channel, conn_split = optimal: both
    ends of every enforced tree edge hold the same four rows, bit for bit, and they are the central row
    builder's rows for the same estimates and nominal controls."""
    scenario = load_scenario("paper48").with_overrides(robots=N_AGENTS, steps=1)
    cfg = dataclasses.replace(control_config(scenario), conn_split="optimal")
    groups = [int(g) for g in group_of(scenario)]
    cores = {r: core.AgentCore(r, groups[r], N_AGENTS, cfg, "dec-lct") for r in range(N_AGENTS)}
    world = World(scenario, seed=seed)
    obs = world.observe()
    first = {r: [core.ObsIn(0, obs.measured[r], obs.cov[r], obs.targets[r])] for r in cores}
    cmds, _ = run_step(cores, 0, first, dict(enumerate(neighbors_of(world.radio_links(), N_AGENTS))))
    assert sorted(cmds) == list(range(N_AGENTS))
    u_nom = np.array([cmds[r].u_nom for r in range(N_AGENTS)])
    tree = sorted(set().union(*(set(c.prev_tree) for c in cores.values())))
    assert len(tree) == N_AGENTS - 1
    central = problem.build_rows(cfg, MethodSpec.for_method("central-lct", cfg), obs.measured, obs.cov, [], tree,
                                 u_nom=u_nom)
    e = np.asarray(tree)
    _, _, _, pick = barrier.cbox_composed(obs.measured[e[:, 0]], obs.measured[e[:, 1]], obs.cov[e[:, 0]],
                                          obs.cov[e[:, 1]], u_nom[e[:, 0]], u_nom[e[:, 1]], cfg.r_comm_m,
                                          cfg.gamma_c, cfg.sigma_c, cfg.conn_splits)
    assert (pick != 0).any()  # some edge is built with a split other than the fixed one
    for i, j in tree:
        held = []
        for me, other in ((i, j), (j, i)):
            agent = cores[me].admm
            assert agent is not None
            lp = agent.problem
            s = lp.rows_of(other)
            conn = lp.row_kind[s] == problem.CONNECTIVITY
            a_first = np.where(lp.own_first[s][:, None], lp.a_own[s], lp.a_other[s])[conn]
            a_second = np.where(lp.own_first[s][:, None], lp.a_other[s], lp.a_own[s])[conn]
            held.append((a_first, a_second, lp.b[s][conn]))
        sel = (central.pi == i) & (central.pj == j) & (central.kind == problem.CONNECTIVITY)
        want = (central.ai[sel], central.aj[sel], central.b[sel])
        assert want[2].shape == (4,)
        for at_i, at_j, cen in zip(held[0], held[1], want, strict=True):
            assert np.array_equal(at_i, at_j) and np.array_equal(at_i, cen), (i, j)


# ---------------------------------------------------------------------------------------------- (b) validity

M = 200_000
SE = math.sqrt(SIGMA * (1.0 - SIGMA) / M)
ALPHA = 0.5
COV = ref.COV
L = np.linalg.cholesky(COV)


def _unit(rng: np.random.Generator) -> np.ndarray:
    th = rng.uniform(0.0, 2.0 * math.pi)
    return np.array([math.cos(th), math.sin(th)])


def _rot(v: np.ndarray, phi: float) -> np.ndarray:
    return np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]]) @ v


def test_every_candidate_split_spends_exactly_the_miss_budget_and_keeps_eps_lo() -> None:
    got = OPTIMAL.conn_splits
    assert len(got) == len(CANDIDATES)
    for (h, lo, rest), (rh, rlo, rrest) in zip(got, CANDIDATES, strict=True):
        assert (h, lo) == (rh, rlo) and rest == pytest.approx(rrest, abs=1e-15)
        assert lo == 0.05 and min(h, lo, rest) > 0.0 and h + lo + rest == pytest.approx(1.0, abs=1e-15)
    assert ControlConfig(conn_split="fixed").conn_splits == (FIXED,)


@pytest.mark.parametrize("gamma", [1.0, 2.0, 5.0], ids=lambda g: f"gamma{g:g}")
@pytest.mark.parametrize("split", range(len(CANDIDATES)), ids=lambda k: f"split{k}")
def test_every_candidate_split_holds_with_probability_sigma_at_active_boundary_controls(split: int,
                                                                                       gamma: float) -> None:
    """For one random pair per (split, gamma): the true relative position lies in the split's box with
    probability >= sigma (the union bound the split spends), and at controls on the boundary of the four rows
    where a row (not alpha) is active, the true-state condition -2 x_ij^T (u_i - u_j) + gamma (R_c^2 - |x_ij|^2)
    >= 0 holds with probability >= sigma. Tolerance: 4 binomial standard errors at p = sigma."""
    rng = np.random.default_rng([split, int(gamma), 15])
    r_c = 0.6
    sp = OPTIMAL.conn_splits[split]
    cov = COV[None]
    tries = 0
    while True:  # a pair whose rows hold at u = 0 and where pushing apart is stopped by a row
        tries += 1
        assert tries < 1000
        xj = rng.uniform(-1.0, 1.0, 2)
        xi = xj + rng.uniform(0.25, 0.5) * _unit(rng)
        ci, cj, cb = barrier.cbox(xi[None], xj[None], cov, cov, r_c, gamma, SIGMA, sp)
        ai, aj, b = ci[0], cj[0], cb[0]
        if np.any(b < 0):
            continue
        n = (xi - xj) / np.linalg.norm(xi - xj)
        di, dj = _rot(n, rng.uniform(-1.0, 1.0)), _rot(-n, rng.uniform(-1.0, 1.0))
        slope = ai @ di + aj @ dj
        t = float(np.min(np.where(slope < 0, b / np.where(slope < 0, -slope, 1.0), np.inf)))
        if t < ALPHA:
            break
    ui, uj = t * di, t * dj
    vals = ai @ ui + aj @ uj + b
    assert vals.min() == pytest.approx(0.0, abs=1e-12) and vals.min() >= -1e-12  # tight: on the boundary
    ei = rng.standard_normal((M, 2)) @ L.T
    ej = rng.standard_normal((M, 2)) @ L.T
    xij = (xi - ei) - (xj - ej)
    # the box, rebuilt here from the split (docs/algorithms.md): n-coordinate in [a_lo, a_hi], t in +-beta
    S = 2.0 * COV
    tt = np.array([-n[1], n[0]])
    s_n, s_t = math.sqrt(n @ S @ n), math.sqrt(tt @ S @ tt)
    d = float(np.linalg.norm(xi - xj))
    e_hi, e_lo, e_b = (f * EPS for f in sp)
    a_hi, a_lo = d + ref.quantile(1.0 - e_hi) * s_n, d - ref.quantile(1.0 - e_lo) * s_n
    beta = ref.quantile(1.0 - e_b / 2.0) * s_t
    cn, ct = xij @ n, xij @ tt
    p_box = float(np.mean((cn <= a_hi) & (cn >= a_lo) & (np.abs(ct) <= beta)))
    assert p_box >= SIGMA - 4.0 * SE, p_box
    c = -2.0 * xij @ (ui - uj) + gamma * (r_c**2 - np.einsum("mk,mk->m", xij, xij))
    p_hat = float(np.mean(c >= 0))
    print(f"split {sp} gamma {gamma}: p_box {p_box:.4f} p_hat {p_hat:.4f}")
    assert p_hat >= SIGMA - 4.0 * SE, p_hat


# ---------------------------------------------------------------------------------------------- (c) optimality


@pytest.mark.parametrize("seed", range(8), ids=lambda s: f"seed{s}")
def test_the_chosen_split_is_the_brute_force_optimum_and_never_worse_than_the_fixed_split(seed: int) -> None:
    """Random pairs (distances 0.2-0.6 m, random covariances, nominal controls in the 8-gon disc): the revision
    of the chosen rows, max(0, w) and the signed w itself, equals the minimum over the candidates computed with
    the reference rows, is <= the fixed split's, and the chosen index is the first minimiser."""
    rng = np.random.default_rng(seed)
    m = 60
    xj = rng.uniform(-1.0, 1.0, (m, 2))
    xi = xj + rng.uniform(0.2, 0.6, m)[:, None] * np.stack([_unit(rng) for _ in range(m)])
    Si = np.stack([random_spd(rng) for _ in range(m)])
    Sj = np.stack([random_spd(rng) for _ in range(m)])
    ang = rng.uniform(0.0, 2.0 * math.pi, (m, 2))
    mag = rng.uniform(0.0, 0.5 * math.cos(math.pi / 8), (m, 2))
    ui = mag[:, :1] * np.column_stack([np.cos(ang[:, 0]), np.sin(ang[:, 0])])
    uj = mag[:, 1:] * np.column_stack([np.cos(ang[:, 1]), np.sin(ang[:, 1])])
    ai, aj, b = problem.conn_rows(OPTIMAL, SPEC, xi, xj, Si, Sj, ui, uj)
    *_, pick = barrier.cbox_composed(xi, xj, Si, Sj, ui, uj, OPTIMAL.r_comm_m, OPTIMAL.gamma_c, SIGMA,
                                     OPTIMAL.conn_splits)
    w_chosen = barrier.edge_weight(ai, aj, b, ui, uj)
    violated = better = 0
    for k in range(m):
        w = [ref.edge_weight(ref.cbox(xi[k], xj[k], Si[k], Sj[k], 0.6, 2.0, SIGMA, s), ui[k], uj[k])
             for s in CANDIDATES]
        assert w_chosen[k] == pytest.approx(min(w), abs=1e-12)
        assert max(w_chosen[k], 0.0) <= max(w[0], 0.0) + 1e-12  # the required revision never grows
        best = int(np.argmin(w))
        if sorted(w)[1] - sorted(w)[0] > 1e-9:  # no near tie: the reference's argmin is the chosen index
            assert pick[k] == best
        violated += w[0] > 0
        better += max(w[0], 0.0) - max(min(w), 0.0) > 1e-6
    assert violated >= 5 and better >= 3  # instances where the nominal controls violate, and the choice helps


def test_optimal_split_needs_the_nominal_controls() -> None:
    x, cov, u = swarm(0, n=3)
    with pytest.raises(ValueError, match="nominal controls"):
        problem.build_pair_rows(OPTIMAL, SPEC, x, cov, [], [(0, 1)])
    # the fixed split does not use them, and deterministic (mccst) rows have no split
    fixed_cfg = ControlConfig(conn_split="fixed")
    fixed = problem.build_pair_rows(fixed_cfg, SPEC, x, cov, [], [(0, 1)])
    assert np.array_equal(fixed[4], problem.build_pair_rows(fixed_cfg, SPEC, x, cov, [], [(0, 1)], u)[4])
    mccst = MethodSpec.for_method("mccst", OPTIMAL)
    assert np.array_equal(problem.build_pair_rows(OPTIMAL, mccst, x, cov, [], [(0, 1)])[4],
                          problem.build_pair_rows(fixed_cfg, mccst, x, cov, [], [(0, 1)])[4])


@pytest.mark.parametrize(("table", "field"), [
    ({"conn_split": "best"}, "conn_split"),
    ({"conn_split": 1}, "conn_split"),
    ({"conn_split": "optimal", "eps_split": [0.5, 0.25, 0.25]}, "eps_split"),
])
def test_bad_conn_split_settings_are_rejected_and_named(table: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=f"^{field}: "):
        ControlConfig.from_mapping(table)


def test_conn_split_is_read_from_a_table_and_defaults_to_fixed() -> None:
    assert ControlConfig.from_mapping({"conn_split": "optimal"}).conn_split == "optimal"
    assert ControlConfig().conn_split == "fixed"  # the measured default (docs/algorithms.md)
