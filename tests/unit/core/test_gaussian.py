"""Quantiles (docs/algorithms.md, "Quantiles": z and the trapezoid inverse CDF), against independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import erfinv

from swarm_agents.core.gaussian import trapezoid_inv, z

# Section 0 reference values.
Z_TABLE = [
    (0.9, 1.2815515655),
    (0.95, 1.6448536270),
    (0.99, 2.3263478740),
    (math.sqrt(0.9), 1.6322187896),
    (0.9525, 1.6695925773),
    (0.995, 2.5758293035),
    (0.97625, 1.9818145535),
]


@pytest.mark.parametrize(("p", "expected"), Z_TABLE, ids=[f"p={p:.5f}" for p, _ in Z_TABLE])
def test_z_matches_section0_reference_values(p: float, expected: float) -> None:
    assert z(p) == pytest.approx(expected, abs=1e-9)


def test_z_matches_sqrt2_erfinv_on_a_grid() -> None:
    ps = np.concatenate([np.linspace(1e-6, 1 - 1e-6, 1001), [0.5, 0.025, 0.975, 1e-5, 1 - 1e-5]])
    for p in ps:
        assert z(float(p)) == pytest.approx(math.sqrt(2.0) * float(erfinv(2.0 * p - 1.0)), abs=1e-9), p


def test_z_is_odd_around_one_half() -> None:
    for p in np.linspace(0.01, 0.49, 49):
        assert z(float(p)) == pytest.approx(-z(float(1.0 - p)), abs=1e-12)
    assert z(0.5) == 0.0


@pytest.mark.parametrize("p", [0.0, 1.0, -0.1, 1.5])
def test_z_rejects_probabilities_outside_the_open_unit_interval(p: float) -> None:
    with pytest.raises(ValueError):
        z(p)


@pytest.mark.parametrize(("p", "expected"), [(0.9, 0.0780323), (0.6, 0.016)], ids=["p=0.9", "p=0.6"])
@pytest.mark.parametrize(("a", "c"), [(0.08, 0.06), (0.06, 0.08)], ids=["a>c", "a<c"])
def test_trapezoid_inverse_matches_section21_vectors(a: float, c: float, p: float, expected: float) -> None:
    assert trapezoid_inv(p, a, c) == pytest.approx(expected, abs=5e-8)


def test_trapezoid_inverse_with_no_noise_is_zero() -> None:
    assert trapezoid_inv(0.9, 0.0, 0.0) == 0.0
    assert trapezoid_inv(0.1, 0.0, 0.0) == 0.0


@pytest.mark.parametrize(
    ("a", "c", "seed"),
    [(0.08, 0.06, 0), (0.05, 0.05, 1), (0.1, 0.02, 2), (0.03, 0.0, 3), (0.0, 0.07, 4)],
    ids=["a0.08-c0.06-seed0", "a0.05-c0.05-seed1", "a0.1-c0.02-seed2", "a0.03-c0-seed3", "a0-c0.07-seed4"],
)
def test_trapezoid_inverse_matches_empirical_quantile_of_1e6_samples(a: float, c: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    e = rng.uniform(-a, a, 1_000_000) - rng.uniform(-c, c, 1_000_000)
    # Probabilities in all three branches (tails below C/(2A), plateau, upper tail).
    ps = [0.005, 0.02, 0.05, 0.1, 0.25, 0.5, 0.6, 0.75, 0.9, 0.95, 0.98, 0.995]
    empirical = np.quantile(e, ps)
    for p, q in zip(ps, empirical, strict=True):
        assert trapezoid_inv(p, a, c) == pytest.approx(float(q), abs=1e-3), p


def test_trapezoid_inverse_is_continuous_monotone_and_symmetric() -> None:
    a, c = 0.08, 0.06
    ps = np.linspace(1e-6, 1 - 1e-6, 20001)
    vals = np.array([trapezoid_inv(float(p), a, c) for p in ps])
    assert np.all(np.diff(vals) > 0)
    knee = min(a, c) / (2.0 * max(a, c))
    for k in (knee, 1.0 - knee):  # no jump where the branches meet
        assert trapezoid_inv(k - 1e-12, a, c) == pytest.approx(trapezoid_inv(k + 1e-12, a, c), abs=1e-9)
    for p in (0.01, 0.2, 0.3, 0.45):
        assert trapezoid_inv(p, a, c) == pytest.approx(-trapezoid_inv(1.0 - p, a, c), abs=1e-12)
    assert trapezoid_inv(1e-12, a, c) == pytest.approx(-(a + c), abs=1e-6)
