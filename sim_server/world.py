"""Ground truth of the simulation: true positions, single-integrator dynamics, measurements and links.

Theory of operation. A ``World`` is at integer step k with true positions x(k). ``observe()`` returns
the measurement of step k, x_hat = x + eps with eps ~ N(0, cov_scale * Sigma) drawn once per step (so
calling it twice returns the same object), together with the covariance every robot is told and the
task targets c_i(k). ``radio_links()`` is the radio model at step k, also drawn once per step.
``advance(u)`` integrates x <- x + dt (u + w), w ~ N(0, actuation_cov), and moves to step k + 1.
A frozen (dead) robot stays where it stopped and ignores its command; it is still a body in the world.
``unfreeze`` brings it back (its agent rejoined): it moves again from where it stopped.

Every random draw comes from ``NoiseStreams(seed)``; a world is bit-for-bit deterministic for a seed and
the sequence of commands, whatever else is switched on.

Kept out: metrics (``metrics``), recording and any transport; the world never sees an agent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_server.noise import NoiseStreams
from sim_server.radio import links
from sim_server.scenario import Scenario, group_of, initial_positions, targets, within_group_index


def _frozen_array(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Observation:
    """What the sim publishes at step k (read-only arrays).

    measured: (N, 2) noisy positions x_hat_i; cov: (N, 2, 2) the covariance Sigma_i each robot is given;
    targets: (N, 2) the task targets c_i(k).
    """

    step: int
    measured: NDArray[np.float64]
    cov: NDArray[np.float64]
    targets: NDArray[np.float64]


class World:
    """True state of one run; see the module docstring for the step semantics."""

    def __init__(self, scenario: Scenario, seed: int) -> None:
        self.scenario = scenario
        self.seed = seed
        self.group = group_of(scenario)
        self.within_group = within_group_index(scenario)
        self._x = initial_positions(scenario)
        self._step = 0
        self._streams = NoiseStreams(seed, scenario.noise)
        self._frozen: set[int] = set()
        self._obs: Observation | None = None
        self._links: list[tuple[int, int]] | None = None
        cov = np.broadcast_to(scenario.noise.sensor_matrix, (self.n_robots, 2, 2))
        self._cov = _frozen_array(cov)

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return int(self._x.shape[0])

    @property
    def step(self) -> int:
        """The current integer step k (0 before the first ``advance``)."""
        return self._step

    @property
    def positions(self) -> NDArray[np.float64]:
        """True positions x(k), shape (N, 2) (a copy)."""
        return self._x.copy()

    @property
    def frozen(self) -> frozenset[int]:
        """Ids of frozen (dead) robots."""
        return frozenset(self._frozen)

    @property
    def live(self) -> NDArray[np.bool_]:
        """Mask of robots that are not frozen, shape (N,)."""
        mask = np.ones(self.n_robots, dtype=bool)
        mask[list(self._frozen)] = False
        return mask

    def targets(self) -> NDArray[np.float64]:
        """Task targets c_i(k) at the current step, shape (N, 2)."""
        return targets(self.scenario, self._step)

    def observe(self) -> Observation:
        """The measurement of step k (drawn on the first call at this step, then returned again)."""
        if self._obs is None:
            eps = self._streams.sample_sensor(self.n_robots)
            self._obs = Observation(step=self._step, measured=_frozen_array(self._x + eps), cov=self._cov,
                                    targets=_frozen_array(self.targets()))
        return self._obs

    def radio_links(self) -> list[tuple[int, int]]:
        """Radio links at step k from true positions (line of sight past the obstacles with ``radio.los``, loss
        drawn once per step), sorted (i, j), i < j."""
        if self._links is None:
            radio, world = self.scenario.radio, self.scenario.world
            self._links = links(self._x, radio.range_m, self._streams.radio, radio.link_loss,
                                world.obstacle_array if radio.los else None, world.obstacle_radius_m)
        return list(self._links)

    def freeze(self, rid: int) -> None:
        """Make robot ``rid`` a static body from now on (a dead robot)."""
        if not 0 <= rid < self.n_robots:
            raise ValueError(f"robot id {rid} is not in 0..{self.n_robots - 1}")
        self._frozen.add(int(rid))

    def unfreeze(self, rid: int) -> None:
        """Let robot ``rid`` move again from where it stopped (its agent rejoined); a live robot is unchanged."""
        if not 0 <= rid < self.n_robots:
            raise ValueError(f"robot id {rid} is not in 0..{self.n_robots - 1}")
        self._frozen.discard(int(rid))

    def advance(self, u: NDArray[np.float64]) -> None:
        """x <- x + dt (u + w) for every live robot, then k <- k + 1. u: (N, 2) commands in m/s."""
        cmd = np.asarray(u, dtype=np.float64)
        if cmd.shape != (self.n_robots, 2):
            raise ValueError(f"commands must have shape ({self.n_robots}, 2), got {cmd.shape}")
        if not np.all(np.isfinite(cmd)):
            bad = sorted({int(i) for i in np.flatnonzero(~np.all(np.isfinite(cmd), axis=1))})
            raise ValueError(f"commands must be finite; robots {bad} are not")
        w = self._streams.sample_actuation(self.n_robots)
        live = self.live
        self._x[live] = self._x[live] + self.scenario.world.dt_s * (cmd[live] + w[live])
        self._step += 1
        self._obs = None
        self._links = None
