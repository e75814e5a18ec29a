"""Typed, validated configuration of the control algorithm (rows, tree, QP, C-ADMM, estimator).

Loaded once at the edge from a scenario's ``[control]`` table plus CLI overrides, then passed down
explicitly. Everything here is a frozen dataclass validated at construction; nothing reads the
environment. World facts the robot side needs (time step, radio range, obstacle map) are part of the
config because a real robot would be configured with them too.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

RowFamily = Literal["certified", "faithful", "deterministic"]
Estimator = Literal["raw", "kalman"]
AdmmVariant = Literal["one-exchange", "two-exchange"]
LocalSolver = Literal["daqp", "osqp"]
UncertifiedAnswer = Literal["iterate", "least-violating"]
GraphReading = Literal["measured-and-heard", "measured"]
GRAPH_READINGS = ("measured-and-heard", "measured")
ConnSplit = Literal["fixed", "optimal"]

# eps_hi fractions the "optimal" connectivity split tries after the configured one (docs/algorithms.md,
# "Optimal composition"); eps_lo keeps its configured fraction and eps_b takes the rest
CONN_SPLIT_GRID = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)

METHODS = ("dec-lct", "central-lct", "mccst", "mccst-uncertain", "fixed-lct", "fixed-graph", "nominal")


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field and what to do."""


def _prob(name: str, v: float) -> None:
    if not (0.0 < v < 1.0):
        raise ConfigError(f"{name}: must lie strictly between 0 and 1, got {v}")


def _pos(name: str, v: float, *, zero_ok: bool = False) -> None:
    if not math.isfinite(v) or v < 0 or (v == 0 and not zero_ok):
        raise ConfigError(f"{name}: must be {'>= 0' if zero_ok else '> 0'} and finite, got {v}")


@dataclass(frozen=True)
class ControlConfig:
    """Parameters of ALGORITHMS.md sections 3-7 (defaults: section 8.2)."""

    sigma_s: float = 0.9
    sigma_o: float = 0.9
    sigma_c: float = 0.9
    gamma_s: float = 2.0
    gamma_o: float = 2.0
    gamma_c: float = 2.0
    r_safe_m: float = 0.06
    r_obs_m: float = 0.23
    r_comm_m: float = 0.6
    alpha_mps: float = 0.5
    gain: float = 1.0
    dt_s: float = 0.033
    rows: RowFamily = "certified"
    quirk2r: bool = False
    # C-BOX miss budget eps = 1 - sigma_c as fractions (eps_hi, eps_lo, eps_b) of eps (docs/algorithms.md,
    # "Optimal composition")
    eps_split: tuple[float, float, float] = (0.475, 0.05, 0.475)
    # per connectivity edge: "fixed" (default) builds C-BOX with eps_split; "optimal" with the split among
    # eps_split and CONN_SPLIT_GRID whose rows the nominal controls violate least (docs/algorithms.md, "Optimal
    # composition": 1 % less perturbation, but an uncertified step in the 60-step C-ADMM accuracy run, so not the
    # default). Certified rows only (faithful and deterministic have no split)
    conn_split: ConnSplit = "fixed"
    discrete_margin: bool = False
    obstacle_filter_m: float = 1.0
    obstacles: tuple[tuple[float, float], ...] = ()
    # The communication graph (docs/algorithms.md, "The communication graph"). "measured-and-heard" (default): a
    # pair is an edge when its measured distance is <= r_comm_m AND the robots hear each other (the radio).
    # "measured": measured distance <= r_comm_m only (the paper's section II); central methods only: a dec-lct
    # robot cannot keep an edge with a robot whose messages never reach it (MethodSpec.for_method refuses it).
    graph: GraphReading = "measured-and-heard"
    # Line of sight (docs/algorithms.md, "Line of sight"), in m: a pair whose MEASURED segment passes closer than
    # this to an obstacle centre (strictly: distance < los_radius_m; tangent is not blocked) is not eligible for
    # the tree (its edge weight is +inf); its safety rows stay. 0 (default): no line-of-sight rule. The scenario
    # sets it to world.obstacle_radius_m when radio.los = true (swarm_agents/runtime/setup.py).
    los_radius_m: float = 0.0
    # the mccst baseline keeps the uncertainty-aware safety rows (S-LIN, O-LIN with z(sigma)); the run is then
    # labelled mccst-uncertain, the method of that name (method_label). Default: deterministic safety (z = 0)
    mccst_uncertain_safety: bool = False
    slack_weight: float = 1e4
    estimator: Estimator = "raw"
    # Kalman filter process model: executed velocity = command + N(0, actuation_cov).
    actuation_cov: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    # C-ADMM (sections 6.3-6.7)
    admm_variant: AdmmVariant = "one-exchange"
    admm_rho: float = 0.15
    admm_max_iter: int = 40
    admm_delta_mps: float = 0.005
    admm_eps_abs: float = 1e-4
    admm_eps_rel: float = 1e-3
    admm_tau_max: int = 5
    admm_anchored: bool = True
    # apply the command of the split ledger (ledger.py): every pair row's halves provably sum to the row
    admm_certified: bool = True
    # when the ledger's shares are infeasible (no certificate): "iterate" applies C-ADMM's own iterate,
    # "least-violating" the slack solution over the robot's shares (docs/algorithms.md, "The certified answer")
    admm_uncertified: UncertifiedAnswer = "iterate"
    # partners of a robot whose shares are infeasible offer it more than the target (docs/algorithms.md; measured)
    admm_rescue: bool = False
    admm_relaxation: float | None = None  # over-relaxation alpha in (0, 2); None: per-variant default (admm.py)
    admm_warm_duals: bool = True
    local_solver: LocalSolver = "daqp"
    # message rounds a step may use in all (1 beacon + tree + C-ADMM, its final round included); when spent, each
    # robot sends its deadline answer (agent.py, docs/algorithms.md "The certified answer"). 0: no budget; else >= 3
    step_round_budget: int = 0
    # Dec-LCT tree protocol
    tree_round_budget: int = 60
    # run the tree agreement inside the C-ADMM rounds (its messages ride in the C-ADMM packets): C-ADMM starts
    # after the first tree round on the rows of the previous tree and switches to the agreed tree's rows when the
    # agreement ends (agent.py, docs/algorithms.md "Tree and C-ADMM in the same rounds"). False (default): the tree
    # first. Off by default: it saves 8 rounds a step but more robots answer uncertified (measured, docs)
    tree_overlap: bool = False
    # with tree_overlap: C-ADMM iterations a robot runs at least after its rows changed, whatever the budget K (the
    # changed connectivity rows start at the half split and need them; docs/algorithms.md; measured)
    admm_after_rebase: int = 0
    beacon_copies: int = 2  # each beacon is sent this many times (independent losses; duplicates are ignored)
    # a robot heard within this many steps but missing from this step's table is a silent neighbour (agent.py)
    silent_horizon_steps: int = 3

    def __post_init__(self) -> None:
        for name in ("sigma_s", "sigma_o", "sigma_c"):
            _prob(name, getattr(self, name))
        for name in ("gamma_s", "gamma_o", "gamma_c", "r_safe_m", "r_obs_m", "r_comm_m", "alpha_mps",
                     "gain", "dt_s", "obstacle_filter_m", "slack_weight", "admm_rho"):
            _pos(name, float(getattr(self, name)))
        for name in ("admm_delta_mps", "admm_eps_abs", "admm_eps_rel", "los_radius_m"):
            _pos(name, float(getattr(self, name)), zero_ok=True)
        if self.rows not in ("certified", "faithful", "deterministic"):
            raise ConfigError(f"rows: must be certified, faithful or deterministic, got {self.rows!r}")
        if self.graph not in GRAPH_READINGS:
            raise ConfigError(f"graph: must be measured-and-heard or measured, got {self.graph!r}")
        if self.estimator not in ("raw", "kalman"):
            raise ConfigError(f"estimator: must be raw or kalman, got {self.estimator!r}")
        if self.admm_variant not in ("one-exchange", "two-exchange"):
            raise ConfigError(f"admm_variant: must be one-exchange or two-exchange, got {self.admm_variant!r}")
        if self.local_solver not in ("daqp", "osqp"):
            raise ConfigError(f"local_solver: must be daqp or osqp, got {self.local_solver!r}")
        if len(self.eps_split) != 3 or any(not (0 < e < 1) for e in self.eps_split) or \
                abs(sum(self.eps_split) - 1.0) > 1e-9:
            raise ConfigError(f"eps_split: three fractions in (0, 1) summing to 1, got {self.eps_split}")
        if self.conn_split not in ("fixed", "optimal"):
            raise ConfigError(f"conn_split: fixed or optimal, got {self.conn_split!r}")
        if self.conn_split == "optimal" and self.eps_split[1] + max(CONN_SPLIT_GRID) >= 1.0:
            raise ConfigError(f"eps_split: with conn_split = optimal eps_lo's fraction must be below "
                              f"{1.0 - max(CONN_SPLIT_GRID):g} (the grid's eps_hi goes to {max(CONN_SPLIT_GRID)}), "
                              f"got {self.eps_split[1]}")
        if self.admm_uncertified not in ("iterate", "least-violating"):
            raise ConfigError(f"admm_uncertified: iterate or least-violating, got {self.admm_uncertified!r}")
        if self.step_round_budget < 0 or self.step_round_budget in (1, 2):
            raise ConfigError("step_round_budget: 0 (no budget) or at least 3 (the beacon, a tree round and the "
                              f"final C-ADMM round), got {self.step_round_budget}")
        if self.admm_relaxation is not None and not (0.0 < self.admm_relaxation < 2.0):
            raise ConfigError(f"admm_relaxation: must lie in (0, 2), got {self.admm_relaxation}")
        if self.admm_max_iter < 1 or self.admm_tau_max < 1 or self.tree_round_budget < 1 or self.beacon_copies < 1 \
                or self.silent_horizon_steps < 1:
            raise ConfigError("admm_max_iter, admm_tau_max, tree_round_budget, beacon_copies, silent_horizon_steps: "
                              "must be >= 1")
        if self.admm_after_rebase < 0:
            raise ConfigError(f"admm_after_rebase: must be >= 0, got {self.admm_after_rebase}")
        if self.gamma_s * self.dt_s > 1.0:
            raise ConfigError(f"gamma_s: gamma_s * dt_s must be <= 1 (section 3.2), got {self.gamma_s * self.dt_s}")
        for o in self.obstacles:
            if len(o) != 2 or not all(math.isfinite(c) for c in o):
                raise ConfigError(f"obstacles: each obstacle is [x, y] with finite numbers, got {o}")
        c = self.actuation_cov
        if len(c) != 2 or any(len(r) != 2 for r in c) or c[0][1] != c[1][0] or c[0][0] < 0 or c[1][1] < 0 \
                or c[0][0] * c[1][1] - c[0][1] ** 2 < -1e-15:
            raise ConfigError(f"actuation_cov: a symmetric positive semidefinite 2x2 matrix, got {c}")

    @property
    def conn_splits(self) -> tuple[tuple[float, float, float], ...]:
        """The C-BOX splits an edge may use: eps_split alone ("fixed"), or eps_split then the grid ("optimal")."""
        if self.conn_split == "fixed":
            return (self.eps_split,)
        lo = self.eps_split[1]
        return (self.eps_split, *((hi, lo, 1.0 - hi - lo) for hi in CONN_SPLIT_GRID))

    @property
    def cbox_discrete_margin(self) -> float:
        """Amount subtracted from each unnormalised C-BOX constant: dt (2 alpha)^2 (section 3.4)."""
        return self.dt_s * (2.0 * self.alpha_mps) ** 2 if self.discrete_margin else 0.0

    @classmethod
    def from_mapping(cls, table: Mapping[str, object], **overrides: object) -> ControlConfig:
        """Build from a scenario ``[control]`` table; unknown keys are an error naming the key."""
        known = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, object] = {}
        for key, val in {**dict(table), **{k: v for k, v in overrides.items() if v is not None}}.items():
            if key not in known:
                raise ConfigError(f"{key}: unknown control parameter (known: {', '.join(sorted(known))})")
            default = known[key].default
            if isinstance(default, bool):
                if not isinstance(val, bool):
                    raise ConfigError(f"{key}: must be true or false, got {val!r}")
            elif isinstance(default, int) and not isinstance(default, bool):
                if not isinstance(val, int) or isinstance(val, bool):
                    raise ConfigError(f"{key}: must be an integer, got {val!r}")
            elif isinstance(default, float):
                if not isinstance(val, int | float) or isinstance(val, bool):
                    raise ConfigError(f"{key}: must be a number, got {val!r}")
                val = float(val)
            elif isinstance(default, tuple):
                if not isinstance(val, list | tuple):
                    raise ConfigError(f"{key}: must be a list, got {val!r}")
                val = _to_tuple(val)
            values[key] = val
        try:
            return cls(**values)  # type: ignore[arg-type]
        except TypeError as exc:  # pragma: no cover - guarded above
            raise ConfigError(str(exc)) from exc


def _to_tuple(v: object) -> object:
    if isinstance(v, list | tuple):
        return tuple(_to_tuple(x) for x in v)
    if isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    return v


@dataclass(frozen=True)
class MethodSpec:
    """What a method changes in the per-step problem (ALGORITHMS.md 8.4)."""

    name: str
    constrained: bool = True
    conn_rows: RowFamily = "certified"
    tree: Literal["lct", "fixed-lct", "fixed-graph"] = "lct"
    safety_z: bool = True
    decentralized: bool = False
    notes: tuple[str, ...] = field(default_factory=tuple)

    @classmethod
    def for_method(cls, method: str, cfg: ControlConfig) -> MethodSpec:
        if method not in METHODS:
            raise ConfigError(f"method: must be one of {', '.join(METHODS)}, got {method!r}")
        if method == "dec-lct" and cfg.graph == "measured":
            raise ConfigError("graph: \"measured\" is for the central methods; a dec-lct robot keeps edges only with "
                              "robots whose messages reach it, so use graph = \"measured-and-heard\" (the default) "
                              "with dec-lct (docs/algorithms.md, \"The communication graph\")")
        fam = cfg.rows
        if method == "nominal":
            return cls(method, constrained=False)
        if method in ("mccst", "mccst-uncertain"):
            uncertain = method == "mccst-uncertain" or cfg.mccst_uncertain_safety
            return cls(method, conn_rows="deterministic", safety_z=uncertain)
        if method == "fixed-lct":
            return cls(method, conn_rows=fam, tree="fixed-lct")
        if method == "fixed-graph":
            return cls(method, conn_rows=fam, tree="fixed-graph")
        return cls(method, conn_rows=fam, decentralized=(method == "dec-lct"))


def method_label(method: str, cfg: ControlConfig) -> str:
    """The name a run of ``method`` under ``cfg`` records: ``mccst`` with ``mccst_uncertain_safety`` is the
    ``mccst-uncertain`` method, so a run directory's summary says which MCCST baseline ran."""
    if method == "mccst" and cfg.mccst_uncertain_safety:
        return "mccst-uncertain"
    return method
