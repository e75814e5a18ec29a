"""Scenario files: the typed, validated description of one experiment, and its geometry.

A scenario is a TOML file under ``deploy/scenarios/`` (see ``paper48.toml`` for every key). It is parsed
once at the edge into frozen dataclasses that validate themselves at construction, so a copy made with
``Scenario.with_overrides`` or ``dataclasses.replace`` is checked too. Every problem is reported as a
one-line ``ScenarioError`` of the form ``<file>: <field>: <what is wrong and what to do>``.

Also here, because they are facts of the scenario rather than of the simulation: the initial grid, the
sector assignment of robots to subgroups and within-group ranks, the task targets c_i(t) (docs/algorithms.md,
"The experiment") and the check that the initial graph and every subgroup are connected.

A file with a ``[generate]`` table has its grid, groups and obstacles laid out for N robots by
``sim_server.generator`` (docs/algorithms.md, "Scenarios for N robots"), which builds Scenarios and so imports this
module; this one imports it inside the two functions that call it.

Kept out: the ``[control]`` table is passed through untouched (the robot side parses it), and nothing
here draws random numbers or knows about time, processes or transports.

Why one module past 400 lines: every scenario field is documented where it is defined, which is most of its length.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping, Set
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from sim_server.radio import links

if TYPE_CHECKING:  # the generator builds Scenarios, so it imports this module
    from sim_server.generator import GridGenerator

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "deploy" / "scenarios"
TASKS = ("rendezvous", "circle")
LAYOUTS = ("grid",)
ASSIGNMENTS = ("sectors", "tiles")
Matrix2 = tuple[tuple[float, float], tuple[float, float]]
Point = tuple[float, float]


class ScenarioError(ValueError):
    """A scenario is invalid. ``str(err)`` is one line: ``<source>: <field>: <problem and fix>``."""

    def __init__(self, field: str, problem: str, source: str = "scenario") -> None:
        super().__init__(f"{source}: {field}: {problem}")
        self.field = field
        self.problem = problem
        self.source = source

    def __reduce__(self) -> tuple[type[ScenarioError], tuple[str, str, str]]:
        return (ScenarioError, (self.field, self.problem, self.source))

    def with_source(self, source: str) -> ScenarioError:
        """The same error attributed to ``source`` (a file path)."""
        return ScenarioError(self.field, self.problem, source)


def _check(ok: bool, field: str, problem: str) -> None:
    if not ok:
        raise ScenarioError(field, problem)


def _finite_pos(v: float, field: str, *, zero_ok: bool = False) -> None:
    ok = math.isfinite(v) and (v >= 0 if zero_ok else v > 0)
    _check(ok, field, f"must be {'>= 0' if zero_ok else '> 0'} and finite, got {v!r}")


def _psd(m: Matrix2, field: str) -> None:
    a = np.array(m, dtype=np.float64)
    _check(a.shape == (2, 2) and bool(np.all(np.isfinite(a))), field, "must be a finite 2x2 matrix")
    _check(a[0, 1] == a[1, 0], field, f"must be symmetric, got off-diagonal {a[0, 1]!r} and {a[1, 0]!r}")
    w = np.linalg.eigvalsh(a)
    _check(bool(w[0] >= -1e-12 * max(1.0, float(abs(w[1])))), field,
           f"must be positive semi-definite, smallest eigenvalue is {w[0]:.3g}")


@dataclass(frozen=True)
class WorldSpec:
    """The scenario's ``[world]`` table: time step, horizon, robot size and circular obstacles (centres in m, one
    shared radius)."""

    dt_s: float
    """``world.dt_s``: the control period; the sim moves every robot by dt_s * (command + actuation noise) per step
    (``sim_server.world``), and the robots are configured with it (``ControlConfig.dt_s``). s; required; > 0 and
    finite."""

    steps: int
    """``world.steps``: how many steps a run lasts (``swarm run --steps`` overrides it, ``with_overrides``). Steps;
    required; an integer >= 1. Read by ``swarm_agents.runtime.run`` (the sim's settings, ``--kill`` bounds) and
    ``swarm_agents.runtime.reproduce``."""

    robot_diameter_m: float
    """``world.robot_diameter_m``: two robots whose true centres are closer than this collide (the collision
    metric, ``sim_server.metrics``; also drawn by the dashboard). m; required; > 0 and finite."""

    obstacle_radius_m: float
    """``world.obstacle_radius_m``: the radius of every obstacle disc. A robot whose true centre is inside it hits
    the obstacle (``sim_server.metrics``); with ``radio.los`` it is the disc that blocks a radio link
    (``sim_server.radio``) and the robots' line-of-sight radius (``ControlConfig.los_radius_m``). The robots'
    obstacle rows keep ``control.r_obs_m`` instead. m; required; > 0 and finite."""

    obstacles: tuple[Point, ...] = ()
    """``world.obstacles``: the obstacle centres [x, y]. m; default none; each a pair of finite numbers. The sim
    (metrics, line of sight) and the robots (``ControlConfig.obstacles``, via
    ``swarm_agents.runtime.setup.control_config``) both get them."""

    def __post_init__(self) -> None:
        _finite_pos(self.dt_s, "world.dt_s")
        _check(self.steps >= 1, "world.steps", f"must be an integer >= 1, got {self.steps!r}")
        _finite_pos(self.robot_diameter_m, "world.robot_diameter_m")
        _finite_pos(self.obstacle_radius_m, "world.obstacle_radius_m")
        for k, o in enumerate(self.obstacles):
            _check(all(math.isfinite(c) for c in o), f"world.obstacles[{k}]", "must be finite [x, y]")

    @property
    def obstacle_array(self) -> NDArray[np.float64]:
        """Obstacle centres, shape (K, 2) (K may be 0)."""
        return np.array(self.obstacles, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class InitSpec:
    """Initial layout: a ``cols`` x ``rows`` grid of pitch ``spacing_m`` centred at ``center``.

    Robots fill the cells in row-major order (row 0 is the lowest y, column 0 the lowest x); the last row
    may be partly filled, which is what ``Scenario.with_overrides(robots=N)`` produces for awkward N.
    """

    layout: str
    """``init.layout``: the initial arrangement; ``"grid"`` is the only one (``LAYOUTS``). Required."""

    cols: int
    """``init.cols``: grid columns (along x). Required; an integer >= 1; ``with_overrides(robots=N)`` recomputes
    it."""

    rows: int
    """``init.rows``: grid rows (along y). Required; an integer >= 1; the group sizes must fill cols * rows cells
    in the file (only ``--robots`` leaves the last row partly filled); ``with_overrides(robots=N)`` recomputes
    it."""

    spacing_m: float
    """``init.spacing_m``: the grid pitch, the same along x and y. m; required; > 0 and finite."""

    center: Point = (0.0, 0.0)
    """``init.center``: the centre of the grid [x, y]. m; default [0, 0]; finite. Also the centre of the angle
    order that assigns robots to subgroups (``group_of``)."""

    assign: str = "sectors"
    """``init.assign``: how robots are assigned to subgroups (``group_of``). ``"sectors"``: consecutive blocks of the
    angle order about the grid centre go to the groups in file order (the paper's). ``"tiles"``: the grid is cut
    into ``init.tiles`` rectangles of cells and group m is tile m (row-major over the tiles), so each group's size
    must be its tile's count; the generated scenarios use it (``sim_server.generator``). Default ``"sectors"``; one
    of ``ASSIGNMENTS``."""

    tiles: tuple[int, int] = (1, 1)
    """``init.tiles``: [columns, rows] of tiles for ``assign = "tiles"``: cell (col, row) is in tile column
    col * columns // cols and tile row row * rows // init.rows. Default [1, 1]; 1 <= columns <= cols and
    1 <= rows <= init.rows; ignored by ``"sectors"``."""

    def __post_init__(self) -> None:
        _check(self.layout in LAYOUTS, "init.layout", f"must be one of {LAYOUTS}, got {self.layout!r}")
        _check(self.cols >= 1, "init.cols", f"must be an integer >= 1, got {self.cols!r}")
        _check(self.rows >= 1, "init.rows", f"must be an integer >= 1, got {self.rows!r}")
        _finite_pos(self.spacing_m, "init.spacing_m")
        _check(all(math.isfinite(c) for c in self.center), "init.center", "must be finite [x, y]")
        _check(self.assign in ASSIGNMENTS, "init.assign", f"must be one of {ASSIGNMENTS}, got {self.assign!r}")
        tx, ty = self.tiles
        _check(1 <= tx <= self.cols and 1 <= ty <= self.rows, "init.tiles",
               f"must be [columns, rows] with 1 <= columns <= {self.cols} and 1 <= rows <= {self.rows}, "
               f"got {list(self.tiles)}")


@dataclass(frozen=True)
class GroupSpec:
    """One ``[[groups]]`` table: a subgroup and its task, ``rendezvous`` at ``center`` or ``circle`` around it
    (``targets``; docs/algorithms.md, "The experiment"). Groups take consecutive blocks of the angle
    order in file order (``group_of``)."""

    name: str
    """``groups.name``: the subgroup's name (recordings, reports, the dashboard's legend). Required; non-empty and
    unique among the groups."""

    size: int
    """``groups.size``: how many robots the subgroup has. Required; an integer >= 1; the sizes sum to N (``--robots``
    redistributes them, ``with_overrides``)."""

    task: str
    """``groups.task``: ``rendezvous`` (every robot's target is ``center``) or ``circle`` (targets spread on a
    circle of ``radius_m`` about ``center`` that turns with ``period_steps_per_robot``). Required; one of
    ``TASKS``."""

    center: Point
    """``groups.center``: the task centre [x, y]. m; required; finite."""

    radius_m: float | None = None
    """``groups.radius_m``: the circle task's radius. m; required for ``circle`` (> 0 and finite), not allowed for
    ``rendezvous``."""

    period_steps_per_robot: float | None = None
    """``groups.period_steps_per_robot``: P of the circle task, whose targets turn once every P * size steps (phi =
    2 pi i / size + 2 pi t / (P size)). Steps; required for ``circle`` (> 0 and finite), not allowed for
    ``rendezvous``."""

    def __post_init__(self) -> None:
        where = f"groups[{self.name!r}]"
        _check(bool(self.name), "groups.name", "must be a non-empty string")
        _check(self.size >= 1, f"{where}.size", f"must be an integer >= 1, got {self.size!r}")
        _check(self.task in TASKS, f"{where}.task", f"must be one of {TASKS}, got {self.task!r}")
        _check(all(math.isfinite(c) for c in self.center), f"{where}.center", "must be finite [x, y]")
        if self.task == "circle":
            _check(self.radius_m is not None, f"{where}.radius_m", "is required for a circle task")
            _check(self.period_steps_per_robot is not None, f"{where}.period_steps_per_robot",
                   "is required for a circle task")
            assert self.radius_m is not None and self.period_steps_per_robot is not None
            _finite_pos(self.radius_m, f"{where}.radius_m")
            _finite_pos(self.period_steps_per_robot, f"{where}.period_steps_per_robot")
        else:
            _check(self.radius_m is None and self.period_steps_per_robot is None, f"{where}.radius_m",
                   "radius_m and period_steps_per_robot apply to circle tasks only; remove them")


@dataclass(frozen=True)
class NoiseSpec:
    """The ``[noise]`` table: sensor noise N(0, cov_scale * sensor_cov) per robot and step; executed u = u +
    N(0, actuation_cov). Drawn by ``sim_server.noise`` from the run's seed."""

    sensor_cov: Matrix2
    """``noise.sensor_cov``: the covariance of a position measurement (before ``cov_scale``); the robots are told
    the scaled one with every measurement. m^2; required; a symmetric positive semidefinite 2x2 matrix."""

    cov_scale: float = 1.0
    """``noise.cov_scale``: a factor on ``sensor_cov`` (``swarm run --cov-scale`` overrides it); two runs that differ
    only in it see exactly proportional noise. Unitless; default 1; > 0 and finite."""

    actuation_cov: Matrix2 = ((0.0, 0.0), (0.0, 0.0))
    """``noise.actuation_cov``: the covariance of the executed velocity's error (the sim adds N(0, actuation_cov) to
    every command); the robots' Kalman filter is configured with it (``ControlConfig.actuation_cov``). (m/s)^2;
    default zero (no actuation noise); a symmetric positive semidefinite 2x2 matrix."""

    def __post_init__(self) -> None:
        _psd(self.sensor_cov, "noise.sensor_cov")
        _finite_pos(self.cov_scale, "noise.cov_scale")
        _psd(self.actuation_cov, "noise.actuation_cov")

    @property
    def sensor_matrix(self) -> NDArray[np.float64]:
        """The effective sensor covariance cov_scale * sensor_cov, shape (2, 2)."""
        return self.cov_scale * np.array(self.sensor_cov, dtype=np.float64)

    @property
    def actuation_matrix(self) -> NDArray[np.float64]:
        """The actuation covariance, shape (2, 2)."""
        return np.array(self.actuation_cov, dtype=np.float64)


@dataclass(frozen=True)
class RadioSpec:
    """Communication range R_c, the per-link, per-step loss probability of the radio model, and line of sight:
    with ``los`` an obstacle disc (world.obstacle_radius_m) that the true segment between two robots passes
    strictly inside blocks their link (sim_server/radio.py), and the robots' tree may not use a pair whose
    measured segment it blocks (ControlConfig.los_radius_m)."""

    range_m: float
    """``radio.range_m``: R_c, the radio range: robots within it (true distance) are linked (``sim_server.radio``),
    the metrics' graph uses it, and the robots' ``ControlConfig.r_comm_m`` is set to it. m; required; > 0 and
    finite."""

    link_loss: float = 0.0
    """``radio.link_loss``: the probability that a link within range is down at a step, drawn independently per
    link and step from the run's seed (``sim_server.radio.links``). Unitless; default 0; in [0, 1)."""

    los: bool = False
    """``radio.los``: line of sight, as above. Default false; true or false."""

    def __post_init__(self) -> None:
        _finite_pos(self.range_m, "radio.range_m")
        _check(0.0 <= self.link_loss < 1.0, "radio.link_loss", f"must lie in [0, 1), got {self.link_loss!r}")
        _check(isinstance(self.los, bool), "radio.los", f"must be true or false, got {self.los!r}")


@dataclass(frozen=True)
class Scenario:
    """A whole experiment: one scenario TOML file. ``control`` is the raw ``[control]`` table, read-only, parsed by
    the robot side."""

    name: str
    """``name``: the scenario's name (run directory names, run.json and summary.json, progress lines). Required;
    non-empty."""

    description: str
    """``description``: one line of free text for people. Default ""; nothing reads it."""

    world: WorldSpec
    """The ``[world]`` table (required)."""

    init: InitSpec
    """The ``[init]`` table (required)."""

    groups: tuple[GroupSpec, ...]
    """The ``[[groups]]`` tables, in file order (required: at least one)."""

    noise: NoiseSpec
    """The ``[noise]`` table (required)."""

    radio: RadioSpec
    """The ``[radio]`` table (required)."""

    control: Mapping[str, object] = dataclasses.field(default_factory=dict)
    """The ``[control]`` table, untouched: ``swarm_agents.runtime.setup.control_config`` builds a
    ``ControlConfig`` from it (every key is a ControlConfig field, documented there). The sim reads ``r_safe_m``
    and ``r_obs_m`` for its margins (``sim_server.metrics``), the dashboard ``sigma_s`` and ``estimator``.
    Default empty (every ControlConfig default); keys must be strings."""

    source_path: Path | None = None
    """The file it was loaded from (error messages name it); None for a scenario built in code. Not a TOML key."""

    generator: GridGenerator | None = None
    """The ``[generate]`` table of a generated scenario (``sim_server.generator``, which lays out ``init``,
    ``groups`` and ``world.obstacles`` for N robots and again for every ``with_overrides``); None for a scenario
    whose file lays them out."""

    def __post_init__(self) -> None:
        _check(bool(self.name), "name", "must be a non-empty string")
        _check(len(self.groups) >= 1, "groups", "define at least one [[groups]] table")
        names = [g.name for g in self.groups]
        _check(len(set(names)) == len(names), "groups.name", f"names must be unique, got {names}")
        n, cells = self.n_robots, self.init.cols * self.init.rows
        _check((self.init.rows - 1) * self.init.cols < n <= cells, "groups.size",
               f"sizes sum to {n} but the {self.init.cols} x {self.init.rows} grid holds "
               f"{(self.init.rows - 1) * self.init.cols + 1}..{cells} robots; fix the sizes or the grid")
        if self.init.assign == "tiles":
            tx, ty = self.init.tiles
            _check(len(self.groups) == tx * ty, "groups", f"init.assign = \"tiles\" with {tx} x {ty} tiles needs "
                   f"{tx * ty} groups, got {len(self.groups)}")
            counts = np.bincount(tile_of(self.init, n), minlength=tx * ty).tolist()
            _check([g.size for g in self.groups] == counts, "groups.size",
                   f"with init.assign = \"tiles\" each group's size is its tile's count, {counts}")
        _check(all(isinstance(k, str) for k in self.control), "control", "keys must be strings")
        object.__setattr__(self, "control", MappingProxyType(dict(self.control)))

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        values = [getattr(self, f.name) for f in dataclasses.fields(self)]
        values[7] = dict(self.control)
        return (Scenario, tuple(values))

    @property
    def n_robots(self) -> int:
        """Total number of robots N (the sum of the group sizes)."""
        return sum(g.size for g in self.groups)

    def with_overrides(self, robots: int | None = None, steps: int | None = None,
                       range_m: float | None = None, cov_scale: float | None = None) -> Scenario:
        """A validated copy with CLI overrides applied (``None`` keeps the file's value).

        ``robots=N`` (if it differs from the file) splits N as evenly as possible over the groups in file
        order (the first N mod M groups get one more) and lays them on a grid of the same pitch and centre
        with cols = ceil(sqrt(4N/3)) and rows = ceil(N/cols), i.e. a 4:3 grid (8 x 6 for N = 48) whose
        last row may be partly filled; with ``init.assign = "tiles"`` each group takes its tile's count. N must
        be at least the number of groups. A generated scenario (``generator``) is laid out anew for N robots
        (default its ``generate.robots``) whenever robots, range or noise change, since its spacing follows them.
        """
        out = self
        if steps is not None:
            out = self._replace(out, world=self._replace(out.world, steps=steps))
        if range_m is not None:
            out = self._replace(out, radio=self._replace(out.radio, range_m=range_m))
        if cov_scale is not None:
            out = self._replace(out, noise=self._replace(out.noise, cov_scale=cov_scale))
        if self.generator is not None:
            if robots is None and range_m is None and cov_scale is None:
                return out
            from sim_server.generator import generate  # imports this module

            gen = self.generator if robots is None else self._replace(self.generator, robots=robots)
            try:
                return generate(gen, out.name, out.description, out.world, out.noise, out.radio, out.control,
                                out.source_path)
            except ScenarioError as err:
                raise err.with_source(f"{self._source} (with overrides)") from None
        if robots is not None and robots != self.n_robots:
            m = len(self.groups)
            if robots < m:
                raise ScenarioError("robots", f"must be >= the number of groups ({m}), got {robots}",
                                    self._source)
            sizes = [robots // m + (1 if k < robots % m else 0) for k in range(m)]
            cols = math.ceil(math.sqrt(robots * 4.0 / 3.0))
            rows = math.ceil(robots / cols)
            init = self._replace(self.init, cols=cols, rows=rows)
            if init.assign == "tiles":
                sizes = np.bincount(tile_of(init, robots), minlength=m).tolist()
            groups = tuple(self._replace(g, size=s) for g, s in zip(self.groups, sizes, strict=True))
            out = self._replace(out, groups=groups, init=init)
        return out

    @property
    def _source(self) -> str:
        return str(self.source_path) if self.source_path is not None else self.name

    def _replace(self, obj: Any, **changes: Any) -> Any:
        try:
            return dataclasses.replace(obj, **changes)
        except ScenarioError as err:
            raise err.with_source(f"{self._source} (with overrides)") from None


# --------------------------------------------------------------------------------------------- loading


def _keys(table: object, field: str, required: Set[str], optional: Set[str] = frozenset()) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ScenarioError(field, "must be a table")
    unknown = sorted(set(table) - required - optional)
    if unknown:
        raise ScenarioError(f"{field}.{unknown[0]}" if field else unknown[0],
                            f"unknown key; allowed keys are {sorted(required | optional)}")
    missing = sorted(required - set(table))
    if missing:
        raise ScenarioError(f"{field}.{missing[0]}" if field else missing[0], "is required but missing")
    return table


def _num(v: object, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ScenarioError(field, f"must be a number, got {v!r}")
    return float(v)


def _int(v: object, field: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ScenarioError(field, f"must be an integer, got {v!r}")
    return v


def _str(v: object, field: str) -> str:
    if not isinstance(v, str):
        raise ScenarioError(field, f"must be a string, got {v!r}")
    return v


def _point(v: object, field: str) -> Point:
    if not isinstance(v, list) or len(v) != 2:
        raise ScenarioError(field, f"must be a pair [x, y], got {v!r}")
    return (_num(v[0], field), _num(v[1], field))


def _matrix(v: object, field: str) -> Matrix2:
    if not isinstance(v, list) or len(v) != 2 or not all(isinstance(r, list) and len(r) == 2 for r in v):
        raise ScenarioError(field, f"must be a 2x2 matrix [[a, b], [c, d]], got {v!r}")
    return (_point(v[0], field), _point(v[1], field))


def _group(raw: object, k: int) -> GroupSpec:
    f = f"groups[{k}]"
    t = _keys(raw, f, {"name", "size", "task", "center"}, {"radius_m", "period_steps_per_robot"})
    radius, period = t.get("radius_m"), t.get("period_steps_per_robot")
    return GroupSpec(name=_str(t["name"], f"{f}.name"), size=_int(t["size"], f"{f}.size"),
                     task=_str(t["task"], f"{f}.task"), center=_point(t["center"], f"{f}.center"),
                     radius_m=None if radius is None else _num(radius, f"{f}.radius_m"),
                     period_steps_per_robot=None if period is None else _num(period,
                                                                            f"{f}.period_steps_per_robot"))


def _parse(raw: dict[str, Any], path: Path) -> Scenario:
    if "generate" in raw:
        return _parse_generated(raw, path)
    top = _keys(raw, "", {"name", "world", "init", "groups", "noise", "radio"}, {"description", "control"})
    world = _world(top["world"], obstacles=True)
    i = _keys(top["init"], "init", {"layout", "cols", "rows", "spacing_m"}, {"center", "assign", "tiles"})
    tiles = i.get("tiles", [1, 1])
    if not isinstance(tiles, list) or len(tiles) != 2:
        raise ScenarioError("init.tiles", f"must be a pair [columns, rows], got {tiles!r}")
    init = InitSpec(layout=_str(i["layout"], "init.layout"), cols=_int(i["cols"], "init.cols"),
                    rows=_int(i["rows"], "init.rows"), spacing_m=_num(i["spacing_m"], "init.spacing_m"),
                    center=_point(i.get("center", [0.0, 0.0]), "init.center"),
                    assign=_str(i.get("assign", "sectors"), "init.assign"),
                    tiles=(_int(tiles[0], "init.tiles"), _int(tiles[1], "init.tiles")))
    if not isinstance(top["groups"], list):
        raise ScenarioError("groups", "must be an array of tables ([[groups]])")
    groups = tuple(_group(g, k) for k, g in enumerate(top["groups"]))
    noise, radio, control = _noise(top["noise"]), _radio(top["radio"]), _control(top)
    total = sum(g.size for g in groups)
    if total != init.cols * init.rows:
        raise ScenarioError("groups.size", f"sizes sum to {total} but the {init.cols} x {init.rows} grid has "
                            f"{init.cols * init.rows} cells; make them equal (only --robots fills a grid "
                            "partly)")
    return Scenario(name=_str(top["name"], "name"),
                    description=_str(top.get("description", ""), "description"), world=world, init=init,
                    groups=groups, noise=noise, radio=radio, control=control, source_path=path)


def _world(table: object, *, obstacles: bool) -> WorldSpec:
    w = _keys(table, "world", {"dt_s", "steps", "robot_diameter_m", "obstacle_radius_m"},
              {"obstacles"} if obstacles else frozenset())
    listed = w.get("obstacles", [])
    if not isinstance(listed, list):
        raise ScenarioError("world.obstacles", "must be a list of [x, y] pairs")
    return WorldSpec(dt_s=_num(w["dt_s"], "world.dt_s"), steps=_int(w["steps"], "world.steps"),
                     robot_diameter_m=_num(w["robot_diameter_m"], "world.robot_diameter_m"),
                     obstacle_radius_m=_num(w["obstacle_radius_m"], "world.obstacle_radius_m"),
                     obstacles=tuple(_point(o, f"world.obstacles[{k}]") for k, o in enumerate(listed)))


def _noise(table: object) -> NoiseSpec:
    n = _keys(table, "noise", {"sensor_cov"}, {"cov_scale", "actuation_cov"})
    return NoiseSpec(sensor_cov=_matrix(n["sensor_cov"], "noise.sensor_cov"),
                     cov_scale=_num(n.get("cov_scale", 1.0), "noise.cov_scale"),
                     actuation_cov=_matrix(n.get("actuation_cov", [[0.0, 0.0], [0.0, 0.0]]),
                                           "noise.actuation_cov"))


def _radio(table: object) -> RadioSpec:
    r = _keys(table, "radio", {"range_m"}, {"link_loss", "los"})
    return RadioSpec(range_m=_num(r["range_m"], "radio.range_m"),
                     link_loss=_num(r.get("link_loss", 0.0), "radio.link_loss"), los=r.get("los", False))


def _control(top: dict[str, Any]) -> dict[str, Any]:
    control = top.get("control", {})
    if not isinstance(control, dict):
        raise ScenarioError("control", "must be a table")
    return control


def _parse_generated(raw: dict[str, Any], path: Path) -> Scenario:
    """A file with a ``[generate]`` table: no ``[init]``, ``[[groups]]`` or ``world.obstacles`` (generated)."""
    from sim_server.generator import GridGenerator, generate  # imports this module

    top = _keys(raw, "", {"name", "world", "generate", "noise", "radio"}, {"description", "control"})
    g = _keys(top["generate"], "generate", {"robots"}, {"robots_per_group", "margin_sigmas", "spread",
                                                         "period_steps_per_robot", "arena_m", "center",
                                                         "obstacles"})
    typed = {"robots": _int, "robots_per_group": _int, "margin_sigmas": _num, "spread": _num,
             "period_steps_per_robot": _num, "arena_m": _point, "center": _point}
    given: dict[str, Any] = {k: typed[k](v, f"generate.{k}") if k in typed else v for k, v in g.items()}
    gen = GridGenerator(**given)  # the key list above is the dataclass's; its own checks do the rest
    return generate(gen, _str(top["name"], "name"), _str(top.get("description", ""), "description"),
                    _world(top["world"], obstacles=False), _noise(top["noise"]), _radio(top["radio"]),
                    _control(top), path)


def available_scenarios() -> list[str]:
    """Names of the scenario files shipped in deploy/scenarios/."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")) if SCENARIO_DIR.is_dir() else []


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario: a shipped name (``"paper48"``) or a path to a ``.toml`` file."""
    arg = str(name_or_path)
    path = Path(arg)
    if not (path.suffix == ".toml" or path.exists()):
        path = SCENARIO_DIR / f"{arg}.toml"
    if not path.is_file():
        raise ScenarioError("scenario", f"no such scenario file; available names: "
                            f"{', '.join(available_scenarios()) or 'none'} (or pass a path to a .toml file)",
                            arg)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
        return _parse(raw, path)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError("toml", f"not valid TOML ({err}); fix the syntax", str(path)) from None
    except ScenarioError as err:
        raise err.with_source(str(path)) from None


# -------------------------------------------------------------------------------------------- geometry


def _grid_offsets(init: InitSpec, n: int) -> NDArray[np.float64]:
    """Offsets of the first n row-major cells from the grid centre, shape (n, 2)."""
    k = np.arange(n)
    col, row = k % init.cols, k // init.cols
    return np.column_stack([(col - (init.cols - 1) / 2.0) * init.spacing_m,
                            (row - (init.rows - 1) / 2.0) * init.spacing_m]).astype(np.float64)


def initial_positions(scenario: Scenario) -> NDArray[np.float64]:
    """Initial true positions x_i(0), shape (N, 2); robot id i is the i-th row-major grid cell."""
    return _grid_offsets(scenario.init, scenario.n_robots) + np.array(scenario.init.center, dtype=np.float64)


def _angle_order(scenario: Scenario) -> NDArray[np.int64]:
    """Robot ids sorted by theta' = (atan2(y, x) + pi/4 + 1e-9) mod 2 pi about the grid centre, stable."""
    off = _grid_offsets(scenario.init, scenario.n_robots)
    theta = np.mod(np.arctan2(off[:, 1], off[:, 0]) + np.pi / 4.0 + 1e-9, 2.0 * np.pi)
    return np.argsort(theta, kind="stable").astype(np.int64)


def tile_of(init: InitSpec, n: int) -> NDArray[np.int64]:
    """Tile index of the first n row-major cells, shape (n,): (row * ty // rows) * tx + col * tx // cols for
    ``init.tiles`` = (tx, ty) (``init.assign = "tiles"``)."""
    k = np.arange(n, dtype=np.int64)
    tx, ty = init.tiles
    return ((k // init.cols) * ty // init.rows) * tx + (k % init.cols) * tx // init.cols


def _tile_order(init: InitSpec, n: int) -> NDArray[np.int64]:
    """Robot ids sorted by tile, then by atan2(dy, dx) mod 2 pi about the centre of the tile's rectangle of cells
    (cell units), stable: a circle task's targets then go round in the robots' own angular order."""
    k = np.arange(n, dtype=np.int64)
    col, row = k % init.cols, k // init.cols
    tx, ty = init.tiles
    tc, tr = col * tx // init.cols, row * ty // init.rows

    def centre(t: NDArray[np.int64], tiles: int, cells: int) -> NDArray[np.float64]:
        first, nxt = -((-t * cells) // tiles), -((-(t + 1) * cells) // tiles)  # ceil(t cells / tiles)
        return np.asarray((first + nxt - 1) / 2.0, dtype=np.float64)

    theta = np.mod(np.arctan2(row - centre(tr, ty, init.rows), col - centre(tc, tx, init.cols)), 2.0 * np.pi)
    return np.lexsort((k, theta, tr * tx + tc)).astype(np.int64)


def group_of(scenario: Scenario) -> NDArray[np.int64]:
    """Subgroup index g(i) of every robot, shape (N,): consecutive blocks of the angle order (9a), or with
    ``init.assign = "tiles"`` the robot's tile (``tile_of``)."""
    if scenario.init.assign == "tiles":
        return tile_of(scenario.init, scenario.n_robots)
    order = _angle_order(scenario)
    out = np.empty(scenario.n_robots, dtype=np.int64)
    out[order] = np.repeat(np.arange(len(scenario.groups)), [g.size for g in scenario.groups])
    return out


def within_group_index(scenario: Scenario) -> NDArray[np.int64]:
    """0-based rank of every robot in the angle order within its subgroup, shape (N,) (9a); with tiles, in the
    angle order about its tile's centre (``_tile_order``)."""
    tiles = scenario.init.assign == "tiles"
    order = _tile_order(scenario.init, scenario.n_robots) if tiles else _angle_order(scenario)
    out = np.empty(scenario.n_robots, dtype=np.int64)
    out[order] = np.concatenate([np.arange(g.size) for g in scenario.groups])
    return out


def targets(scenario: Scenario, step: int) -> NDArray[np.float64]:
    """Task targets c_i(t) at integer step t, shape (N, 2) (docs/algorithms.md, "The experiment").

    rendezvous: c_i = x_m^task; circle: c_i = x_m^task + r_m (cos phi, sin phi) with
    phi = 2 pi i / N_m + 2 pi t / (P N_m), i the within-group index and P = period_steps_per_robot.
    """
    g, idx = group_of(scenario), within_group_index(scenario)
    out = np.empty((scenario.n_robots, 2), dtype=np.float64)
    for m, spec in enumerate(scenario.groups):
        sel = g == m
        out[sel] = spec.center
        if spec.task == "circle":
            assert spec.radius_m is not None and spec.period_steps_per_robot is not None
            phi = 2.0 * np.pi * idx[sel] / spec.size + 2.0 * np.pi * step / (spec.period_steps_per_robot
                                                                             * spec.size)
            out[sel] += spec.radius_m * np.column_stack([np.cos(phi), np.sin(phi)])
    return out


def _components(n: int, edges: list[tuple[int, int]]) -> int:
    if n <= 1:
        return n
    e = np.array(edges, dtype=np.int64).reshape(-1, 2)
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    count, _ = connected_components(adj, directed=False)
    return int(count)


def check_initial_connectivity(scenario: Scenario) -> None:
    """Raise ScenarioError unless G(0) (true distance <= R_c; with ``radio.los`` also a clear line of sight past
    the obstacle discs) and every induced G(0)[V_m] are connected."""
    x, g = initial_positions(scenario), group_of(scenario)
    r, los = scenario.radio.range_m, scenario.radio.los
    obstacles = scenario.world.obstacle_array if los else None
    rad = scenario.world.obstacle_radius_m
    field = "radio.los" if los else "radio.range_m"
    what = f"at range {r} m with line of sight past the obstacles (radio.los = true)" if los else f"at range {r} m"
    hint = ("move world.obstacles off the lines between robots, reduce world.obstacle_radius_m, increase "
            "radio.range_m or set radio.los = false") if los else "increase radio.range_m or reduce init.spacing_m"
    count = _components(len(x), links(x, r, obstacles=obstacles, obstacle_radius_m=rad))
    if count > 1:
        raise ScenarioError(field, f"the initial graph is not connected: {count} components {what}; {hint}",
                            scenario._source)
    for m, spec in enumerate(scenario.groups):
        members = np.flatnonzero(g == m)
        count = _components(len(members), links(x[members], r, obstacles=obstacles, obstacle_radius_m=rad))
        if count > 1:
            raise ScenarioError(field, "the initial graph is not connected: subgroup "
                                f"{spec.name!r} splits into {count} components {what}; {hint}",
                                scenario._source)
