"""Per-step metrics (docs/algorithms.md, "Metrics"), computed by the sim from TRUE positions (the oracle).

* safety margin = min(robot margin, obstacle margin), with
  robot margin = min_{i<j} ||x_i - x_j|| - R_s and obstacle margin = min_{i,o} ||x_i - x_o|| - R_o
  (R_s, R_o = the paper's 0.06 and 0.23, taken from ``[control]`` r_safe_m and r_obs_m);
* lambda2 = second-smallest eigenvalue of L = D - A, A_ij = 1 iff 0 < ||x_i - x_j|| <= R_c (and, with line of
  sight on, no obstacle disc blocks the true segment: the radio's own rule, sim_server/radio.py), over the live
  robots, and the same for each subgroup's induced subgraph L[V_m];
* control perturbation = (1/N) sum_i ||u_i - u_nom_i||^2 and task distance = (1/N) sum_i ||x_i - c_i||,
  both averaged over the live robots;
* collisions: robot pairs closer than the robot diameter plus robots whose centre is inside an obstacle.

A frozen (dead) robot stays in every distance (it is a body others can hit) but leaves lambda2 and the
averages. A margin with nothing to measure (one robot, no obstacles) is +inf; a lambda2 with fewer than
two robots is nan. lambda2 uses a dense symmetric eigensolver up to ``dense_max`` vertices and ARPACK
shift-invert above, and is exactly 0.0 for a disconnected graph (found by a components pass first).

Kept out: anything an agent reports about itself (iterations, timings), which the runner adds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix, diags
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import eigsh
from scipy.spatial import cKDTree

from sim_server.radio import links, pairs_within
from sim_server.scenario import Scenario, ScenarioError, group_of

DENSE_MAX = 200


def _control_float(scenario: Scenario, key: str, default: float) -> float:
    v = scenario.control.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise ScenarioError(f"control.{key}", f"must be a positive number, got {v!r}", scenario.name)
    return float(v)


@dataclass(frozen=True, eq=False)
class MetricSpec:
    """Thresholds and world facts the metrics need; ``from_scenario`` builds it from a scenario.

    group: subgroup index of every robot, length N; obstacles: centres, each (x, y).
    """

    robot_threshold_m: float
    obstacle_threshold_m: float
    range_m: float
    robot_diameter_m: float
    obstacle_radius_m: float
    obstacles: tuple[tuple[float, float], ...]
    group: tuple[int, ...]
    dense_max: int = DENSE_MAX
    los: bool = False
    """lambda2 over links with a clear line of sight only (scenario ``radio.los``)."""
    _obstacles: NDArray[np.float64] = field(init=False, repr=False)
    _group: NDArray[np.int64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("robot_threshold_m", "obstacle_threshold_m", "range_m", "robot_diameter_m",
                     "obstacle_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"MetricSpec.{name}: must be > 0 and finite, got {v!r}")
        if self.dense_max < 2:
            raise ValueError(f"MetricSpec.dense_max: must be >= 2, got {self.dense_max}")
        object.__setattr__(self, "_obstacles", np.array(self.obstacles, dtype=np.float64).reshape(-1, 2))
        object.__setattr__(self, "_group", np.array(self.group, dtype=np.int64))

    @staticmethod
    def from_scenario(scenario: Scenario) -> MetricSpec:
        """R_s = control.r_safe_m (default 0.06), R_o = control.r_obs_m (default 0.23), rest: the world."""
        return MetricSpec(robot_threshold_m=_control_float(scenario, "r_safe_m", 0.06),
                          obstacle_threshold_m=_control_float(scenario, "r_obs_m", 0.23),
                          range_m=scenario.radio.range_m, robot_diameter_m=scenario.world.robot_diameter_m,
                          obstacle_radius_m=scenario.world.obstacle_radius_m,
                          obstacles=scenario.world.obstacles, group=tuple(int(g) for g in group_of(scenario)),
                          los=scenario.radio.los)


@dataclass(frozen=True)
class StepMetrics:
    """The metrics of one step. Distances in m, lambda2 dimensionless, perturbation in (m/s)^2.

    collision_pairs: robot pairs (i, j), i < j, closer than the robot diameter; obstacle_hits: (robot,
    obstacle index) with the robot's centre inside the obstacle; collisions = the number of both.
    lambda2_groups: lambda2 of every subgroup in group order (nan for fewer than two live members).
    """

    step: int
    safety_margin: float
    robot_margin: float
    obstacle_margin: float
    min_robot_distance: float
    min_obstacle_distance: float
    lambda2: float
    lambda2_min_subgroup: float
    lambda2_groups: tuple[float, ...]
    perturbation: float
    task_distance: float
    collisions: int
    collision_pairs: tuple[tuple[int, int], ...]
    obstacle_hits: tuple[tuple[int, int], ...]


def adjacency(positions: NDArray[np.float64], range_m: float, obstacles: NDArray[np.float64] | None = None,
              obstacle_radius_m: float = 0.0) -> csr_matrix:
    """Unweighted adjacency A_ij = 1 iff 0 < ||x_i - x_j|| <= range_m (and, given ``obstacles``, the segment is
    not blocked: :func:`sim_server.radio.links`), sparse (N, N), symmetric."""
    n = positions.shape[0]
    pairs = np.array(links(positions, range_m, obstacles=obstacles, obstacle_radius_m=obstacle_radius_m),
                     dtype=np.int64).reshape(-1, 2)
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]])
    return csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))


def lambda2_of(adj: csr_matrix, dense_max: int = DENSE_MAX) -> float:
    """Second-smallest eigenvalue of L = D - A for a symmetric 0/1 adjacency (n, n); nan if n < 2.

    0.0 exactly when the graph is disconnected. Dense ``eigvalsh`` for n <= dense_max, else ARPACK in
    shift-invert mode about sigma = -1e-3 (L - sigma I is positive definite), with a fixed start vector.
    """
    n = adj.shape[0]
    if n < 2:
        return math.nan
    count, _ = connected_components(adj, directed=False)
    if count > 1:
        return 0.0
    deg = np.asarray(adj.sum(axis=1)).ravel()
    if n <= dense_max:
        lap = np.diag(deg) - adj.toarray()
        return float(np.linalg.eigvalsh(lap)[1])
    lap_sparse = (diags(deg) - adj).tocsc()
    v0 = np.random.default_rng(12345).standard_normal(n)
    vals = eigsh(lap_sparse, k=2, sigma=-1e-3, which="LM", v0=v0, tol=0.0, return_eigenvectors=False)
    return float(np.max(vals))


def _min_pair_distance(x: NDArray[np.float64]) -> float:
    if x.shape[0] < 2:
        return math.inf
    _, idx = cKDTree(x).query(x, k=2)
    d = np.hypot(*(x - x[idx[:, 1]]).T)
    return float(np.min(d))


def evaluate(spec: MetricSpec, step: int, positions: NDArray[np.float64], targets: NDArray[np.float64],
             u: NDArray[np.float64], u_nominal: NDArray[np.float64],
             live: NDArray[np.bool_] | None = None) -> StepMetrics:
    """All metrics of one step from true positions (N, 2), targets c_i (N, 2), applied u and nominal
    u_nom (N, 2), and an optional live mask (N,) (docs/algorithms.md, "Metrics"; see the module docstring)."""
    x = np.asarray(positions, dtype=np.float64)
    n = x.shape[0]
    for name, a in (("targets", targets), ("u", u), ("u_nominal", u_nominal)):
        if np.shape(a) != (n, 2):
            raise ValueError(f"{name} must have shape ({n}, 2), got {np.shape(a)}")
    if len(spec.group) != n:
        raise ValueError(f"MetricSpec is for {len(spec.group)} robots, positions have {n}")
    alive = np.ones(n, dtype=bool) if live is None else np.asarray(live, dtype=bool)
    if alive.shape != (n,):
        raise ValueError(f"live must have shape ({n},), got {alive.shape}")

    min_rr = _min_pair_distance(x)
    close, dist = pairs_within(x, spec.robot_diameter_m)
    hit = dist < spec.robot_diameter_m
    collision_pairs = tuple((int(i), int(j)) for i, j in close[hit])
    obs = spec._obstacles
    if len(obs) and n:
        d_obs = np.hypot(x[:, None, 0] - obs[None, :, 0], x[:, None, 1] - obs[None, :, 1])
        min_ro = float(np.min(d_obs))
        obstacle_hits = tuple((int(i), int(o)) for i, o in np.argwhere(d_obs < spec.obstacle_radius_m))
    else:
        min_ro, obstacle_hits = math.inf, ()
    robot_margin = min_rr - spec.robot_threshold_m
    obstacle_margin = min_ro - spec.obstacle_threshold_m

    adj = adjacency(x, spec.range_m, spec._obstacles if spec.los else None, spec.obstacle_radius_m)
    live_idx = np.flatnonzero(alive)
    lam = lambda2_of(adj[live_idx][:, live_idx], spec.dense_max)
    groups = []
    for m in range(int(spec._group.max()) + 1 if n else 0):
        members = np.flatnonzero(alive & (spec._group == m))
        groups.append(lambda2_of(adj[members][:, members], spec.dense_max))
    finite = [g for g in groups if not math.isnan(g)]
    n_live = len(live_idx)
    if n_live:
        du = np.asarray(u, dtype=np.float64)[alive] - np.asarray(u_nominal, dtype=np.float64)[alive]
        perturbation = float(np.sum(du * du) / n_live)
        dx = x[alive] - np.asarray(targets, dtype=np.float64)[alive]
        task_distance = float(np.sum(np.hypot(dx[:, 0], dx[:, 1])) / n_live)
    else:
        perturbation = task_distance = math.nan
    return StepMetrics(step=step, safety_margin=min(robot_margin, obstacle_margin), robot_margin=robot_margin,
                       obstacle_margin=obstacle_margin, min_robot_distance=min_rr,
                       min_obstacle_distance=min_ro - spec.obstacle_radius_m, lambda2=lam,
                       lambda2_min_subgroup=min(finite) if finite else math.nan, lambda2_groups=tuple(groups),
                       perturbation=perturbation, task_distance=task_distance,
                       collisions=len(collision_pairs) + len(obstacle_hits), collision_pairs=collision_pairs,
                       obstacle_hits=obstacle_hits)
