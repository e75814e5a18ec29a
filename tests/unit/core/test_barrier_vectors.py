"""Row builders (docs/algorithms.md, "Safety rows" to "The control bound and the slack fallback", "Edge weights")
against the numeric vectors of docs/algorithms.md, "Test vectors", and the independent per-pair references of
:mod:`._reference`. Section numbers below: docs/algorithms.md, "Section numbers in the code"."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_agents.core import barrier, problem
from swarm_agents.core.config import ControlConfig, MethodSpec

from . import _reference as ref

COV = ref.COV
TOL = 1e-6


def one(v: list[float] | tuple[float, ...]) -> np.ndarray:
    return np.array([v], dtype=float)


def covs(m: int) -> np.ndarray:
    return np.tile(COV, (m, 1, 1))


def random_pairs(seed: int, m: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """m pairs at distance 0.05..0.7, random angles, random diagonal-dominant covariances."""
    rng = np.random.default_rng(seed)
    xj = rng.uniform(-2.0, 2.0, (m, 2))
    d = rng.uniform(0.05, 0.7, m)
    th = rng.uniform(0.0, 2.0 * math.pi, m)
    xi = xj + np.column_stack([d * np.cos(th), d * np.sin(th)])

    def rand_cov() -> np.ndarray:
        L = rng.normal(0.0, 0.05, (m, 2, 2))
        return np.einsum("mik,mjk->mij", L, L) + 1e-4 * np.eye(2)

    return xi, xj, rand_cov(), rand_cov()


# ---------------------------------------------------------------- numeric test vectors (section 3)


def test_slin_matches_section32_vector() -> None:
    ai, aj, b = barrier.slin(one([0.2, 0.0]), one([0.0, 0.0]), covs(1), covs(1), 0.06, 2.0, 0.9)
    np.testing.assert_allclose(ai[0], [1.0, 0.0], atol=TOL)
    np.testing.assert_allclose(aj[0], [-1.0, 0.0], atol=TOL)
    assert b[0] == pytest.approx(0.0814629, abs=TOL)
    # s_n = sqrt(0.006) = 0.0774597 enters as b = gamma (d - R_s - z s_n)
    assert (0.2 - 0.06 - b[0] / 2.0) / 1.2815515655 == pytest.approx(0.0774597, abs=TOL)


def test_olin_matches_section33_vector() -> None:
    a, b = barrier.olin(one([0.5, 0.5]), covs(1), one([0.0, 0.0]), 0.23, 2.0, 0.9)
    np.testing.assert_allclose(a[0], [math.sqrt(0.5), math.sqrt(0.5)], atol=TOL)
    assert b[0] == pytest.approx(0.8025783, abs=TOL)
    s = (math.sqrt(0.5) - 0.23 - b[0] / 2.0) / 1.2815515655
    assert s == pytest.approx(0.0591608, abs=TOL)


CBOX_08 = [  # (a_i; b) of section 3.4, R_c = 0.8, vertex order (hi,+), (hi,-), (lo,+), (lo,-)
    ((-0.816072, -1.034790), 0.411618),
    ((-1.221898, -0.493688), 0.411618),
    ((-0.259239, -0.617165), 1.055952),
    ((-0.665065, -0.076063), 1.055952),
]


def _match_rows(ai: np.ndarray, aj: np.ndarray, b: np.ndarray, expected: list) -> None:
    """Every expected (a_i; b) row appears exactly once among the computed rows, with a_j = -a_i."""
    used: set[int] = set()
    for (ea, eb) in expected:
        hits = [k for k in range(4) if k not in used
                and np.max(np.abs(ai[k] - ea)) <= TOL and abs(b[k] - eb) <= TOL]
        assert len(hits) == 1, (ea, eb, ai, b)
        used.add(hits[0])
    np.testing.assert_allclose(aj, -ai, atol=0.0)


def test_cbox_matches_section34_vector_rc08() -> None:
    ai, aj, b = barrier.cbox(one([0.4, 0.3]), one([0.0, 0.0]), covs(1), covs(1), 0.8, 2.0, 0.9)
    assert ai.shape == (1, 4, 2) and b.shape == (1, 4)
    _match_rows(ai[0], aj[0], b[0], CBOX_08)


def test_cbox_matches_section34_vector_rc06() -> None:
    ai, aj, b = barrier.cbox(one([0.4, 0.3]), one([0.0, 0.0]), covs(1), covs(1), 0.6, 2.0, 0.9)
    # Same coefficients; constants shift by gamma (0.6^2 - 0.8^2) = -0.56; the a_hi constants are -0.148382.
    expected = [(a, bb - 0.56) for a, bb in CBOX_08]
    _match_rows(ai[0], aj[0], b[0], expected)
    assert sorted(b[0])[:2] == pytest.approx([-0.148382, -0.148382], abs=TOL)


def test_cbox_box_geometry_matches_section34_intermediates() -> None:
    """a_hi = 0.636866, a_lo = 0.288844, beta = 0.169094, recovered from the vertex rows v = -a_i/2."""
    ai, _, _ = barrier.cbox(one([0.4, 0.3]), one([0.0, 0.0]), covs(1), covs(1), 0.8, 2.0, 0.9)
    v = -ai[0] / 2.0
    n, t = np.array([0.8, 0.6]), np.array([-0.6, 0.8])
    along = sorted(set(np.round(v @ n, 9)))
    across = sorted(set(np.round(np.abs(v @ t), 9)))
    assert along == pytest.approx([0.288844, 0.636866], abs=TOL)
    assert across == pytest.approx([0.169094], abs=TOL)


def test_faithful_safety_matches_section31_vector() -> None:
    ai, aj, c = barrier.faithful_safety(one([0.2, 0.05]), one([0.0, 0.0]), covs(1), covs(1), 0.06, 2.0, 0.9)
    np.testing.assert_allclose(ai[0] / 2.0, [0.1007314, 0.0], atol=TOL)
    np.testing.assert_allclose(aj[0], -ai[0], atol=0.0)
    assert c[0] == pytest.approx(0.0130936, abs=TOL)


def test_faithful_safety_quirk2r_lowers_the_constant_by_gamma_rs2() -> None:
    xi, xj, Si, Sj = random_pairs(seed=7)
    for gamma, r_s in ((2.0, 0.06), (5.0, 0.1)):
        _, _, c = barrier.faithful_safety(xi, xj, Si, Sj, r_s, gamma, 0.9)
        _, _, cq = barrier.faithful_safety(xi, xj, Si, Sj, r_s, gamma, 0.9, quirk2r=True)
        np.testing.assert_allclose(cq - c, -gamma * r_s**2, atol=1e-12)
    _, c = barrier.faithful_obstacle(xi, Si, xj, 0.23, 2.0, 0.9)
    _, cq = barrier.faithful_obstacle(xi, Si, xj, 0.23, 2.0, 0.9, quirk2r=True)
    np.testing.assert_allclose(cq - c, -2.0 * 0.23**2, atol=1e-12)
    # The section 3.1 vector with the quirk: 2 (0.1007314^2 - 2 * 0.06^2)
    _, _, cq1 = barrier.faithful_safety(one([0.2, 0.05]), one([0.0, 0.0]), covs(1), covs(1), 0.06, 2.0, 0.9,
                                        quirk2r=True)
    assert cq1[0] == pytest.approx(2.0 * (0.1007314**2 - 2 * 0.06**2), abs=TOL)


# ---------------------------------------------------------------- PrSBC closest-bound selection (2.2, 3.1)

Q = 1.2815515655446004  # z(0.9)
SX, SY = math.sqrt(0.006), math.sqrt(0.008)


@pytest.mark.parametrize(
    ("dx", "expected_b"),
    [
        ((0.3, 0.25), (0.3 - Q * SX, 0.25 - Q * SY)),  # both bounds positive on both axes: lower bound l
        ((-0.3, -0.25), (-0.3 + Q * SX, -0.25 + Q * SY)),  # both negative: upper bound r
        ((0.05, -0.08), (0.0, 0.0)),  # straddling zero on both axes: 0
        ((0.3, -0.02), (0.3 - Q * SX, 0.0)),  # mixed: positive axis and straddling axis
        ((-0.02, -0.4), (0.0, -0.4 + Q * SY)),
    ],
    ids=["both-positive", "both-negative", "straddling", "pos-and-straddle", "straddle-and-neg"],
)
def test_faithful_bound_selection_cases(dx: tuple[float, float], expected_b: tuple[float, float]) -> None:
    xi = one([1.0 + dx[0], -1.0 + dx[1]])
    xj = one([1.0, -1.0])
    ai, aj, c = barrier.faithful_safety(xi, xj, covs(1), covs(1), 0.06, 3.0, 0.9)
    np.testing.assert_allclose(ai[0], 2.0 * np.array(expected_b), atol=1e-12)
    np.testing.assert_allclose(aj[0], -2.0 * np.array(expected_b), atol=1e-12)
    assert c[0] == pytest.approx(3.0 * (expected_b[0] ** 2 + expected_b[1] ** 2 - 0.06**2), abs=1e-12)
    # F-O uses Sigma_i alone: the same selection with s = sqrt(diag(Sigma_i)).
    a_o, _ = barrier.faithful_obstacle(xi, covs(1), xj, 0.23, 3.0, 0.9)
    np.testing.assert_allclose(a_o[0] / 2.0, ref.closest_bound(xi[0] - xj[0], COV, 0.9), atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2], ids=lambda s: f"seed{s}")
def test_faithful_rows_match_reference_on_random_pairs(seed: int) -> None:
    xi, xj, Si, Sj = random_pairs(seed)
    ai, aj, c = barrier.faithful_safety(xi, xj, Si, Sj, 0.06, 2.0, 0.9)
    ci, cj, cb = barrier.faithful_connectivity(xi, xj, Si, Sj, 0.6, 2.0, 0.9)
    for k in range(xi.shape[0]):
        ri, rj, rb = ref.faithful_safety(xi[k], xj[k], Si[k], Sj[k], 0.06, 2.0, 0.9)
        np.testing.assert_allclose(ai[k], ri, atol=1e-12)
        np.testing.assert_allclose(aj[k], rj, atol=1e-12)
        assert c[k] == pytest.approx(rb, abs=1e-12)
        ri, rj, rb = ref.faithful_connectivity(xi[k], xj[k], Si[k], Sj[k], 0.6, 2.0, 0.9)
        np.testing.assert_allclose(ci[k, 0], ri, atol=1e-12)
        np.testing.assert_allclose(cj[k, 0], rj, atol=1e-12)
        assert cb[k, 0] == pytest.approx(rb, abs=1e-12)


def test_faithful_connectivity_takes_plus_sign_on_a_zero_axis() -> None:
    ci, _, _ = barrier.faithful_connectivity(one([0.3, 0.0]), one([0.0, 0.0]), covs(1), covs(1), 0.6, 2.0, 0.9)
    np.testing.assert_allclose(-ci[0, 0] / 2.0, [0.3 + Q * SX, Q * SY], atol=1e-12)


# ---------------------------------------------------------------- certified rows on random pairs


@pytest.mark.parametrize("seed", [0, 1, 2], ids=lambda s: f"seed{s}")
def test_certified_rows_match_reference_on_random_pairs(seed: int) -> None:
    xi, xj, Si, Sj = random_pairs(seed)
    si, sj, sb = barrier.slin(xi, xj, Si, Sj, 0.06, 2.0, 0.9)
    zi, zj, zb = barrier.slin(xi, xj, Si, Sj, 0.06, 2.0, 0.9, use_z=False)
    oa, ob = barrier.olin(xi, Si, xj, 0.23, 5.0, 0.95)
    ci, cj, cb = barrier.cbox(xi, xj, Si, Sj, 0.8, 1.0, 0.9, split=(0.3, 0.05, 0.65))
    for k in range(xi.shape[0]):
        ri, rj, rb = ref.slin(xi[k], xj[k], Si[k], Sj[k], 0.06, 2.0, 0.9)
        np.testing.assert_allclose([*si[k], *sj[k], sb[k]], [*ri, *rj, rb], atol=1e-12)
        ri, rj, rb = ref.slin(xi[k], xj[k], Si[k], Sj[k], 0.06, 2.0, 0.9, use_z=False)
        np.testing.assert_allclose([*zi[k], *zj[k], zb[k]], [*ri, *rj, rb], atol=1e-12)
        ra, rb = ref.olin(xi[k], Si[k], xj[k], 0.23, 5.0, 0.95)
        np.testing.assert_allclose([*oa[k], ob[k]], [*ra, rb], atol=1e-12)
        for r, (ri, rj, rb) in enumerate(ref.cbox(xi[k], xj[k], Si[k], Sj[k], 0.8, 1.0, 0.9, (0.3, 0.05, 0.65))):
            np.testing.assert_allclose([*ci[k, r], *cj[k, r], cb[k, r]], [*ri, *rj, rb], atol=1e-12)


def test_cdet_matches_section84_formula() -> None:
    xi, xj, _, _ = random_pairs(seed=11)
    ai, aj, b = barrier.cdet(xi, xj, 0.6, 2.0)
    assert ai.shape == (50, 1, 2) and b.shape == (50, 1)
    for k in range(50):
        dx = xi[k] - xj[k]
        np.testing.assert_allclose(ai[k, 0], -2.0 * dx, atol=1e-15)
        np.testing.assert_allclose(aj[k, 0], 2.0 * dx, atol=1e-15)
        assert b[k, 0] == pytest.approx(2.0 * (0.36 - dx @ dx), abs=1e-14)
    _, _, bm = barrier.cdet(xi, xj, 0.6, 2.0, margin=0.01)
    np.testing.assert_allclose(bm, b - 0.01, atol=1e-15)


def test_slin_reuses_fallback_direction_when_positions_coincide() -> None:
    x = one([0.3, -0.2])
    fb = one([0.0, -1.0])
    ai, aj, b = barrier.slin(x, x.copy(), covs(1), covs(1), 0.06, 2.0, 0.9, fallback=fb)
    np.testing.assert_allclose(ai[0], [0.0, -1.0])
    np.testing.assert_allclose(aj[0], [0.0, 1.0])
    # 9a: b = gamma (n^T x_ij - R_s - z s_n) with x_ij = 0 and s_n along (0, -1): sqrt(0.008)
    assert b[0] == pytest.approx(2.0 * (0.0 - 0.06 - Q * SY), abs=1e-12)
    ai, _, _ = barrier.slin(x, x.copy(), covs(1), covs(1), 0.06, 2.0, 0.9)
    assert np.linalg.norm(ai[0]) == pytest.approx(1.0)


# ---------------------------------------------------------------- edge weight (4.2)


def test_edge_weight_matches_section42_vectors() -> None:
    ai, aj, b = barrier.cbox(one([0.4, 0.3]), one([0.0, 0.0]), covs(1), covs(1), 0.8, 2.0, 0.9)
    w = barrier.edge_weight(ai, aj, b, one([0.3, 0.0]), one([-0.2, 0.1]))
    assert w[0] == pytest.approx(0.0804631, abs=TOL)
    w0 = barrier.edge_weight(ai, aj, b, one([0.0, 0.0]), one([0.0, 0.0]))
    assert w0[0] == pytest.approx(-0.2208559, abs=TOL)


@pytest.mark.parametrize("seed", [0, 1], ids=lambda s: f"seed{s}")
def test_edge_weight_matches_reference_on_random_pairs(seed: int) -> None:
    xi, xj, Si, Sj = random_pairs(seed)
    rng = np.random.default_rng(100 + seed)
    ui, uj = rng.uniform(-0.5, 0.5, (50, 2)), rng.uniform(-0.5, 0.5, (50, 2))
    ai, aj, b = barrier.cbox(xi, xj, Si, Sj, 0.6, 2.0, 0.9)
    w = barrier.edge_weight(ai, aj, b, ui, uj)
    for k in range(50):
        rows = ref.cbox(xi[k], xj[k], Si[k], Sj[k], 0.6, 2.0, 0.9)
        assert w[k] == pytest.approx(ref.edge_weight(rows, ui[k], uj[k]), abs=1e-12)


# ---------------------------------------------------------------- normalisation, batch identity


@pytest.mark.parametrize("seed", [0, 1], ids=lambda s: f"seed{s}")
def test_normalize_gives_unit_norm_and_keeps_the_halfspace(seed: int) -> None:
    xi, xj, Si, Sj = random_pairs(seed)
    ai, aj, b = barrier.cbox(xi, xj, Si, Sj, 0.6, 2.0, 0.9)
    ni, nj, nb = barrier.normalize(ai, aj, b)
    assert nj is not None
    np.testing.assert_allclose(np.sqrt((ni**2).sum(-1) + (nj**2).sum(-1)), 1.0, atol=1e-14)
    scale = np.sqrt((ai**2).sum(-1) + (aj**2).sum(-1))
    np.testing.assert_allclose(ni * scale[..., None], ai, atol=1e-14)
    np.testing.assert_allclose(nb * scale, b, atol=1e-14)
    a, c = barrier.olin(xi, Si, xj, 0.23, 2.0, 0.9)
    a = 3.0 * a
    c = 3.0 * c
    na, none, nc = barrier.normalize(a, None, c)
    assert none is None
    np.testing.assert_allclose(np.linalg.norm(na, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(nc, c / 3.0, atol=1e-14)


def _all_builders(xi: np.ndarray, xj: np.ndarray, Si: np.ndarray, Sj: np.ndarray,
                  ui: np.ndarray, uj: np.ndarray) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    out += barrier.slin(xi, xj, Si, Sj, 0.06, 2.0, 0.9)
    out += barrier.slin(xi, xj, Si, Sj, 0.06, 2.0, 0.9, use_z=False)
    out += barrier.olin(xi, Si, xj, 0.23, 2.0, 0.9)
    cb = barrier.cbox(xi, xj, Si, Sj, 0.6, 2.0, 0.9, margin=0.033)
    out += cb
    out += barrier.normalize(*cb)  # type: ignore[arg-type]
    out += barrier.cdet(xi, xj, 0.6, 2.0)
    out += barrier.faithful_safety(xi, xj, Si, Sj, 0.06, 2.0, 0.9, quirk2r=True)
    out += barrier.faithful_obstacle(xi, Si, xj, 0.23, 2.0, 0.9)
    out += barrier.faithful_connectivity(xi, xj, Si, Sj, 0.6, 2.0, 0.9)
    out.append(barrier.edge_weight(*cb, ui, uj))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2], ids=lambda s: f"seed{s}")
def test_single_pair_rows_are_bit_identical_to_their_rows_in_a_batch(seed: int) -> None:
    xi, xj, Si, Sj = random_pairs(seed, m=50)
    rng = np.random.default_rng(1000 + seed)
    ui, uj = rng.uniform(-0.5, 0.5, (50, 2)), rng.uniform(-0.5, 0.5, (50, 2))
    batch = _all_builders(xi, xj, Si, Sj, ui, uj)
    for k in range(50):
        s = slice(k, k + 1)
        single = _all_builders(xi[s].copy(), xj[s].copy(), Si[s].copy(), Sj[s].copy(), ui[s].copy(), uj[s].copy())
        for arr_b, arr_s in zip(batch, single, strict=True):
            assert arr_s.shape == arr_b[s].shape
            assert np.array_equal(arr_s, arr_b[s]), k  # exact ==, not approx


# ---------------------------------------------------------------- control bound (3.7)


def test_octagon_rows_are_the_spec_normals() -> None:
    A, h = barrier.octagon(0.5)
    A_ref, h_ref = ref.octagon(0.5)
    np.testing.assert_allclose(A, A_ref, atol=1e-15)
    np.testing.assert_allclose(h, h_ref, atol=1e-15)


@pytest.mark.parametrize(("alpha", "seed"), [(0.5, 0), (1.3, 1)], ids=["alpha0.5-seed0", "alpha1.3-seed1"])
def test_octagon_is_inscribed_in_the_disc_and_touches_alpha_cos_pi_over_8(alpha: float, seed: int) -> None:
    A, h = barrier.octagon(alpha)
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.2 * alpha, 1.2 * alpha, (200_000, 2))
    inside = np.all(u @ A.T <= h, axis=1)
    assert inside.sum() > 90_000  # area 2 sqrt(2) alpha^2 of (2.4 alpha)^2
    assert np.max(np.linalg.norm(u[inside], axis=1)) <= alpha * (1 + 1e-12)
    # the sampled feasible set reaches (almost) radius alpha: the vertices lie on the circle
    assert np.max(np.linalg.norm(u[inside], axis=1)) >= 0.99 * alpha
    # every point of the disc of radius alpha cos(pi/8) is feasible: the edges touch that circle
    r_in = alpha * math.cos(math.pi / 8)
    disc = u[np.linalg.norm(u, axis=1) <= r_in]
    assert np.all(disc @ A.T <= h + 1e-12)
    for ang in np.linspace(0.0, 2 * math.pi, 8, endpoint=False):
        p = r_in * np.array([math.cos(ang), math.sin(ang)])
        vals = A @ p - h
        assert vals.max() == pytest.approx(0.0, abs=1e-12)  # the edge midpoint at angle 2 pi l / 8 is on a row
        vert = alpha * np.array([math.cos(ang + math.pi / 8), math.sin(ang + math.pi / 8)])
        assert np.sort(A @ vert - h)[-2:] == pytest.approx([0.0, 0.0], abs=1e-12)  # vertex on two rows


def test_saturate_caps_norm_and_keeps_direction() -> None:
    rng = np.random.default_rng(5)
    u = rng.normal(0.0, 1.0, (1000, 2))
    u[0] = 0.0
    s = barrier.saturate(u, 0.4)
    nu = np.linalg.norm(u, axis=1)
    ns = np.linalg.norm(s, axis=1)
    np.testing.assert_allclose(ns, np.minimum(nu, 0.4), atol=1e-14)
    big = nu > 0.4
    np.testing.assert_allclose(s[big] / ns[big, None], u[big] / nu[big, None], atol=1e-14)
    np.testing.assert_array_equal(s[~big], u[~big])


# ---------------------------------------------------------------- splits (3.5, 9 item 5)


@pytest.mark.parametrize("seed", [0, 1, 2, 3], ids=lambda s: f"seed{s}")
def test_half_and_anchored_splits_sum_to_the_pair_row(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = 200
    ai, aj = rng.normal(size=(m, 2)), rng.normal(size=(m, 2))
    b = rng.normal(size=m)
    ui, uj = rng.normal(size=(m, 2)), rng.normal(size=(m, 2))
    pair = (ai * ui).sum(1) + (aj * uj).sum(1) + b
    theta = float(rng.uniform(0.05, 0.95))
    for th in (0.5, theta):
        (hi, hbi), (hj, hbj) = barrier.half_split(ai, aj, b, th)
        np.testing.assert_allclose(hbi, th * b, atol=1e-15)
        np.testing.assert_allclose(hbi + hbj, b, atol=1e-14)
        vi = (hi * ui).sum(1) + hbi
        vj = (hj * uj).sum(1) + hbj
        np.testing.assert_allclose(vi + vj, pair, atol=1e-12)
    (hi, hbi), (hj, hbj) = barrier.half_split(ai, aj, b)
    np.testing.assert_allclose(hbi, 0.5 * b, atol=1e-15)
    zi, zj = rng.normal(size=(m, 2)), rng.normal(size=(m, 2))
    (gi, gbi), (gj, gbj) = barrier.anchored_split(ai, aj, b, zi, zj)
    np.testing.assert_array_equal(gi, ai)
    np.testing.assert_array_equal(gj, aj)
    vi = (gi * ui).sum(1) + gbi
    vj = (gj * uj).sum(1) + gbj
    np.testing.assert_allclose(vi + vj, pair, atol=1e-12)
    # at the anchor each robot holds half of the pair's value s = a_i^T z_i + a_j^T z_j + b
    s = (ai * zi).sum(1) + (aj * zj).sum(1) + b
    np.testing.assert_allclose((gi * zi).sum(1) + gbi, s / 2.0, atol=1e-12)
    np.testing.assert_allclose((gj * zj).sum(1) + gbj, s / 2.0, atol=1e-12)


# ---------------------------------------------------------------- discrete-time C-BOX margin (3.4)


@pytest.mark.parametrize(("dt", "alpha"), [(0.033, 0.5), (0.1, 0.3)], ids=["dt0.033-a0.5", "dt0.1-a0.3"])
def test_discrete_margin_lowers_every_cbox_constant_by_dt_2alpha_squared(dt: float, alpha: float) -> None:
    xi, xj, Si, Sj = random_pairs(seed=3)
    spec = MethodSpec.for_method("central-lct", ControlConfig())
    off = ControlConfig(dt_s=dt, alpha_mps=alpha, conn_split="fixed")  # the reference rows below: the fixed split
    on = ControlConfig(dt_s=dt, alpha_mps=alpha, discrete_margin=True, conn_split="fixed")
    ai0, aj0, b0 = problem.conn_rows(off, spec, xi, xj, Si, Sj)
    ai1, aj1, b1 = problem.conn_rows(on, spec, xi, xj, Si, Sj)
    assert b0.shape == (50, 4)
    np.testing.assert_array_equal(ai0, ai1)
    np.testing.assert_array_equal(aj0, aj1)
    np.testing.assert_allclose(b0 - b1, dt * (2.0 * alpha) ** 2, atol=1e-14)
    # and the rows without the margin are the section 3.4 reference rows
    for k in range(50):
        for r, (_, _, rb) in enumerate(ref.cbox(xi[k], xj[k], Si[k], Sj[k], 0.6, 2.0, 0.9)):
            assert b0[k, r] == pytest.approx(rb, abs=1e-12)
