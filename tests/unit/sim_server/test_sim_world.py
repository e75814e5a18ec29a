"""World dynamics and determinism, and the statistics and independence of the noise streams."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim_server.noise import NoiseStreams, psd_factor
from sim_server.scenario import NoiseSpec, Scenario, initial_positions, load_scenario, targets
from sim_server.world import World

STEPS = 20


def with_actuation(s: Scenario, var: float) -> Scenario:
    return dataclasses.replace(s, noise=dataclasses.replace(s.noise, actuation_cov=((var, 0.0), (0.0, var))))


def rollout(s: Scenario, seed: int, cmd_seed: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    world, rng = World(s, seed), np.random.default_rng(cmd_seed)
    measured, truth = [], []
    for _ in range(STEPS):
        obs = world.observe()
        measured.append(obs.measured.copy())
        truth.append(world.positions)
        world.advance(rng.uniform(-0.5, 0.5, (world.n_robots, 2)))
    return measured, truth


@pytest.mark.parametrize("seed", [0, 7])
def test_same_seed_gives_bit_identical_runs(seed: int) -> None:
    s = with_actuation(load_scenario("small8"), 0.01)
    a, b = rollout(s, seed, 3), rollout(s, seed, 3)
    for ma, mb in zip(a[0] + a[1], b[0] + b[1], strict=True):
        assert np.array_equal(ma, mb)


def test_different_seeds_differ() -> None:
    s = load_scenario("small8")
    a, b = rollout(s, 0, 3), rollout(s, 1, 3)
    assert not np.array_equal(a[0][0], b[0][0])


def test_actuation_noise_does_not_change_the_sensor_draws() -> None:
    s = load_scenario("small8")
    quiet, noisy = rollout(s, 5, 3), rollout(with_actuation(s, 0.02), 5, 3)
    assert not np.array_equal(quiet[1][-1], noisy[1][-1])
    for (mq, tq), (mn, tn) in zip(zip(*quiet, strict=True), zip(*noisy, strict=True), strict=True):
        assert np.allclose(mq - tq, mn - tn, rtol=0.0, atol=1e-14)


def test_noiseless_dynamics_is_the_single_integrator() -> None:
    s = load_scenario("small8")
    world, rng = World(s, 0), np.random.default_rng(11)
    x = initial_positions(s)
    for k in range(5):
        u = rng.normal(size=(8, 2))
        world.advance(u)
        x = x + s.world.dt_s * u
        assert world.step == k + 1
        assert np.allclose(world.positions, x, rtol=0, atol=1e-15)


def test_observation_content_and_caching() -> None:
    s = load_scenario("paper48")
    world = World(s, 2)
    obs = world.observe()
    assert world.observe() is obs
    assert obs.measured.shape == (48, 2) and not obs.measured.flags.writeable
    assert np.array_equal(obs.cov, np.broadcast_to(np.diag([0.003, 0.004]), (48, 2, 2)))
    assert np.array_equal(obs.targets, targets(s, 0))
    world.advance(np.zeros((48, 2)))
    obs1 = world.observe()
    assert obs1.step == 1 and not np.array_equal(obs1.measured, obs.measured)
    assert np.array_equal(obs1.targets, targets(s, 1))


def test_frozen_robot_stays_and_bad_commands_are_rejected() -> None:
    s = load_scenario("small8")
    world = World(s, 0)
    world.freeze(3)
    before = world.positions
    u = np.ones((8, 2))
    world.advance(u)
    after = world.positions
    assert np.array_equal(after[3], before[3])
    assert np.all(after[np.arange(8) != 3] != before[np.arange(8) != 3])
    assert world.frozen == {3} and world.live.tolist() == [i != 3 for i in range(8)]
    u[5, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        world.advance(u)
    with pytest.raises(ValueError, match="shape"):
        world.advance(np.zeros((7, 2)))
    with pytest.raises(ValueError):
        world.freeze(8)


def test_radio_links_follow_truth() -> None:
    world = World(load_scenario("small8"), 0)
    links = world.radio_links()
    assert links == world.radio_links()
    x = world.positions
    brute = [(i, j) for i in range(8) for j in range(i + 1, 8) if 0 < np.hypot(*(x[i] - x[j])) <= 0.6]
    assert links == brute


@pytest.mark.parametrize(("seed", "cov", "scale"), [
    (0, ((0.003, 0.0), (0.0, 0.004)), 1.0),
    (1, ((0.003, 0.001), (0.001, 0.004)), 2.5),
    (2, ((0.003, 0.0), (0.0, 0.004)), 0.003),
])
def test_sensor_noise_has_the_configured_covariance(seed: int, cov: tuple[tuple[float, float], ...],
                                                    scale: float) -> None:
    n = 100_000
    spec = NoiseSpec(sensor_cov=cov, cov_scale=scale)  # type: ignore[arg-type]
    eps = NoiseStreams(seed, spec).sample_sensor(n)
    want = scale * np.array(cov)
    sample = np.cov(eps.T)
    se = np.sqrt((np.outer(np.diag(want), np.diag(want)) + want**2) / n)
    assert np.all(np.abs(sample - want) <= 5 * se), (sample, want)
    assert np.all(np.abs(eps.mean(axis=0)) <= 5 * np.sqrt(np.diag(want) / n))


def test_psd_factor_handles_singular_and_zero_matrices() -> None:
    for cov in (np.zeros((2, 2)), np.array([[1.0, 1.0], [1.0, 1.0]]), np.diag([0.0, 2.0])):
        f = psd_factor(cov)
        assert np.allclose(f @ f.T, cov, atol=1e-14)
    with pytest.raises(ValueError):
        psd_factor(np.array([[1.0, 0.0], [0.0, -1.0]]))
    zero = NoiseStreams(0, NoiseSpec(sensor_cov=((0.0, 0.0), (0.0, 0.0))))
    assert np.array_equal(zero.sample_sensor(10), np.zeros((10, 2)))


def test_sensor_stream_is_bit_identical_whatever_the_actuation_stream_does() -> None:
    quiet = NoiseStreams(4, NoiseSpec(sensor_cov=((0.003, 0.0), (0.0, 0.004))))
    noisy = NoiseStreams(4, NoiseSpec(sensor_cov=((0.003, 0.0), (0.0, 0.004)),
                                      actuation_cov=((0.01, 0.0), (0.0, 0.01))))
    for n in (8, 8, 3):
        noisy.sample_actuation(n)
        noisy.radio.random(5)
        assert np.array_equal(quiet.sample_sensor(n), noisy.sample_sensor(n))
