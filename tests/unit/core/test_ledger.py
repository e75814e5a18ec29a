"""The split ledger (docs/algorithms.md, "The certified answer"): the shares of a row never sum past the row,
whatever is lost; an answer interrupted at any round satisfies every row of the central problem built from the
same estimates; and with enough rounds the certified answer is the central optimum.

References are independent of the ledger: the RowSet's own residuals (the central problem's rows), CentralQp
(OSQP on the whole swarm), and the row bookkeeping re-derived here from the RowSet.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.typing import NDArray

from swarm_agents.core import problem, tree
from swarm_agents.core.admm import AdmmAgent
from swarm_agents.core.admm_sync import run_sync
from swarm_agents.core.config import ControlConfig, MethodSpec
from swarm_agents.core.ledger import SplitLedger, row_partner_values
from swarm_agents.core.localqp import LocalProblem
from swarm_agents.core.problem import RowSet
from swarm_agents.core.qp import CentralQp

F = NDArray[np.float64]


def safe_state(seed: int, n_x: int = 4, n_y: int = 3) -> tuple[ControlConfig, RowSet, F]:
    """A jittered 0.25 m grid whose every row holds at u = 0 (b >= 0): two obstacles, grid-neighbour tree."""
    n = n_x * n_y
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(n_x) * 0.25, np.arange(n_y) * 0.25)
    x = np.stack([gx.ravel(), gy.ravel()], axis=1)
    x = x - x.mean(axis=0) + rng.uniform(-0.03, 0.03, x.shape)
    cfg = ControlConfig(obstacles=((0.0, 0.125 * n_y + 0.25), (0.125 * n_x + 0.28, -0.1)))
    cov = np.tile(np.diag([0.003, 0.004]), (n, 1, 1))
    u_nom = problem.nominal_control(x, rng.uniform(-1.5, 1.5, (n, 2)), cfg)
    spec = MethodSpec.for_method("central-lct", cfg)
    edges = problem.candidate_edges(x, 0.3, None)
    t = tree.lct(list(range(n)), problem.edge_weights(cfg, spec, edges, x, cov, u_nom), [0] * n)
    rows = problem.build_rows(cfg, spec, x, cov, edges, t.edges, u_nom=u_nom)
    assert rows.b.min() >= 0.0 and rows.sb.min(initial=0.0) >= 0.0  # the property's precondition
    assert rows.sb.shape[0] > 0 and (rows.kind == problem.CONNECTIVITY).any()
    return cfg, rows, u_nom


def _tight_grid(seed: int) -> tuple[ControlConfig, F, F, F, MethodSpec, list[tuple[int, int]]]:
    """A jittered 0.2 m grid of 48: config, estimates, covariances, nominal controls, spec, candidate edges."""
    n_x, n_y, n = 8, 6, 48
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(n_x) * 0.2, np.arange(n_y) * 0.2)
    x = np.stack([gx.ravel(), gy.ravel()], axis=1)
    x = x - x.mean(axis=0) + rng.uniform(-0.03, 0.03, x.shape)
    cfg = ControlConfig()
    cov = np.tile(np.diag([0.003, 0.004]), (n, 1, 1))
    u_nom = problem.nominal_control(x, rng.uniform(-1.5, 1.5, (n, 2)), cfg)
    spec = MethodSpec.for_method("central-lct", cfg)
    return cfg, x, cov, u_nom, spec, problem.candidate_edges(x, cfg.r_comm_m, None)


def tight_state(seed: int) -> tuple[ControlConfig, RowSet, F]:
    """``_tight_grid`` with rows that u = 0 violates (b < 0): only joint motion repairs them."""
    cfg, x, cov, u_nom, spec, edges = _tight_grid(seed)
    n = x.shape[0]
    t = tree.lct(list(range(n)), problem.edge_weights(cfg, spec, edges, x, cov, u_nom), [0] * n)
    rows = problem.build_rows(cfg, spec, x, cov, edges, t.edges, u_nom=u_nom)
    assert (rows.b < 0).any()
    return cfg, rows, u_nom


def local_rows(rows: RowSet, rid: int) -> NDArray[np.int64]:
    """The RowSet indices of robot rid's pair rows in its local order (by partner, RowSet order within)."""
    sel = np.flatnonzero((rows.pi == rid) | (rows.pj == rid))
    partner = np.where(rows.pi[sel] == rid, rows.pj[sel], rows.pi[sel])
    return sel[np.argsort(partner, kind="stable")]


def assert_between_central_optima(cfg: ControlConfig, rows: RowSet, u_nom: F, u: F) -> None:
    """``u`` satisfies every untightened row and its cost lies between the central optimum of ``rows`` and the
    optimum of the rows tightened by delta (both by CentralQp)."""
    pair, single = rows.residuals(u)
    assert pair.min() >= -1e-9 and single.min(initial=0.0) >= -1e-9
    qp = CentralQp(cfg.alpha_mps, cfg.slack_weight)
    star = qp.solve(rows, u_nom)
    tight = qp.solve(dataclasses.replace(rows, b=rows.b - cfg.admm_delta_mps), u_nom)
    assert star.status == "optimal" and tight.status == "optimal"
    cost = float(((u - u_nom) ** 2).sum())
    assert float(((star.u - u_nom) ** 2).sum()) - 1e-7 <= cost <= float(((tight.u - u_nom) ** 2).sum()) + 1e-5


def lossy(p: float, seed: int):  # type: ignore[no-untyped-def]
    def drop(s: int, r: int, k: int) -> bool:
        return p > 0 and bool(np.random.default_rng([seed, s, r, k]).random() < p)
    return drop


# ------------------------------------------------------------------------------------------ the invariant
@pytest.mark.parametrize(("seed", "p", "rescue"), [(0, 0.0, False), (1, 0.3, False), (2, 0.6, False),
                                                  (0, 0.3, True), (1, 0.6, True)])
def test_shares_of_a_row_never_sum_past_the_row(seed: int, p: float, rescue: bool) -> None:
    """At every round, under loss, for every pair row: c_i + c_j <= b (the bookkeeping re-derived here), also
    when partners of a short robot offer it more than the target (``admm_rescue``)."""
    cfg, rows, u_nom = tight_state(seed)
    cfg = dataclasses.replace(cfg, admm_rescue=rescue)
    n = u_nom.shape[0]
    index = [local_rows(rows, i) for i in range(n)]
    worst = [-np.inf]
    gave = [0.0]

    def check(rnd: int, agents: list[AdmmAgent]) -> None:  # type: ignore[override]
        total = np.zeros(rows.b.shape[0])
        for i, a in enumerate(agents):
            led = a.ledger
            assert led is not None
            np.add.at(total, index[i], led.shares())
            gave[0] += float(led.given.sum())
        worst[0] = max(worst[0], float((total - rows.b).max()))

    run_sync(cfg, rows, u_nom, max_iter=12, drop=lossy(p, seed), observer=check)  # type: ignore[arg-type]
    assert gave[0] > 0.0  # slack did move
    assert worst[0] <= 1e-12


# ------------------------------------------------------------------------------------------ deadlines
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("stop", ["K=1", "K=2", "K=4", "interrupt"])
def test_the_deadline_answer_satisfies_every_central_row(seed: int, stop: str) -> None:
    """From a state where every row holds at u = 0, whatever the budget, the interrupt round or the loss, every
    robot's answer is certified and together the answers satisfy every pair and obstacle row of the central
    problem built from the same estimates, and lie in the 8-gon."""
    cfg, rows, u_nom = safe_state(seed)
    rng = np.random.default_rng(seed)
    p = float(rng.choice([0.0, 0.2, 0.5]))
    if stop == "interrupt":
        res = run_sync(cfg, rows, u_nom, max_iter=40, drop=lossy(p, seed), interrupt_at=int(rng.integers(1, 12)))
    else:
        res = run_sync(cfg, rows, u_nom, max_iter=int(stop[2:]), drop=lossy(p, seed))
    assert all(r.applied == "certified" for r in res.results)
    pair, single = rows.residuals(res.u)
    assert pair.min() >= -1e-9
    assert single.min(initial=0.0) >= -1e-9
    assert (np.hypot(res.u[:, 0], res.u[:, 1]) <= cfg.alpha_mps + 1e-9).all()


def test_rows_hold_wherever_both_robots_are_certified() -> None:
    """From a state that violates rows, a robot may stay uncertified at a small budget; every pair row whose two
    robots are certified still holds, and so does every obstacle row of a certified robot."""
    checked = 0
    for seed in range(3):
        cfg, rows, u_nom = tight_state(seed)
        for k in (1, 2, 4, 8):
            res = run_sync(cfg, rows, u_nom, max_iter=k, drop=lossy(0.2, seed))
            ok = np.array([r.applied == "certified" for r in res.results])
            pair, single = rows.residuals(res.u)
            both = ok[rows.pi] & ok[rows.pj]
            assert pair[both].min(initial=0.0) >= -1e-9
            assert single[ok[rows.si]].min(initial=0.0) >= -1e-9
            checked += int(both.sum())
    assert checked > 1000


def test_interrupt_before_any_round_is_the_half_split() -> None:
    """K = 0: the answer is the robot's QP with every pair row at b/2 (computed here with the central QP on the
    half-split rows of each robot, which decouple)."""
    cfg, rows, u_nom = safe_state(3)
    res = run_sync(cfg, rows, u_nom, max_iter=40, interrupt_at=1)
    for i in range(u_nom.shape[0]):
        sel = local_rows(rows, i)
        a = np.where((rows.pi[sel] == i)[:, None], rows.ai[sel], rows.aj[sel])
        own = rows.si == i
        one = RowSet(pi=np.zeros(0, np.int64), pj=np.zeros(0, np.int64), ai=np.zeros((0, 2)),
                     aj=np.zeros((0, 2)), b=np.zeros(0), kind=np.zeros(0, np.int64),
                     si=np.zeros(len(sel) + int(own.sum()), np.int64),
                     sa=np.concatenate([a, rows.sa[own]]), sb=np.concatenate([0.5 * rows.b[sel], rows.sb[own]]))
        ref = CentralQp(cfg.alpha_mps, cfg.slack_weight).solve(one, u_nom[i: i + 1])
        assert ref.status == "optimal"
        np.testing.assert_allclose(res.u[i], ref.u[0], atol=1e-6)
        assert res.results[i].interrupted and res.results[i].stop_reason == "deadline"


# ------------------------------------------------------------------------------------------ convergence
@pytest.mark.parametrize("seed", [0, 1])
def test_certified_answer_converges_to_the_anchored_answer(seed: int) -> None:
    """After enough rounds the ledger's answer is the anchored split's (the second implementation, which applies
    the split without a ledger), it satisfies every untightened row, and its cost lies between the central
    optimum and the optimum of the rows tightened by delta (both by CentralQp)."""
    cfg, rows, u_nom = tight_state(seed)
    res = run_sync(cfg, rows, u_nom, max_iter=200)
    anch = run_sync(dataclasses.replace(cfg, admm_certified=False, admm_anchored=True), rows, u_nom, max_iter=200)
    assert all(r.applied == "certified" for r in res.results)
    assert all(r.applied == "anchored" for r in anch.results)
    assert np.abs(res.u - anch.u).max() <= 1e-3
    assert_between_central_optima(cfg, rows, u_nom, res.u)


# ------------------------------------------------------------------------------------------ the ledger alone
def _ledger(seed: int = 0, rid: int = 5) -> tuple[SplitLedger, LocalProblem, ControlConfig]:
    cfg, rows, u_nom = safe_state(seed)
    pb = LocalProblem.from_rows(rid, rows, u_nom[rid])
    return SplitLedger(pb, alpha=cfg.alpha_mps, slack_weight=cfg.slack_weight), pb, cfg


def test_an_announcement_only_ever_loosens_and_a_wrong_length_is_rejected() -> None:
    led, pb, _ = _ledger()
    p = pb.partners[0]
    k = pb.rows_of(p).stop - pb.rows_of(p).start
    base = led.shares().copy()
    led.receive(p, np.full(k, 0.01))
    after = led.shares()
    assert (after[pb.rows_of(p)] == base[pb.rows_of(p)] + 0.01).all()
    led.receive(p, np.zeros(k))  # older, smaller announcement: no change
    assert (led.shares() == after).all()
    led.receive(p, np.zeros(k + 1))
    led.receive(p, np.full(k, np.nan))
    assert led.rejected == 2 and (led.shares() == after).all()


def test_a_gift_keeps_the_giver_feasible() -> None:
    """Ask for more than can be afforded: what is committed leaves a common point of every half (checked by the
    robot's own QP with the new shares), and something was given."""
    led, pb, _ = _ledger(seed=4)
    target = led.shares() - 1.0  # give 1 on every row: impossible in full
    gave = led.give_towards(target)
    assert gave > 0.0
    u, ok = led.answer()
    assert ok
    assert (led.values_at(u) >= -1e-9).all()
    assert (pb.single_a @ u + pb.single_b >= -1e-9).all()


def test_targets_of_a_row_sum_to_the_row() -> None:
    """Anchored-split targets computed at both ends from the same anchors sum to b (to rounding)."""
    cfg, rows, u_nom = tight_state(0)
    rng = np.random.default_rng(0)
    z = rng.uniform(-0.3, 0.3, u_nom.shape)
    n = u_nom.shape[0]
    total = np.zeros(rows.b.shape[0])
    for i in range(n):
        pb = LocalProblem.from_rows(i, rows, u_nom[i])
        led = SplitLedger(pb, alpha=cfg.alpha_mps, slack_weight=cfg.slack_weight)
        t = led.targets(z[i], row_partner_values(pb, {p: z[p] for p in pb.partners}))
        np.add.at(total, local_rows(rows, i), t)
    np.testing.assert_allclose(total, rows.b, atol=1e-12)


# ------------------------------------------------------------------------------------------ rows that change
def two_trees(seed: int) -> tuple[ControlConfig, RowSet, RowSet, F]:
    """``tight_state``'s swarm with two row sets that differ only in the tree: the LCT under the nominal
    controls, and under the reversed ones (as when the agreement ends on another tree than the one in force)."""
    cfg, x, cov, u_nom, spec, edges = _tight_grid(seed)
    n = x.shape[0]
    t_a = tree.lct(list(range(n)), problem.edge_weights(cfg, spec, edges, x, cov, u_nom), [0] * n)
    t_b = tree.lct(list(range(n)), problem.edge_weights(cfg, spec, edges, x, cov, -u_nom), [0] * n)
    assert len(set(t_a.edges) ^ set(t_b.edges)) >= 4
    return cfg, problem.build_rows(cfg, spec, x, cov, edges, t_a.edges, u_nom=u_nom), \
        problem.build_rows(cfg, spec, x, cov, edges, t_b.edges, u_nom=u_nom), u_nom


def _row_keys(rows: RowSet) -> list[tuple[float, ...]]:
    return [(int(rows.pi[r]), int(rows.pj[r]), *map(float, rows.ai[r]), *map(float, rows.aj[r]), float(rows.b[r]))
            for r in range(rows.b.shape[0])]


@pytest.mark.parametrize(("seed", "p"), [(0, 0.0), (1, 0.3), (2, 0.5)])
def test_shares_never_sum_past_the_row_while_robots_switch_rows(seed: int, p: float) -> None:
    """Every robot switches from the first tree's rows to the second's at its own round (``AdmmAgent.rebase``, as
    when each robot's tree agreement ends), under loss. At every round, for every row that both of its robots
    hold at that moment: c_i + c_j <= b (re-derived here from the two RowSets, not from the ledgers' own
    bookkeeping). Slack keeps moving on the rows both sets share, and every robot ends certified or not with
    the rows holding wherever both robots are certified."""
    cfg, old, new, u_nom = two_trees(seed)
    n = u_nom.shape[0]
    rng = np.random.default_rng(seed)
    switch = rng.integers(2, 9, n)
    sets = {"old": (old, _row_keys(old), [local_rows(old, i) for i in range(n)]),
            "new": (new, _row_keys(new), [local_rows(new, i) for i in range(n)])}
    holds = ["old"] * n
    worst = [-np.inf]
    checked = [0]

    def observe(rnd: int, agents: list[AdmmAgent]) -> None:  # type: ignore[override]
        for i, a in enumerate(agents):
            if holds[i] == "old" and rnd >= switch[i] and not a.finished:
                a.rebase(LocalProblem.from_rows(i, new, u_nom[i]))
                a.held = False
                holds[i] = "new"
            elif holds[i] == "old":
                a.held = True
        total: dict[tuple[float, ...], list[float]] = {}
        for i, a in enumerate(agents):
            _, keys, index = sets[holds[i]]
            led = a.ledger
            assert led is not None
            for k, c in zip(index[i], led.shares(), strict=True):
                total.setdefault(keys[k], []).append(float(c))
        for key, shares in total.items():
            if len(shares) == 2:  # both robots hold this row now
                worst[0] = max(worst[0], shares[0] + shares[1] - key[-1])
                checked[0] += 1

    res = run_sync(cfg, old, u_nom, max_iter=16, drop=lossy(p, seed), observer=observe)  # type: ignore[arg-type]
    assert holds == ["new"] * n
    assert checked[0] > 5000
    assert worst[0] <= 1e-12
    ok = np.array([r.applied == "certified" for r in res.results])
    pair, single = new.residuals(res.u)
    both = ok[new.pi] & ok[new.pj]
    assert both.sum() > 0.5 * both.shape[0]
    assert pair[both].min(initial=0.0) >= -1e-9
    assert single[ok[new.si]].min(initial=0.0) >= -1e-9


def test_after_a_switch_of_rows_the_answer_converges_to_the_new_central_optimum() -> None:
    """Every robot switches to the second tree's rows at round 5; with enough rounds the certified answer
    satisfies every row of the second set and its cost lies between the central optimum of those rows and the
    optimum of the rows tightened by delta (both by CentralQp)."""
    cfg, old, new, u_nom = two_trees(3)

    def observe(rnd: int, agents: list[AdmmAgent]) -> None:  # type: ignore[override]
        for i, a in enumerate(agents):
            if rnd == 5:
                a.rebase(LocalProblem.from_rows(i, new, u_nom[i]))

    res = run_sync(cfg, old, u_nom, max_iter=200, observer=observe)  # type: ignore[arg-type]
    assert all(r.applied == "certified" for r in res.results)
    assert_between_central_optima(cfg, new, u_nom, res.u)


def test_a_rebased_ledger_keeps_the_split_of_every_unchanged_row() -> None:
    """``SplitLedger.rebased``: a row present in both problems keeps given and received exactly; a new row starts
    at the half split (given = received = 0)."""
    cfg, old, new, u_nom = two_trees(4)
    rid = next(i for i in range(u_nom.shape[0])
               if len(local_rows(old, i)) != len(local_rows(new, i)))
    pa, pb = LocalProblem.from_rows(rid, old, u_nom[rid]), LocalProblem.from_rows(rid, new, u_nom[rid])
    led = SplitLedger(pa, alpha=cfg.alpha_mps, slack_weight=cfg.slack_weight)
    rng = np.random.default_rng(0)
    led.given[:] = rng.uniform(0, 0.01, led.given.shape)
    led.received[:] = rng.uniform(0, 0.01, led.received.shape)
    after = led.rebased(pb)
    keys_a, keys_b = _row_keys(old), _row_keys(new)
    by_key = {keys_a[k]: r for r, k in enumerate(local_rows(old, rid))}
    kept = 0
    for r, k in enumerate(local_rows(new, rid)):
        src = by_key.get(keys_b[k])
        if src is None:
            assert after.given[r] == 0.0 and after.received[r] == 0.0
        else:
            assert after.given[r] == led.given[src] and after.received[r] == led.received[src]
            kept += 1
    assert 0 < kept < len(local_rows(new, rid))
