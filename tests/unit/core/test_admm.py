"""C-ADMM (docs/algorithms.md, "C-ADMM"): both variants against the centralised QP, the anchored split, the
infeasible 3-cycle, delivery-order invariance, dropped and silent partners, and the local QP backends.

The reference is always independent of the code under test: :class:`CentralQp` (OSQP on the whole swarm),
the instance's own untightened rows, or the other local QP backend.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from swarm_agents.core import problem, tree
from swarm_agents.core.admm import AdmmAgent, AdmmPacket, AdmmProtocolError
from swarm_agents.core.admm_sync import SyncResult, run_sync
from swarm_agents.core.barrier import octagon
from swarm_agents.core.config import AdmmVariant, ControlConfig, MethodSpec
from swarm_agents.core.localqp import LocalProblem, LocalQp, admm_constraints
from swarm_agents.core.problem import SAFETY, RowSet
from swarm_agents.core.qp import CentralQp

F = NDArray[np.float64]
RHO: dict[AdmmVariant, float] = {"one-exchange": 0.25, "two-exchange": 0.5}  # 6.7 and 6.5
VARIANTS: tuple[AdmmVariant, ...] = ("one-exchange", "two-exchange")
SHAPES = {12: (4, 3), 48: (8, 6)}


def instance(n: int, seed: int) -> tuple[ControlConfig, RowSet, F]:
    """Jittered 0.2 m grid (8x6 for N = 48), Sigma = diag(0.003, 0.004), 4x3 subgroup blocks, random targets."""
    nx, ny = SHAPES[n]
    cfg = ControlConfig()
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(nx) * 0.2, np.arange(ny) * 0.2)
    x = np.stack([gx.ravel(), gy.ravel()], axis=1)
    x = x - x.mean(axis=0) + rng.uniform(-0.03, 0.03, x.shape)
    cov = np.tile(np.diag([0.003, 0.004]), (n, 1, 1))
    idx = np.arange(n)
    groups = (idx % nx) // 4 + ((nx + 3) // 4) * ((idx // nx) // 3)
    u_nom = problem.nominal_control(x, rng.uniform(-1.5, 1.5, (n, 2)), cfg)
    spec = MethodSpec.for_method("central-lct", cfg)
    edges = problem.candidate_edges(x, cfg.r_comm_m, None)
    t = tree.lct(list(range(n)), problem.edge_weights(cfg, spec, edges, x, cov, u_nom), [int(g) for g in groups])
    assert t.status == "ok"
    return cfg, problem.build_rows(cfg, spec, x, cov, edges, t.edges, u_nom=u_nom), u_nom


def central(cfg: ControlConfig, rows: RowSet, u_nom: F, delta: float = 0.0) -> tuple[F, float]:
    """Central optimum (and its cost) of the rows with constants reduced by delta."""
    r = dataclasses.replace(rows, b=rows.b - delta)
    res = CentralQp(cfg.alpha_mps, cfg.slack_weight).solve(r, u_nom)
    assert res.status == "optimal"
    return res.u, float(((res.u - u_nom) ** 2).sum())


def cfg_for(cfg: ControlConfig, variant: AdmmVariant, **kw: object) -> ControlConfig:
    return dataclasses.replace(cfg, admm_variant=variant, admm_rho=RHO[variant], **kw)  # type: ignore[arg-type]


def in_octagon(u: F, alpha: float) -> bool:
    oa, ou = octagon(alpha)
    return bool(np.all(u @ oa.T <= ou + 1e-9))


CASES = [(12, 0), (12, 1), (48, 0), (48, 2)]


@pytest.fixture(scope="module")
def instances() -> dict[tuple[int, int], tuple[ControlConfig, RowSet, F, F]]:
    out = {}
    for n, seed in CASES:
        cfg, rows, u_nom = instance(n, seed)
        out[(n, seed)] = (cfg, rows, u_nom, central(cfg, rows, u_nom)[0])
    return out


# ------------------------------------------------------------------------------------------------ equivalence
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("n", "seed"), CASES)
def test_admm_matches_central_qp(instances: dict[tuple[int, int], tuple[ControlConfig, RowSet, F, F]],
                                 variant: AdmmVariant, n: int, seed: int) -> None:
    cfg, rows, u_nom, u_star = instances[(n, seed)]
    res = run_sync(cfg_for(cfg, variant, admm_delta_mps=0.0, admm_certified=False, admm_anchored=False), rows,
                   u_nom, max_iter=200)
    assert np.abs(res.u - u_star).max() <= 1e-3
    assert res.residual[-1] <= 1e-2 * res.residual[0]
    assert res.status == "converged"
    assert all(r.applied == "own_copy" for r in res.results)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("n", "seed"), CASES)
def test_anchored_split_is_exactly_feasible(instances: dict[tuple[int, int], tuple[ControlConfig, RowSet, F, F]],
                                            variant: AdmmVariant, n: int, seed: int) -> None:
    """3.5 / 6.6.3: after tightened ADMM the anchored split satisfies every untightened pair row.

    Its cost lies between the central optimum and the tightened central optimum (anchors at the tightened
    optimum are feasible for every local anchored QP). Max-norm distance to u* is bounded by the tightening
    itself, not 1e-2: here |u*_delta - u*| is already 1-2e-2 at delta = 0.005.
    """
    cfg, rows, u_nom, u_star = instances[(n, seed)]
    delta = 0.005
    res = run_sync(cfg_for(cfg, variant, admm_delta_mps=delta, admm_certified=False, admm_anchored=True), rows,
                   u_nom, max_iter=200)
    assert res.status == "converged"
    assert all(r.applied == "anchored" for r in res.results)
    pair, single = rows.residuals(res.u)
    assert pair.min() >= -1e-6
    assert single.size == 0 or single.min() >= -1e-6
    assert in_octagon(res.u, cfg.alpha_mps)
    _, cost_star = central(cfg, rows, u_nom)
    _, cost_tight = central(cfg, rows, u_nom, delta)
    cost = float(((res.u - u_nom) ** 2).sum())
    assert cost_star - 1e-7 <= cost <= cost_tight + 1e-5
    assert np.abs(res.u - u_star).max() <= 5e-2


def cycle_rows(c: float = 0.1) -> RowSet:
    """u0x - u1x >= c, u1x - u2x >= c, u2x - u0x >= c (normalised): each local set feasible, the joint one not."""
    r2 = math.sqrt(2.0)
    ai = np.array([[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]]) / r2
    return RowSet(pi=np.array([0, 1, 0]), pj=np.array([1, 2, 2]), ai=ai, aj=-ai, b=np.full(3, -c / r2),
                  kind=np.full(3, SAFETY), si=np.zeros(0, np.int64), sa=np.zeros((0, 2)), sb=np.zeros(0))


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("stop_streak", [None, 3])
def test_infeasible_cycle_is_flagged_stalled(variant: AdmmVariant, stop_streak: int | None) -> None:
    rows = cycle_rows()
    u_nom = np.array([[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]])
    for i in range(3):  # every local problem alone is feasible (6.5)
        lp = LocalProblem.from_rows(i, rows, u_nom[i])
        A, lo, hi, ns = admm_constraints(lp, lp.partners, (), alpha=0.5, delta=0.0)
        sol = LocalQp(np.ones(A.shape[1]), A, lo, hi, n_soft=ns, backend="daqp", slack_weight=1e4).solve(
            np.zeros(A.shape[1]))
        assert sol.status == "solved"
    cfg = dataclasses.replace(ControlConfig(), admm_delta_mps=0.0)
    res = run_sync(cfg_for(cfg, variant), rows, u_nom, max_iter=100, stop_streak=stop_streak)
    assert all(r.status == "stalled" for r in res.results)
    assert res.status == "stalled"
    assert res.residual[-1] > 0.1


# ------------------------------------------------------------------------------------------------ determinism
@pytest.fixture(scope="module")
def small() -> tuple[ControlConfig, RowSet, F]:
    return instance(12, 3)


def _same(a: SyncResult, b: SyncResult) -> bool:
    return (np.array_equal(a.u, b.u) and np.array_equal(a.residual, b.residual) and a.rounds == b.rounds
            and all(np.array_equal(x.own_history, y.own_history) and x.status == y.status
                    for x, y in zip(a.results, b.results, strict=True)))


@pytest.mark.parametrize("variant", VARIANTS)
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1))
def test_delivery_order_does_not_change_the_result(small: tuple[ControlConfig, RowSet, F], variant: AdmmVariant,
                                                   seed: int) -> None:
    cfg, rows, u_nom = small
    c = cfg_for(cfg, variant)

    def shuffle(receiver: int, rnd: int, senders: list[int]) -> list[int]:
        order = np.random.default_rng([seed, receiver, rnd]).permutation(len(senders))
        return [senders[k] for k in order]

    def drop(s: int, r: int, k: int) -> bool:
        return bool(np.random.default_rng([seed, s, r, k]).random() < 0.1)

    base = run_sync(c, rows, u_nom, max_iter=40, stop_streak=4, drop=drop)
    assert _same(base, run_sync(c, rows, u_nom, max_iter=40, stop_streak=4, drop=drop, permute=shuffle))


# ------------------------------------------------------------------------------------------------ robustness
@pytest.mark.parametrize("variant", VARIANTS)
def test_random_drops_keep_the_result_finite_and_bounded(small: tuple[ControlConfig, RowSet, F],
                                                         variant: AdmmVariant) -> None:
    cfg, rows, u_nom = small

    def drop(s: int, r: int, k: int) -> bool:
        return bool(np.random.default_rng([20, s, r, k]).random() < 0.2)

    res = run_sync(cfg_for(cfg, variant), rows, u_nom, max_iter=60, drop=drop)
    assert np.all(np.isfinite(res.u))
    assert in_octagon(res.u, cfg.alpha_mps)
    pair, _ = rows.residuals(res.u)
    assert pair.min() >= -0.02


@pytest.mark.parametrize("variant", VARIANTS)
def test_silent_partner_is_half_split_on_both_ends(small: tuple[ControlConfig, RowSet, F],
                                                   variant: AdmmVariant) -> None:
    """6.6.4: robot 5 never gets through; after tau_max its partners use the half-split rows, and robot 5,
    seeing itself omitted, half-splits every link too. Half-split rows sum to the pair row, so those pair rows
    hold at the applied controls."""
    cfg, rows, u_nom = small
    silent = 5
    res = run_sync(cfg_for(cfg, variant), rows, u_nom, max_iter=60, drop=lambda s, r, k: s == silent)
    partners = LocalProblem.from_rows(silent, rows, u_nom[silent]).partners
    assert res.results[silent].half_split_partners == partners
    for p in partners:
        assert silent in res.results[p].half_split_partners
    touching = (rows.pi == silent) | (rows.pj == silent)
    pair, _ = rows.residuals(res.u)
    assert pair[touching].min() >= -1e-9
    assert np.all(np.isfinite(res.u)) and in_octagon(res.u, cfg.alpha_mps)


def test_one_exchange_dual_invariant_survives_one_sided_loss(small: tuple[ControlConfig, RowSet, F]) -> None:
    """Under one-directional losses the mirrored owner-side duals still converge to the central optimum."""
    cfg, rows, u_nom = small
    u_star, _ = central(cfg, rows, u_nom)

    def drop(s: int, r: int, k: int) -> bool:  # only i -> j with i < j, in a fifth of the early rounds
        return s < r and k < 60 and bool(np.random.default_rng([3, s, r, k]).random() < 0.2)

    res = run_sync(cfg_for(cfg, "one-exchange", admm_delta_mps=0.0, admm_certified=False, admm_anchored=False), rows,
                   u_nom, max_iter=200, drop=drop)
    assert np.abs(res.u - u_star).max() <= 1e-3


def test_warm_start_from_the_same_problem_starts_converged(small: tuple[ControlConfig, RowSet, F]) -> None:
    cfg, rows, u_nom = small
    u_star, _ = central(cfg, rows, u_nom)
    for variant in VARIANTS:
        c = cfg_for(cfg, variant, admm_delta_mps=0.0, admm_certified=False, admm_anchored=False)
        first = run_sync(c, rows, u_nom, max_iter=200)
        again = run_sync(c, rows, u_nom, max_iter=3, warm=first.warm())
        assert np.abs(again.trajectory()[0] - u_star).max() <= 1e-4


# ------------------------------------------------------------------------------------------------ agent API
def test_local_problem_orients_rows_towards_the_robot(small: tuple[ControlConfig, RowSet, F]) -> None:
    _, rows, u_nom = small
    rng = np.random.default_rng(1)
    u = rng.uniform(-0.3, 0.3, (u_nom.shape[0], 2))
    pair, _ = rows.residuals(u)
    for rid in range(u_nom.shape[0]):
        lp = LocalProblem.from_rows(rid, rows, u_nom[rid])
        sel = np.flatnonzero((rows.pi == rid) | (rows.pj == rid))
        assert sorted(lp.partners) == list(lp.partners)
        got = lp.pair_values(u[rid], {p: u[p] for p in lp.partners})
        assert np.allclose(np.sort(got), np.sort(pair[sel]), atol=1e-15)


def test_agent_refuses_illegal_driving(small: tuple[ControlConfig, RowSet, F]) -> None:
    cfg, rows, u_nom = small
    lp = LocalProblem.from_rows(0, rows, u_nom[0])
    agent = AdmmAgent(cfg, lp, {v: u_nom[v] for v in (0, *lp.partners)})
    with pytest.raises(AdmmProtocolError):
        agent.on_round({})
    pkt = agent.start()
    assert pkt is not None and pkt.round == 1 and not pkt.done
    future = AdmmPacket(sender=lp.partners[0], round=2, iteration=2, phase="exchange", own=np.zeros(2),
                        copies={0: np.zeros(2)}, streak=0, done=False)
    with pytest.raises(AdmmProtocolError):
        agent.on_round({lp.partners[0]: future})
    with pytest.raises(AdmmProtocolError):
        agent.result()


def test_malformed_packets_are_rejected_not_used(small: tuple[ControlConfig, RowSet, F]) -> None:
    cfg, rows, u_nom = small
    lp = LocalProblem.from_rows(0, rows, u_nom[0])
    agent = AdmmAgent(cfg, lp, {v: u_nom[v] for v in (0, *lp.partners)})
    agent.start()
    p = lp.partners[0]
    bad = AdmmPacket(sender=p, round=1, iteration=1, phase="exchange", own=np.array([np.nan, 0.0]),
                     copies={0: np.zeros(2)}, streak=0, done=False)
    out = agent.on_round({p: bad})
    assert agent.rejected == 1
    assert out is not None and np.all(np.isfinite(out.own))


# ------------------------------------------------------------------------------------------------ local QP
@pytest.mark.parametrize("seed", range(6))
def test_daqp_and_osqp_local_solves_agree(seed: int) -> None:
    cfg, rows, u_nom = instance(12 if seed % 2 else 48, seed)
    rng = np.random.default_rng(seed)
    for rid in rng.choice(u_nom.shape[0], 4, replace=False):
        lp = LocalProblem.from_rows(int(rid), rows, u_nom[rid])
        A, lo, hi, ns = admm_constraints(lp, lp.partners, (), alpha=cfg.alpha_mps, delta=0.005)
        h = np.asarray(rng.uniform(0.5, 5.0, A.shape[1]), dtype=np.float64)
        dq = LocalQp(h, A, lo, hi, n_soft=ns, backend="daqp", slack_weight=1e4)
        oq = dq.with_backend("osqp")
        for _ in range(3):
            f = -h * np.asarray(rng.uniform(-0.6, 0.6, A.shape[1]), dtype=np.float64)
            a, b = dq.solve(f), oq.solve(f)
            assert a.status == b.status == "solved"
            assert np.abs(a.x - b.x).max() <= 1e-6


def test_infeasible_local_qp_falls_back_to_slacks_on_both_backends() -> None:
    # u_x >= 0.6 is outside the 8-gon of radius 0.5 cos(pi/8): infeasible, the slack QP keeps the bound hard
    A = np.array([[1.0, 0.0]])
    oa, ou = octagon(0.5)
    A_all = np.vstack([A, oa])
    lo = np.concatenate([[0.6], np.full(8, -np.inf)])
    hi = np.concatenate([[np.inf], ou])
    sols = [LocalQp(np.full(2, 2.0), A_all, lo, hi, n_soft=1, backend=b, slack_weight=1e4).solve(np.zeros(2))
            for b in ("daqp", "osqp")]
    for s in sols:
        assert s.status == "slack"
        assert in_octagon(s.x[None, :], 0.5)
    assert np.abs(sols[0].x - sols[1].x).max() <= 1e-6
    assert sols[0].x[0] == pytest.approx(0.5 * math.cos(math.pi / 8.0), abs=1e-6)


def test_packets_without_duals_fall_back_to_plain_one_exchange(small: tuple[ControlConfig, RowSet, F]) -> None:
    """A shell that does not carry ``duals`` gets 6.7 as written (owner accumulates its link terms)."""
    cfg, rows, u_nom = small
    u_star, _ = central(cfg, rows, u_nom)
    c = cfg_for(cfg, "one-exchange", admm_delta_mps=0.0, admm_certified=False, admm_anchored=False, admm_max_iter=200)
    n = u_nom.shape[0]
    problems = [LocalProblem.from_rows(i, rows, u_nom[i]) for i in range(n)]
    agents = [AdmmAgent(c, lp, {v: u_nom[v] for v in (i, *lp.partners)}) for i, lp in enumerate(problems)]
    out = {i: a.start() for i, a in enumerate(agents)}
    while not all(a.finished for a in agents):
        stripped = {i: None if p is None else dataclasses.replace(p, duals={}) for i, p in out.items()}
        out = {}
        for i, a in enumerate(agents):
            if not a.finished:
                inbox = {s: pk for s in problems[i].partners if (pk := stripped.get(s)) is not None}
                out[i] = a.on_round(inbox)
    u = np.array([a.result().u for a in agents])
    assert np.abs(u - u_star).max() <= 1e-3


def test_isolated_robot_finishes_at_start() -> None:
    cfg = ControlConfig()
    empty = RowSet(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                   np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0))
    agent = AdmmAgent(cfg, LocalProblem.from_rows(0, empty, np.array([0.3, 0.1])))
    assert agent.start() is None and agent.finished
    res = agent.result()
    assert res.status == "converged" and np.allclose(res.u, [0.3, 0.1], atol=1e-9)
