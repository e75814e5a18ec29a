"""Localization estimators against independent references: batch least squares, Riccati fixed points,
closed forms and a chi-square consistency check."""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.stats import chi2

from swarm_agents.core.estimator import (
    Estimate,
    KalmanEstimator,
    RawEstimator,
    make_estimator,
    nees,
    steady_state_cov,
)

F = NDArray[np.float64]

DT = 0.033
Q_ACT = np.diag([0.05**2, 0.05**2])
R_DIAG = np.diag([0.003, 0.004])
R_CORR = np.array([[0.003, 0.0012], [0.0012, 0.004]])
Q_CORR = np.array([[0.05**2, -0.0009], [-0.0009, 0.03**2]])


def _spd(rng: np.random.Generator, scale: float) -> F:
    """A random well-conditioned symmetric positive definite (2, 2) matrix."""
    a = rng.standard_normal((2, 2))
    return np.asarray(scale * (a @ a.T + 0.5 * np.eye(2)), dtype=np.float64)


def _track(rng: np.random.Generator, n: int, q_act: F, r_seq: list[F]) -> tuple[F, F, F]:
    """Truth (n, 2), commands (n - 1, 2) and measurements (n, 2) of the single-integrator model."""
    x = np.empty((n, 2))
    x[0] = rng.uniform(-2.0, 2.0, 2)
    u = rng.uniform(-0.5, 0.5, (n - 1, 2))
    lq = np.linalg.cholesky(q_act) if np.any(q_act) else np.zeros((2, 2))
    for k in range(n - 1):
        x[k + 1] = x[k] + DT * (u[k] + lq @ rng.standard_normal(2))
    y = np.array([x[k] + np.linalg.cholesky(r_seq[k]) @ rng.standard_normal(2) for k in range(n)])
    return x, u, y


def _run(est: KalmanEstimator | RawEstimator, u: F, y: F, r_seq: list[F]) -> list[Estimate]:
    out = [est.update(y[0], r_seq[0], None)]
    out += [est.update(y[k], r_seq[k], u[k - 1]) for k in range(1, len(y))]
    return out


# ------------------------------------------------------------------------------------ batch least squares

def _batch_wls(u: F, y: F, r_seq: list[F], q_act: F) -> tuple[F, F]:
    """Last state (2,) and its marginal covariance (2, 2) of the full-track weighted least squares.

    Unknowns x_0..x_{n-1}; whitened rows L_R^-1 (x_k - y_k) for every measurement (the first one is the
    prior) and L_W^-1 (x_{k+1} - x_k - dt u_k) for every step, W = dt^2 Q_act. Solved by SVD least squares;
    the covariance is the inverse of the information J^T J.
    """
    n = len(y)
    rows: list[F] = []
    rhs: list[F] = []
    for k in range(n):
        wr = np.linalg.inv(np.linalg.cholesky(r_seq[k]))
        j = np.zeros((2, 2 * n))
        j[:, 2 * k:2 * k + 2] = wr
        rows.append(j)
        rhs.append(wr @ y[k])
    ww = np.linalg.inv(np.linalg.cholesky(DT * DT * q_act))
    for k in range(n - 1):
        j = np.zeros((2, 2 * n))
        j[:, 2 * k:2 * k + 2] = -ww
        j[:, 2 * k + 2:2 * k + 4] = ww
        rows.append(j)
        rhs.append(ww @ (DT * u[k]))
    jac = np.vstack(rows)
    sol = np.linalg.lstsq(jac, np.concatenate(rhs), rcond=None)[0]
    cov = np.linalg.inv(jac.T @ jac)
    return np.asarray(sol[-2:], dtype=np.float64), np.asarray(cov[-2:, -2:], dtype=np.float64)


@pytest.mark.parametrize("case", ["brief", "correlated-varying-R"])
def test_kalman_equals_batch_least_squares(case: str) -> None:
    rng = np.random.default_rng(20240607)
    n = 50
    if case == "brief":
        q_act, r_seq = Q_ACT, [R_DIAG] * n
    else:
        q_act, r_seq = Q_CORR, [_spd(rng, 0.002) for _ in range(n)]
    _, u, y = _track(rng, n, q_act, r_seq)
    est = KalmanEstimator(DT, q_act)
    history = _run(est, u, y, r_seq)
    x_ls, p_ls = _batch_wls(u, y, r_seq, q_act)
    np.testing.assert_allclose(history[-1].x_hat, x_ls, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(history[-1].cov, p_ls, rtol=1e-8, atol=1e-15)
    # Every intermediate step too: the filter at step k is the batch solve of the first k + 1 measurements.
    for k in (1, 5, 20):
        xk, pk = _batch_wls(u[:k], y[:k + 1], r_seq[:k + 1], q_act)
        np.testing.assert_allclose(history[k].x_hat, xk, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(history[k].cov, pk, rtol=1e-8, atol=1e-15)


# -------------------------------------------------------------------------------------------- steady state

def _riccati_fixed_point(dt: float, q_act: F, r: F, iters: int = 20000) -> tuple[F, F]:
    """Prior and posterior by iterating P^- <- P^- - P^- (P^- + R)^-1 P^- + dt^2 Q from P^- = R."""
    w = dt * dt * q_act
    p = r.copy()
    for _ in range(iters):
        post = p - p @ np.linalg.solve(p + r, p)
        nxt = post + w
        if np.max(np.abs(nxt - p)) < 1e-20:
            p = nxt
            break
        p = nxt
    return p, p - p @ np.linalg.solve(p + r, p)


@pytest.mark.parametrize(("q_act", "r"), [(Q_ACT, R_DIAG), (Q_ACT, 0.003 * R_DIAG), (Q_CORR, R_CORR),
                                          (np.diag([1.0, 0.2]), np.diag([0.003, 0.004]))])
def test_steady_state_matches_riccati_iteration(q_act: F, r: F) -> None:
    prior, post = steady_state_cov(DT, q_act, r)
    ref_prior, ref_post = _riccati_fixed_point(DT, q_act, r)
    np.testing.assert_allclose(prior, ref_prior, rtol=1e-9, atol=1e-16)
    np.testing.assert_allclose(post, ref_post, rtol=1e-9, atol=1e-16)
    np.testing.assert_allclose(prior, post + DT * DT * q_act, rtol=1e-12, atol=1e-18)
    assert np.array_equal(prior, prior.T) and np.array_equal(post, post.T)


def test_steady_state_scalar_closed_form_for_diagonal_matrices() -> None:
    # Diagonal Q and R decouple into scalar filters: p^- = (w + sqrt(w^2 + 4 w r)) / 2, p^+ = p^- r / (p^- + r).
    prior, post = steady_state_cov(DT, Q_ACT, R_DIAG)
    for i in range(2):
        w, r = DT * DT * Q_ACT[i, i], R_DIAG[i, i]
        p = 0.5 * (w + math.sqrt(w * w + 4.0 * w * r))
        assert prior[i, i] == pytest.approx(p, rel=1e-12)
        assert post[i, i] == pytest.approx(p * r / (p + r), rel=1e-12)
    assert prior[0, 1] == pytest.approx(0.0, abs=1e-18) and post[0, 1] == pytest.approx(0.0, abs=1e-18)


@pytest.mark.parametrize(("q_act", "r"), [(Q_ACT, R_DIAG), (Q_CORR, R_CORR)])
def test_filter_covariance_converges_to_steady_state(q_act: F, r: F) -> None:
    est = KalmanEstimator(DT, q_act)
    rng = np.random.default_rng(7)
    e = est.update(rng.standard_normal(2), r, None)
    for _ in range(2000):
        e = est.update(rng.standard_normal(2), r, rng.standard_normal(2))
    _, post = steady_state_cov(DT, q_act, r)
    np.testing.assert_allclose(e.cov, post, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(e.cov, post, rtol=1e-9, atol=1e-15)  # far tighter than the brief's 1e-9


def test_steady_state_singular_actuation() -> None:
    r = R_CORR
    zero_prior, zero_post = steady_state_cov(DT, np.zeros((2, 2)), r)
    assert not np.any(zero_prior) and not np.any(zero_post)
    # Rank one: continuous with the DARE of a full-rank Q whose second eigenvalue vanishes.
    q1 = np.diag([0.05**2, 0.0])
    prior, post = steady_state_cov(DT, q1, r)
    near_prior, near_post = steady_state_cov(DT, np.diag([0.05**2, 0.05**2 * 1e-18]), r)
    np.testing.assert_allclose(prior, near_prior, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(post, near_post, rtol=0.0, atol=1e-12)
    assert prior[1, 1] == 0.0 and prior[0, 1] == 0.0
    # Rotated rank-one Q: same scalar answer along its range.
    c, s = math.cos(0.7), math.sin(0.7)
    rot = np.array([[c, -s], [s, c]])
    prior_rot, _ = steady_state_cov(DT, rot @ q1 @ rot.T, rot @ r @ rot.T)
    np.testing.assert_allclose(prior_rot, rot @ prior @ rot.T, rtol=0.0, atol=1e-14)


# --------------------------------------------------------------------------------- chi-square consistency

def test_nees_chi_square_consistency() -> None:
    """Mean NEES over independent tracks at fixed steps lies in the 99.9 % chi-square interval."""
    rng = np.random.default_rng(12345)
    tracks, steps = 2000, 30
    check = {0, 9, steps - 1}
    sums = {k: 0.0 for k in check}
    sums_raw = 0.0
    sum_overconfident = 0.0
    lq = np.linalg.cholesky(Q_ACT)
    lr = np.linalg.cholesky(R_CORR)
    for _ in range(tracks):
        est = KalmanEstimator(DT, Q_ACT)
        raw = RawEstimator()
        x = rng.uniform(-1.0, 1.0, 2)
        u: F | None = None
        for k in range(steps):
            if u is not None:
                x = x + DT * (u + lq @ rng.standard_normal(2))
            y = x + lr @ rng.standard_normal(2)
            e = est.update(y, R_CORR, u)
            if k in check:
                sums[k] += nees(e.x_hat - x, e.cov)
            if k == steps - 1:
                er = raw.update(y, R_CORR, u)
                sums_raw += nees(er.x_hat - x, er.cov)
                sum_overconfident += nees(e.x_hat - x, 0.5 * e.cov)
            u = rng.uniform(-0.5, 0.5, 2)
    dof = 2 * tracks
    lo, hi = chi2.ppf(0.0005, dof), chi2.ppf(0.9995, dof)
    for k in sorted(check):
        assert lo <= sums[k] <= hi, (k, sums[k] / tracks)
    assert lo <= sums_raw <= hi, sums_raw / tracks
    # The check has power: a covariance reported half as large fails it.
    assert not lo <= sum_overconfident <= hi


# ------------------------------------------------------------------------------------------- closed forms

def test_zero_actuation_noise_is_running_mean() -> None:
    rng = np.random.default_rng(99)
    n = 40
    _, u, y = _track(rng, n, np.zeros((2, 2)), [R_CORR] * n)
    est = KalmanEstimator(DT, np.zeros((2, 2)))
    history = _run(est, u, y, [R_CORR] * n)
    for k in range(n):
        # Bring every measurement j <= k forward to step k with the known commands, then average.
        shifted = [y[j] + DT * u[j:k].sum(axis=0) for j in range(k + 1)]
        np.testing.assert_allclose(history[k].x_hat, np.mean(shifted, axis=0), rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(history[k].cov, R_CORR / (k + 1), rtol=1e-12, atol=0.0)
    assert est.steps == n


def test_none_command_after_start_is_zero_command() -> None:
    rng = np.random.default_rng(3)
    a, b = KalmanEstimator(DT, Q_ACT), KalmanEstimator(DT, Q_ACT)
    ys = rng.standard_normal((5, 2))
    for k, y in enumerate(ys):
        ea = a.update(y, R_DIAG, None)
        eb = b.update(y, R_DIAG, None if k == 0 else np.zeros(2))
        assert np.array_equal(ea.x_hat, eb.x_hat) and np.array_equal(ea.cov, eb.cov)
    # The first step ignores a command: it initialises from the measurement alone.
    c = KalmanEstimator(DT, Q_ACT).update(ys[0], R_DIAG, np.array([5.0, 5.0]))
    assert np.array_equal(c.x_hat, ys[0]) and np.array_equal(c.cov, R_DIAG)


def test_raw_estimator_passes_through() -> None:
    rng = np.random.default_rng(5)
    raw = RawEstimator()
    for k in range(5):
        y = rng.standard_normal(2)
        r = _spd(rng, 0.003)
        e = raw.update(y, r, None if k == 0 else rng.standard_normal(2))
        assert np.array_equal(e.x_hat, y) and np.array_equal(e.cov, r)
        y[0] += 1.0  # the estimate holds copies
        assert not np.array_equal(e.x_hat, y)
        assert not e.x_hat.flags.writeable and not e.cov.flags.writeable
    # Zero sensor noise (a deterministic baseline) is allowed for raw.
    assert not np.any(raw.update(np.zeros(2), np.zeros((2, 2)), None).cov)


def _current(k: KalmanEstimator) -> Estimate | None:
    return k.estimate


def test_make_estimator_and_reset() -> None:
    assert isinstance(make_estimator("raw", DT, np.zeros((2, 2))), RawEstimator)
    k = make_estimator("kalman", DT, Q_ACT)
    assert isinstance(k, KalmanEstimator)
    assert _current(k) is None
    k.update(np.ones(2), R_DIAG, None)
    last = k.update(np.zeros(2), R_DIAG, np.ones(2))
    current = _current(k)
    assert current is not None and np.array_equal(current.cov, last.cov) and k.steps == 2
    k.reset()
    assert _current(k) is None and k.steps == 0
    assert np.array_equal(k.update(np.zeros(2), R_DIAG, None).cov, R_DIAG)
    with pytest.raises(ValueError, match="kind"):
        make_estimator(cast(Any, "ekf"), DT, Q_ACT)


def test_nees_closed_form() -> None:
    assert nees(np.array([0.1, -0.2]), np.diag([0.01, 0.04])) == pytest.approx(1.0 + 1.0, rel=1e-14)
    e = np.array([0.3, 0.1])
    assert nees(e, R_CORR) == pytest.approx(float(e @ np.linalg.inv(R_CORR) @ e), rel=1e-12)


# -------------------------------------------------------------------------------------------- validation

BAD_COVS = [
    pytest.param(np.array([[0.003, 0.001], [0.0, 0.004]]), "symmetric", id="asymmetric"),
    pytest.param(np.array([[0.003, 0.005], [0.005, 0.004]]), "positive", id="indefinite"),
    pytest.param(np.diag([-0.001, 0.004]), "positive", id="negative"),
    pytest.param(np.array([[np.nan, 0.0], [0.0, 0.004]]), "finite", id="nan"),
    pytest.param(np.array([[np.inf, 0.0], [0.0, 0.004]]), "finite", id="inf"),
    pytest.param(np.eye(3), "shape", id="shape"),
]


@pytest.mark.parametrize(("cov", "msg"), BAD_COVS)
def test_invalid_covariances_raise(cov: F, msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        RawEstimator().update(np.zeros(2), cov, None)
    with pytest.raises(ValueError, match=msg):
        KalmanEstimator(DT, Q_ACT).update(np.zeros(2), cov, None)
    with pytest.raises(ValueError, match=f"actuation_cov.*{msg}"):
        KalmanEstimator(DT, cov)
    with pytest.raises(ValueError, match=msg):
        make_estimator("raw", DT, cov)
    with pytest.raises(ValueError, match=msg):
        steady_state_cov(DT, Q_ACT, cov)
    with pytest.raises(ValueError, match=msg):
        nees(np.zeros(2), cov)


def test_other_invalid_inputs_raise() -> None:
    singular = np.array([[0.003, 0.003], [0.003, 0.003]])
    with pytest.raises(ValueError, match=r"sensor_cov.*positive definite"):
        KalmanEstimator(DT, Q_ACT).update(np.zeros(2), singular, None)
    with pytest.raises(ValueError, match="positive definite"):
        nees(np.ones(2), singular)
    with pytest.raises(ValueError, match="positive definite"):
        steady_state_cov(DT, Q_ACT, np.zeros((2, 2)))
    for dt in (0.0, -0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt_s"):
            KalmanEstimator(dt, Q_ACT)
        with pytest.raises(ValueError, match="dt_s"):
            steady_state_cov(dt, Q_ACT, R_DIAG)
    k = KalmanEstimator(DT, Q_ACT)
    with pytest.raises(ValueError, match="measured"):
        k.update(np.array([np.nan, 0.0]), R_DIAG, None)
    with pytest.raises(ValueError, match="measured"):
        k.update(np.zeros(3), R_DIAG, None)
    k.update(np.zeros(2), R_DIAG, None)
    with pytest.raises(ValueError, match="applied_u"):
        k.update(np.zeros(2), R_DIAG, np.array([np.inf, 0.0]))
    with pytest.raises(ValueError, match="error"):
        nees(np.zeros(3), R_DIAG)
    # A rejected update leaves the filter untouched.
    assert k.steps == 1 and k.estimate is not None and np.array_equal(k.estimate.cov, R_DIAG)


# ------------------------------------------------------------------------------------------------ property

_entry = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(_entry, _entry, _entry, _entry), min_size=3, max_size=3),
       st.floats(min_value=1e-4, max_value=1.0), st.floats(min_value=1e-6, max_value=1e2),
       st.integers(min_value=0, max_value=2**32 - 1))
def test_filter_stays_symmetric_positive_definite(mats: list[tuple[float, float, float, float]],
                                                  dt: float, ratio: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a_q, a_r, a_y = (np.array(m).reshape(2, 2) for m in mats)
    q_act = ratio * (a_q @ a_q.T)  # possibly singular
    r_base = a_r @ a_r.T + 1e-3 * np.eye(2)
    est = KalmanEstimator(dt, q_act)
    e = est.update(a_y[0], r_base, None)
    for _ in range(30):
        r = r_base * rng.uniform(0.5, 2.0)
        e = est.update(rng.standard_normal(2), r, rng.standard_normal(2))
        assert np.array_equal(e.cov, e.cov.T)
        assert np.all(np.linalg.eigvalsh(e.cov) > 0.0)
        # The posterior never exceeds the measurement or the propagated prior in the Loewner order.
        assert np.min(np.linalg.eigvalsh(r - e.cov)) >= -1e-12 * np.max(np.abs(r))
