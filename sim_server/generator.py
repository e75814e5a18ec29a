"""Scenarios generated for N robots: the ``[generate]`` table (``deploy/scenarios/grid.toml``).

A scenario file with a ``[generate]`` table has no ``[init]``, ``[[groups]]`` or ``world.obstacles``: they are
laid out here for ``generate.robots`` robots, and again for N by ``Scenario.with_overrides(robots=N)``
(``swarm run --scenario grid --robots N``). docs/algorithms.md, "Scenarios for N robots".

* **Spacing, from the rows** (not by trial). With every estimate exact and its covariance the sensor's R
  (t = 0: the raw estimate, or a Kalman filter's first update), a pair at distance d has relative-position std
  s_n <= s = sqrt(lambda_max(2 R)) along any line. Its S-LIN row holds at u = 0 iff d >= R_s + z(sigma_s) s_n,
  so every pair at d >= d_s = R_s + z(sigma_s) s is safe at rest. Its C-BOX rows hold at u = 0 iff each vertex
  has gamma_c (R_c^2 - |v|^2) >= m (m the discrete-time margin or 0), which holds in every direction when
  d <= d_c = sqrt(R_c^2 - m / gamma_c - (z(1 - eps_b / 2) s)^2) - z(1 - eps_hi) s (the far vertices; the near
  ones are shorter once d >= (z(1 - eps_lo) - z(1 - eps_hi)) s / 2). The grid's nearest neighbours are at the
  pitch p and every other pair is farther, so p in [d_s + k s, d_c - k s] (k = ``margin_sigmas``) makes every
  pair safe and every nearest-neighbour edge held at rest even when the measured distance is off by k s. The
  pitch is the middle of that window (the largest margin both ways), or smaller if the arena needs it.
* **Layout.** N robots on a 4:3 grid (cols = ceil(sqrt(4N/3)), rows = ceil(N/cols), row-major, the last row
  partly filled), cut into tiles of about ``robots_per_group`` robots (4 x 3 cells for 12): each tile is a
  subgroup (``init.assign = "tiles"``), connected through its nearest-neighbour edges, as is the whole grid.
* **Tasks.** Tile m's task centre is the grid centre plus ``spread`` times the tile's offset from it, so the
  subgroups move apart; tiles alternate rendezvous and circle like a checkerboard, a circle's radius making
  neighbouring targets one pitch apart (p / (2 sin(pi / N_m))).
* **Obstacles.** One disc at each tile corner of the spread layout that keeps the obstacle rows' clearance
  R_o + (z(sigma_o) + k) sqrt(lambda_max(R)) from every initial robot and every target (so between the subgroups'
  paths, their number growing with the tiles and the arena they spread over).
* **Arena.** Robots, targets and obstacle discs must lie in ``arena_m`` about the centre; if they do not at the
  preferred pitch the pitch shrinks (everything but the obstacle radius scales with it) down to d_s + k s, below
  which the request is a one-line ``ScenarioError``. So is an empty spacing window.

The ``[control]`` values read here take ``ControlConfig``'s defaults (``CONTROL_DEFAULTS``; a test keeps them equal)
because the sim may not import the robot side. CLI ``--sigma`` / ``--control`` change the robots' rows after the
layout is made; the layout follows the file's values.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtri

from sim_server.scenario import (
    GroupSpec,
    InitSpec,
    NoiseSpec,
    Point,
    RadioSpec,
    Scenario,
    ScenarioError,
    WorldSpec,
    tile_of,
)

CONTROL_DEFAULTS: Mapping[str, object] = {
    "sigma_s": 0.9, "sigma_o": 0.9, "sigma_c": 0.9, "gamma_c": 2.0, "r_safe_m": 0.06, "r_obs_m": 0.23,
    "alpha_mps": 0.5, "eps_split": (0.475, 0.05, 0.475), "discrete_margin": False, "rows": "certified"}
"""The ``[control]`` keys the spacing depends on and their defaults (those of ``ControlConfig``)."""


@dataclass(frozen=True)
class GridGenerator:
    """The ``[generate]`` table: how many robots, how they group and spread, and the arena they must fit."""

    robots: int
    """``generate.robots``: N when ``--robots`` is not given. Robots; required; an integer >= 2."""

    robots_per_group: int = 12
    """``generate.robots_per_group``: the target subgroup size; a tile is round(sqrt(4 g / 3)) columns by
    round(g / columns) rows of cells (4 x 3 for 12), and the grid gets as many tiles as fit (sizes then vary a
    little, and the partly filled last row makes its tiles smaller). Robots; default 12; an integer >= 1."""

    margin_sigmas: float = 1.0
    """``generate.margin_sigmas``: k, the margin the pitch keeps from both ends of its window, in units of the
    pair's std s (module docstring). Unitless; default 1; >= 0 and finite."""

    spread: float = 1.5
    """``generate.spread``: the task centres are the tiles' centres scaled by it about the grid centre (1: every
    subgroup stays where it is). Unitless; default 1.5; >= 1 and finite."""

    period_steps_per_robot: float = 100.0
    """``generate.period_steps_per_robot``: P of every circle task (``groups.period_steps_per_robot``). Steps;
    default 100; > 0 and finite."""

    arena_m: Point = (24.0, 18.0)
    """``generate.arena_m``: [width, height] of the arena, centred at ``center``, that robots, targets and
    obstacle discs must fit. m; default [24, 18] (up to about 2000 robots at paper48's noise); > 0 and finite."""

    center: Point = (0.0, 0.0)
    """``generate.center``: the centre of the grid and of the arena [x, y]. m; default [0, 0]; finite."""

    obstacles: bool = True
    """``generate.obstacles``: place obstacle discs at the clear tile corners (module docstring). Default true."""

    def __post_init__(self) -> None:
        def check(ok: bool, key: str, problem: str) -> None:
            if not ok:
                raise ScenarioError(f"generate.{key}", problem)

        check(self.robots >= 2, "robots", f"must be an integer >= 2, got {self.robots!r}")
        check(self.robots_per_group >= 1, "robots_per_group", f"must be an integer >= 1, got "
              f"{self.robots_per_group!r}")
        check(math.isfinite(self.margin_sigmas) and self.margin_sigmas >= 0, "margin_sigmas",
              f"must be >= 0 and finite, got {self.margin_sigmas!r}")
        check(math.isfinite(self.spread) and self.spread >= 1, "spread", f"must be >= 1 and finite, got "
              f"{self.spread!r}")
        check(math.isfinite(self.period_steps_per_robot) and self.period_steps_per_robot > 0,
              "period_steps_per_robot", f"must be > 0 and finite, got {self.period_steps_per_robot!r}")
        check(all(math.isfinite(a) and a > 0 for a in self.arena_m), "arena_m",
              f"must be [width, height], both > 0 and finite, got {list(self.arena_m)}")
        check(all(math.isfinite(c) for c in self.center), "center", "must be finite [x, y]")
        check(isinstance(self.obstacles, bool), "obstacles", f"must be true or false, got {self.obstacles!r}")


@dataclass(frozen=True)
class Spacing:
    """The pitch window of a scenario's noise and rows (module docstring), all in m."""

    pair_std_m: float
    """s = sqrt(lambda_max(Sigma_i + Sigma_j)), the largest std of a pair's relative position along a line."""
    safe_m: float
    """d_s = R_s + z(sigma_s) s: every pair at least this far apart satisfies its S-LIN row at u = 0."""
    hold_m: float
    """d_c: every pair at most this far apart (and at least d_s) satisfies its four C-BOX rows at u = 0."""
    low_m: float
    """The smallest pitch allowed: max(d_s, the near-vertex bound) + k s."""
    high_m: float
    """The largest pitch allowed: d_c - k s."""
    obstacle_clearance_m: float
    """R_o + (z(sigma_o) + k) sqrt(lambda_max(Sigma_i)): a robot this far from an obstacle centre satisfies its
    O-LIN row at u = 0 with the margin."""

    @property
    def preferred_m(self) -> float:
        """The middle of the window."""
        return 0.5 * (self.low_m + self.high_m)


def _control(control: Mapping[str, object], key: str) -> Any:
    return control.get(key, CONTROL_DEFAULTS[key])


def _prob(control: Mapping[str, object], key: str) -> float:
    v = _control(control, key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 < v < 1.0:
        raise ScenarioError(f"control.{key}", f"must lie strictly between 0 and 1, got {v!r}")
    return float(v)


def _positive(control: Mapping[str, object], key: str) -> float:
    v = _control(control, key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0):
        raise ScenarioError(f"control.{key}", f"must be > 0 and finite, got {v!r}")
    return float(v)


def spacing_window(noise: NoiseSpec, radio: RadioSpec, control: Mapping[str, object], dt_s: float,
                   margin_sigmas: float) -> Spacing:
    """The pitch window (module docstring) from the sensor covariance, R_c and the ``[control]`` values."""
    if _control(control, "rows") != "certified":
        raise ScenarioError("control.rows", "a generated scenario derives its spacing from the certified rows; "
                            "set control.rows = \"certified\" (or lay the grid out yourself)")
    split = _control(control, "eps_split")
    if not (isinstance(split, list | tuple) and len(split) == 3
            and all(not isinstance(f, bool) and isinstance(f, int | float) and 0 < f < 1 for f in split)):
        raise ScenarioError("control.eps_split", f"must be three fractions in (0, 1), got {split!r}")
    sensor = noise.sensor_matrix
    k = margin_sigmas
    s = math.sqrt(max(float(np.linalg.eigvalsh(2.0 * sensor)[-1]), 0.0))
    s_one = math.sqrt(max(float(np.linalg.eigvalsh(sensor)[-1]), 0.0))
    eps = 1.0 - _prob(control, "sigma_c")
    z_hi, z_lo, z_b = (float(ndtri(1.0 - f * eps / d)) for f, d in zip(split, (1.0, 1.0, 2.0), strict=True))
    margin = 0.0
    if _control(control, "discrete_margin") is True:
        margin = dt_s * (2.0 * _positive(control, "alpha_mps")) ** 2
    r_c = radio.range_m
    held2 = r_c * r_c - margin / _positive(control, "gamma_c") - (z_b * s) ** 2
    hold = math.sqrt(held2) - z_hi * s if held2 > 0 else -math.inf
    safe = _positive(control, "r_safe_m") + float(ndtri(_prob(control, "sigma_s"))) * s
    low = max(safe, 0.5 * (z_lo - z_hi) * s) + k * s
    clearance = _positive(control, "r_obs_m") + (float(ndtri(_prob(control, "sigma_o"))) + k) * s_one
    spacing = Spacing(pair_std_m=s, safe_m=safe, hold_m=hold, low_m=low, high_m=hold - k * s,
                      obstacle_clearance_m=clearance)
    if not spacing.low_m <= spacing.high_m:
        raise ScenarioError("noise.sensor_cov", f"no grid spacing is feasible: pairs need >= {low:.3f} m for their "
                            f"safety rows but <= {hold - k * s:.3f} m for their connectivity rows (pair std "
                            f"{s:.3f} m, margin {k:g} std); lower the noise (noise.cov_scale), "
                            "generate.margin_sigmas or the confidence levels, or raise radio.range_m")
    return spacing


def grid_shape(n: int, robots_per_group: int) -> tuple[int, int, int, int]:
    """(cols, rows, tile columns, tile rows) for n robots: a 4:3 grid cut into tiles of about
    ``robots_per_group`` cells, each tile at least one full row of cells (module docstring)."""
    cols = math.ceil(math.sqrt(n * 4.0 / 3.0))
    rows = math.ceil(n / cols)
    w = max(1, math.floor(math.sqrt(robots_per_group * 4.0 / 3.0) + 0.5))
    h = max(1, math.floor(robots_per_group / w + 0.5))
    tx = min(cols, max(1, math.floor(cols / w + 0.5)))
    ty = min(max(1, rows // 2), max(1, math.floor(rows / h + 0.5)))
    return cols, rows, tx, ty


def _bounds(cells: int, tiles: int) -> NDArray[np.float64]:
    """Tile boundaries along one axis, in cell units from the grid centre: tile t holds the cells c with
    c * tiles // cells == t, i.e. ceil(t cells / tiles) <= c < ceil((t + 1) cells / tiles)."""
    first = np.array([-((-t * cells) // tiles) for t in range(tiles + 1)], dtype=np.float64)
    return first - 0.5 - (cells - 1) / 2.0


@dataclass(frozen=True)
class _Layout:
    init: InitSpec
    groups: tuple[GroupSpec, ...]
    obstacles: tuple[Point, ...]
    extent: tuple[float, float]
    """Half-extents (x, y) about the centre of robots, targets (circles included) and obstacle centres."""


def _layout(gen: GridGenerator, n: int, pitch: float, clearance: float) -> _Layout:
    cols, rows, tx, ty = grid_shape(n, gen.robots_per_group)
    init = InitSpec(layout="grid", cols=cols, rows=rows, spacing_m=pitch, center=gen.center, assign="tiles",
                    tiles=(tx, ty))
    k = np.arange(n)
    cell = np.column_stack([k % cols - (cols - 1) / 2.0, k // cols - (rows - 1) / 2.0]) * pitch
    sizes = np.bincount(tile_of(init, n), minlength=tx * ty)
    bx, by = _bounds(cols, tx) * pitch, _bounds(rows, ty) * pitch
    groups: list[GroupSpec] = []
    reach = np.abs(cell).max(axis=0)
    for m in range(tx * ty):
        c, r = m % tx, m // tx
        centre = gen.spread * np.array([(bx[c] + bx[c + 1]) / 2.0, (by[r] + by[r + 1]) / 2.0])
        size = int(sizes[m])
        name = f"t{r}-{c}"
        task_centre = (gen.center[0] + float(centre[0]), gen.center[1] + float(centre[1]))
        if (c + r) % 2 == 0:
            groups.append(GroupSpec(name=name, size=size, task="rendezvous", center=task_centre))
            reach = np.maximum(reach, np.abs(centre))
        else:
            radius = pitch / (2.0 * math.sin(math.pi / max(size, 2)))
            groups.append(GroupSpec(name=name, size=size, task="circle", center=task_centre, radius_m=radius,
                                    period_steps_per_robot=gen.period_steps_per_robot))
            reach = np.maximum(reach, np.abs(centre) + radius)
    obstacles: list[Point] = []
    if gen.obstacles:
        corners = gen.spread * np.array([(x, y) for y in by for x in bx], dtype=np.float64)
        d_robot = np.min(np.hypot(corners[:, None, 0] - cell[None, :, 0], corners[:, None, 1] - cell[None, :, 1]),
                         axis=1)
        d_task = np.full(len(corners), np.inf)
        for g in groups:
            rel = np.hypot(corners[:, 0] - (g.center[0] - gen.center[0]), corners[:, 1] - (g.center[1]
                                                                                           - gen.center[1]))
            d_task = np.minimum(d_task, np.abs(rel - (g.radius_m or 0.0)))
        for (x, y) in corners[(d_robot >= clearance) & (d_task >= clearance)]:
            obstacles.append((gen.center[0] + float(x), gen.center[1] + float(y)))
            reach = np.maximum(reach, np.abs([x, y]))
    return _Layout(init, tuple(groups), tuple(obstacles), (float(reach[0]), float(reach[1])))


def generate(gen: GridGenerator, name: str, description: str, world: WorldSpec, noise: NoiseSpec,
             radio: RadioSpec, control: Mapping[str, object], source_path: Path | None = None) -> Scenario:
    """The scenario of ``gen.robots`` robots laid out as the module docstring says; ScenarioError (one line) if
    none is feasible in the arena."""
    n = gen.robots
    spacing = spacing_window(noise, radio, control, world.dt_s, gen.margin_sigmas)
    preferred = spacing.preferred_m
    lay = _layout(gen, n, preferred, spacing.obstacle_clearance_m)
    # every position scales with the pitch (a smaller one can only drop obstacles); the obstacle radius does not
    unit = [e / preferred for e in lay.extent]
    r_o = world.obstacle_radius_m if lay.obstacles else 0.0
    half = (gen.arena_m[0] / 2.0, gen.arena_m[1] / 2.0)
    pitch = min([preferred, *((h - r_o) / u for h, u in zip(half, unit, strict=True) if u > 0)])
    if pitch < spacing.low_m:
        need = [2.0 * (u * spacing.low_m + r_o) for u in unit]
        raise ScenarioError("generate.arena_m", f"{n} robots do not fit the {gen.arena_m[0]:g} x "
                            f"{gen.arena_m[1]:g} m arena: at the smallest feasible spacing {spacing.low_m:.3f} m "
                            f"they need {need[0]:.1f} x {need[1]:.1f} m; raise generate.arena_m or ask for fewer "
                            "robots")
    if pitch < preferred:
        lay = _layout(gen, n, pitch, spacing.obstacle_clearance_m)
    world = dataclasses.replace(world, obstacles=lay.obstacles)
    return Scenario(name=name, description=description, world=world, init=lay.init, groups=lay.groups,
                    noise=noise, radio=radio, control=control, source_path=source_path, generator=gen)
