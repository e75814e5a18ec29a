"""Radio links against a brute-force double loop; the link-loss fraction; neighbour lists."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_server.radio import links, neighbors_of, pairs_within


def brute_links(x: np.ndarray, r: float) -> list[tuple[int, int]]:
    n = len(x)
    return [(i, j) for i in range(n) for j in range(i + 1, n)
            if 0.0 < math.hypot(x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]) <= r]


@pytest.mark.parametrize(("seed", "range_m"), [(0, 0.3), (1, 0.6), (2, 1.5)])
def test_links_equal_a_brute_force_loop(seed: int, range_m: float) -> None:
    x = np.random.default_rng(seed).uniform(-2.0, 2.0, (200, 2))
    x[17] = x[3]  # coincident robots are not a link
    assert links(x, range_m) == brute_links(x, range_m)


def test_pairs_within_reports_distances() -> None:
    x = np.random.default_rng(4).uniform(0.0, 1.0, (60, 2))
    pairs, dist = pairs_within(x, 0.25)
    want = {(i, j): math.dist(x[i], x[j]) for i in range(60) for j in range(i + 1, 60)
            if math.dist(x[i], x[j]) <= 0.25}
    assert [tuple(p) for p in pairs.tolist()] == sorted(want)
    assert np.allclose(dist, [want[k] for k in sorted(want)], rtol=0, atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1])
def test_link_loss_drops_about_the_right_fraction(seed: int) -> None:
    x = np.random.default_rng(seed).uniform(0.0, 3.0, (300, 2))
    full = links(x, 0.6)
    kept = links(x, 0.6, np.random.default_rng(100 + seed), 0.3)
    assert set(kept) <= set(full) and kept == sorted(kept)
    n, p = len(full), 0.3
    assert abs((n - len(kept)) - n * p) <= 4 * math.sqrt(n * p * (1 - p))
    assert kept == links(x, 0.6, np.random.default_rng(100 + seed), 0.3)


def test_loss_needs_a_generator_and_a_valid_probability() -> None:
    x = np.zeros((3, 2))
    with pytest.raises(ValueError):
        links(x, 1.0, None, 0.5)
    with pytest.raises(ValueError):
        links(x, 1.0, np.random.default_rng(0), 1.0)
    with pytest.raises(ValueError):
        links(np.zeros((3, 3)), 1.0)


def test_neighbors_of_matches_the_links() -> None:
    x = np.random.default_rng(9).uniform(0.0, 2.0, (50, 2))
    link_list = links(x, 0.5)
    nb = neighbors_of(link_list, 50)
    for i in range(50):
        assert nb[i] == sorted(j for j in range(50) if j != i and (min(i, j), max(i, j)) in set(link_list))
    with pytest.raises(ValueError):
        neighbors_of([(0, 50)], 50)
