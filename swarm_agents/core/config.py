"""Typed, validated configuration of the control algorithm (rows, tree, QP, C-ADMM, estimator).

Loaded once at the edge from a scenario's ``[control]`` table plus CLI overrides, then passed down
explicitly. Everything here is a frozen dataclass validated at construction; nothing reads the
environment. World facts the robot side needs (time step, radio range, obstacle map) are part of the
config because a real robot would be configured with them too.

Why one module past 400 lines: every field is documented where it is defined (meaning, unit, default, range,
readers), which is most of its length.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal, get_args

RowFamily = Literal["certified", "faithful", "deterministic"]
ROW_FAMILIES: tuple[RowFamily, ...] = get_args(RowFamily)
"""The row families by name (``ControlConfig.rows``, ``MethodSpec.conn_rows``); their builders are the one table
``core.problem.FAMILIES``."""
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
"""Every method ``MethodSpec.for_method`` knows (``swarm run --method``), in the order the CLI lists them."""

DEMO_METHODS = tuple(m for m in METHODS if m != "mccst-uncertain")
"""The methods ``swarm demo`` runs, in this order: every method but ``mccst-uncertain`` (the mccst tree with the
uncertainty-aware safety rows; docs/algorithms.md, "The MCCST baseline, both ways"), which ``swarm run --method
mccst-uncertain`` runs on its own."""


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
    """The parameters of the per-step problem and of the algorithms that solve it (docs/algorithms.md,
    "Notation and conventions" and "The per-step problem").

    Built by ``swarm_agents.runtime.setup.control_config`` from the scenario's ``[control]`` table over the world
    facts a robot is configured with (``dt_s``, ``r_comm_m``, ``obstacles``, ``los_radius_m``, ``actuation_cov``),
    then ``swarm run --control KEY=VALUE``, ``--estimator`` and ``--sigma`` (``swarm_agents.runtime.run.load``).
    Every field is documented where it is defined: meaning, unit, default, the range ``__post_init__`` enforces
    and where it is read (modules named relative to ``swarm_agents``). Rows are written a_i^T u_i + a_j^T u_j + b
    >= 0 (a single row: a^T u_i + b >= 0) on velocity commands u in m/s.
    """

    # ---------------------------------------------------------------- rows: confidence levels and decay rates
    sigma_s: float = 0.9
    """Confidence level of every robot-robot safety row: each pair keeps its distance above ``r_safe_m`` with
    probability >= sigma_s under the estimates' Gaussian errors (the rows use the quantile z(sigma_s)).
    Unitless; default 0.9; strictly between 0 and 1. Read by ``core.problem.safety_rows`` (``barrier.slin``,
    ``barrier.faithful_safety``); ``swarm run --sigma`` sets sigma_s, sigma_o and sigma_c at once.
    docs/algorithms.md, "Safety rows"."""

    sigma_o: float = 0.9
    """Confidence level of every robot-obstacle row (distance to an obstacle centre above ``r_obs_m``), as
    ``sigma_s``. Unitless; default 0.9; strictly between 0 and 1. Read by ``core.problem.obstacle_rows``
    (``barrier.olin``, ``barrier.faithful_obstacle``). docs/algorithms.md, "Safety rows"."""

    sigma_c: float = 0.9
    """Confidence level of every enforced connectivity edge (distance below ``r_comm_m``); 1 - sigma_c is the
    miss budget that ``eps_split`` divides. Unitless; default 0.9; strictly between 0 and 1. Read by
    ``core.problem.conn_rows`` (``barrier.cbox``, ``barrier.cbox_composed``, ``barrier.faithful_connectivity``;
    the deterministic C-DET rows ignore it). docs/algorithms.md, "Safety rows" and "Optimal composition"."""

    gamma_s: float = 2.0
    """Decay rate of the safety barrier: the row's constant is gamma_s times the (confidence-tightened) distance
    margin h, so the row asks dh/dt >= -gamma_s h (the margin may shrink at most exponentially at this rate).
    1/s; default 2.0; > 0 and finite, and gamma_s * dt_s <= 1 (one discrete step then cannot carry the margin
    past zero). Read by ``core.problem.safety_rows``. docs/algorithms.md, "Safety rows"."""

    gamma_o: float = 2.0
    """Decay rate of the obstacle barrier, as ``gamma_s``. 1/s; default 2.0; > 0 and finite. Read by
    ``core.problem.obstacle_rows``. docs/algorithms.md, "Safety rows"."""

    gamma_c: float = 2.0
    """Decay rate of the connectivity barrier (on R_c^2 - |x_ij|^2, in m^2). 1/s; default 2.0; > 0 and finite.
    Read by ``core.problem.conn_rows``. docs/algorithms.md, "Safety rows"."""

    # ---------------------------------------------------------------- radii, control bound, nominal controller
    r_safe_m: float = 0.06
    """R_s, the robot-robot distance a safety row keeps (centre to centre). m; default 0.06; > 0 and finite.
    Read by ``core.problem.safety_rows``; the sim's collision threshold reads the same ``[control]`` key
    (``sim_server.metrics.MetricSpec.from_scenario``). docs/algorithms.md, "Safety rows"."""

    r_obs_m: float = 0.23
    """R_o, the distance to an obstacle centre an obstacle row keeps. m; default 0.23; > 0 and finite. Read by
    ``core.problem.obstacle_rows``; the sim's obstacle-collision threshold reads the same ``[control]`` key
    (``sim_server.metrics.MetricSpec.from_scenario``). docs/algorithms.md, "Safety rows"."""

    r_comm_m: float = 0.6
    """R_c, the communication range: pairs measured within it are graph edges (safety pairs and tree candidates),
    and a connectivity row keeps an enforced edge within it. m; default 0.6; > 0 and finite; set from the
    scenario's ``radio.range_m`` (``runtime.setup.control_config``). Read by ``core.problem.candidate_edges``
    (``core.central``, the benches, ``runtime.rowcheck``), ``core.problem.conn_rows`` and ``core.agent_rows``
    (which lost or silent robots are near enough to keep clear of). docs/algorithms.md, "The communication graph"."""

    alpha_mps: float = 0.5
    """Control bound: every command lies in the regular 8-gon inscribed in the disc |u| <= alpha_mps, and the
    nominal control is saturated to alpha_mps cos(pi/8). m/s; default 0.5; > 0 and finite. Read by
    ``core.problem.nominal_control``, ``core.qp.CentralQp``, ``core.admm`` (local QPs, ``core.ledger``),
    ``core.agent`` and ``core.agent_rows`` (alpha_mps * dt_s bounds how far a robot can move in a step).
    docs/algorithms.md, "The control bound and the slack fallback"."""

    gain: float = 1.0
    """k of the nominal controller u_nom = sat(-k (x_hat - c)) towards the task target c. 1/s; default 1.0;
    > 0 and finite. Read by ``core.problem.nominal_control``. docs/algorithms.md, "The per-step problem"."""

    dt_s: float = 0.033
    """The control period. s; default 0.033; > 0 and finite (and gamma_s * dt_s <= 1); set from the scenario's
    ``world.dt_s`` (``runtime.setup.control_config``). Read by the estimators (``core.estimator.make_estimator``
    in ``core.agent`` and ``runtime.planner_node``), ``cbox_discrete_margin``, ``core.agent`` (prediction
    without a measurement) and ``core.agent_rows`` (motion bounds). docs/algorithms.md, "Notation and conventions"."""

    # ---------------------------------------------------------------- row families
    rows: RowFamily = "certified"
    """The row family of the constrained methods: ``certified`` (S-LIN, O-LIN, C-BOX: sigma is a guarantee),
    ``faithful`` (the paper's F-S, F-O, F-C rows) or ``deterministic`` (no uncertainty). Default
    ``certified``; one of those three. Read by ``MethodSpec.for_method`` (the mccst methods use deterministic
    connectivity rows whatever it says) and, through ``MethodSpec.conn_rows``, ``core.problem``.
    docs/algorithms.md, "Safety rows"."""

    quirk2r: bool = False
    """Faithful rows only: use 2 R^2 instead of R^2 in the F-S and F-O constants, as the PrSBC code does.
    Default false. Read by ``core.problem.safety_rows`` and ``obstacle_rows`` (``barrier.faithful_safety``,
    ``barrier.faithful_obstacle``). docs/algorithms.md, "Safety rows"."""

    eps_split: tuple[float, float, float] = (0.475, 0.05, 0.475)
    """How C-BOX divides its miss budget eps = 1 - sigma_c among the sides of the box that bounds the pair's true
    relative position: fractions (eps_hi, eps_lo, eps_b) of eps for its far side, its near side and its two
    lateral sides together. Unitless; default (0.475, 0.05, 0.475);
    three numbers in (0, 1) summing to 1, and with ``conn_split = "optimal"`` eps_lo below 1 - max
    ``CONN_SPLIT_GRID``. Read by ``core.problem.conn_rows`` (``barrier.cbox``) and ``conn_splits``.
    docs/algorithms.md, "Optimal composition"."""

    conn_split: ConnSplit = "fixed"
    """Per connectivity edge: ``fixed`` builds C-BOX with ``eps_split``; ``optimal`` with the split among
    ``eps_split`` and the ``CONN_SPLIT_GRID`` splits whose rows the nominal controls violate least (1 % less
    perturbation, but an uncertified step in the 60-step C-ADMM accuracy run, so not the default). Certified
    rows only (faithful and deterministic rows have no split). Default ``fixed``; ``fixed`` or ``optimal``.
    Read by ``core.problem.conn_rows`` (``barrier.cbox_composed``); recorded in summary.json
    (``runtime.run``). docs/algorithms.md, "Optimal composition"."""

    discrete_margin: bool = False
    """Subtract dt (2 alpha)^2 from every connectivity constant (``cbox_discrete_margin``): the bound on the
    second-order term dt |u_i - u_j|^2 of a discrete step (|u_i - u_j| <= 2 alpha), so the row holds for the step
    actually taken, not only in continuous time. Default false. Read by ``core.problem.conn_rows`` (C-BOX, C-DET
    and F-C rows). docs/algorithms.md, "Safety rows"."""

    obstacle_filter_m: float = 1.0
    """Obstacles whose centre is farther than this from a robot's estimate get no row for that robot. m;
    default 1.0; > 0 and finite. Read by ``core.problem.obstacle_rows``. docs/algorithms.md, "Safety rows"."""

    obstacles: tuple[tuple[float, float], ...] = ()
    """The obstacle centres (x, y) a robot is configured with. m; default () (none); each a pair of finite numbers;
    set from the scenario's ``world.obstacles`` (``runtime.setup.control_config``). Read by
    ``core.problem.obstacle_rows`` and ``los_blocked``. docs/algorithms.md, "Safety rows" and "Line of
    sight"."""

    # ---------------------------------------------------------------- the graph and the tree
    graph: GraphReading = "measured-and-heard"
    """Which pairs are edges of the communication graph. ``measured-and-heard`` (default): measured distance
    <= r_comm_m AND the robots hear each other (the radio). ``measured``: measured distance <= r_comm_m only
    (the paper's section II); central methods only, since a dec-lct robot cannot keep an edge with a robot whose
    messages never reach it (``MethodSpec.for_method`` refuses it). One of ``GRAPH_READINGS``. Read by
    ``core.central`` and ``runtime.rowcheck``; recorded in summary.json (``runtime.run``). docs/algorithms.md,
    "The communication graph"."""

    los_radius_m: float = 0.0
    """Line of sight: a pair whose MEASURED segment passes closer than this to an obstacle centre (strictly:
    distance < los_radius_m; tangent is not blocked) is not eligible for the tree (its edge weight is +inf);
    its safety rows stay. m; default 0 (no line-of-sight rule); >= 0 and finite; set to the scenario's
    ``world.obstacle_radius_m`` when ``radio.los = true`` (``runtime.setup.control_config``). Read by
    ``core.problem.los_blocked`` (``edge_weights``, ``tree_eligible``). docs/algorithms.md, "Line of sight"."""

    # ---------------------------------------------------------------- baselines, fallback, estimator
    mccst_uncertain_safety: bool = False
    """The mccst baseline keeps the uncertainty-aware safety rows (S-LIN, O-LIN with z(sigma)); the run is then
    labelled mccst-uncertain, the method of that name (``method_label``). Default false: deterministic safety
    (z = 0). Read by ``MethodSpec.for_method`` and ``method_label``; ``runtime.reproduce`` runs both.
    docs/algorithms.md, "The MCCST baseline, both ways"."""

    slack_weight: float = 1e4
    """Cost W of the soft-slack fallback: when the rows are infeasible each barrier row gets a slack s_r >= 0 at
    cost W sum s_r^2 next to |u - u_nom|^2 (rows normalised, so s_r in m/s). Unitless; default 1e4; > 0 and
    finite. Read by ``core.qp.CentralQp`` (``core.central``, ``runtime.rowcheck``), ``core.ledger.SplitLedger``
    and the local QPs (``core.localqp.LocalQp`` in ``core.admm``). docs/algorithms.md, "Control bound and
    slack fallback"."""

    estimator: Estimator = "raw"
    """The position estimator of every robot: ``raw`` (the measurement and its covariance) or ``kalman`` (a
    Kalman filter on the executed velocity model, see ``actuation_cov``). Default ``raw``; ``raw`` or
    ``kalman``; ``swarm run --estimator`` overrides it. Read by ``core.estimator.make_estimator`` in
    ``core.agent`` and ``runtime.planner_node``. docs/algorithms.md, "One robot's step"."""

    actuation_cov: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    """The Kalman filter's process model: executed velocity = command + N(0, actuation_cov). (m/s)^2; default
    zero; a symmetric positive semidefinite 2x2 matrix; set from the scenario's ``noise.actuation_cov``
    (``runtime.setup.control_config``). Read by ``core.estimator.make_estimator`` (``core.agent``,
    ``runtime.planner_node``). docs/algorithms.md, "One robot's step"."""

    # ---------------------------------------------------------------- C-ADMM (dec-lct)
    admm_variant: AdmmVariant = "one-exchange"
    """``one-exchange``: one message round per C-ADMM iteration (own value, copies and copy duals in one
    packet); ``two-exchange``: two rounds (copies, then consensus). Default ``one-exchange``; one of the two.
    Read by ``core.admm.AdmmAgent``. docs/algorithms.md, "C-ADMM"."""

    admm_rho: float = 0.15
    """C-ADMM penalty rho on the disagreement between a robot's copy of a partner's control and the partner's
    own. Unitless (it weighs (m/s)^2 against the (m/s)^2 cost); default 0.15; > 0 and finite. Read by
    ``core.admm.AdmmAgent``; ``swarm bench admm`` measures the choice. docs/algorithms.md, "C-ADMM"."""

    admm_max_iter: int = 40
    """K, the C-ADMM iteration budget of a step (the propagated-streak early stop may end it sooner; also the
    window of the stall test, max(5, K/5)). Iterations; default 40; >= 1. Read by ``core.admm.AdmmAgent``;
    ``swarm bench admm --online`` sweeps it. docs/algorithms.md, "C-ADMM"."""

    admm_delta_mps: float = 0.005
    """Tightening delta of every pair row in the local QPs (the row's constant b becomes b - delta), so that a
    not fully converged pair still meets the untightened row. m/s (rows normalised); default 0.005; >= 0 and
    finite. Read by ``core.admm.AdmmAgent`` (``core.localqp.admm_constraints``). docs/algorithms.md, "C-ADMM"."""

    admm_eps_abs: float = 1e-4
    """Absolute tolerance of the local stopping test (primal and dual residuals <= sqrt(p) eps_abs + eps_rel
    |.|). m/s; default 1e-4; >= 0 and finite. Read by ``core.admm.AdmmAgent``. docs/algorithms.md, "C-ADMM"."""

    admm_eps_rel: float = 1e-3
    """Relative tolerance of the local stopping test, as ``admm_eps_abs``. Unitless; default 1e-3; >= 0 and
    finite. Read by ``core.admm.AdmmAgent``. docs/algorithms.md, "C-ADMM"."""

    admm_tau_max: int = 5
    """A coupled partner silent for more than this many iterations is half-split: every row shared with it
    becomes the robot's half (a_own^T u_i + b/2 >= 0) and its copy and duals are dropped. Iterations; default 5;
    >= 1. Read by ``core.admm.AdmmAgent``. docs/algorithms.md, "C-ADMM" and "Splitting the rows"."""

    admm_anchored: bool = True
    """Without the split ledger (``admm_certified`` off): apply the anchored split's answer (each pair row split
    at the anchors the two ends declared when they stopped) rather than the robot's own copy. Default true.
    Read by ``core.admm.AdmmAgent``. docs/algorithms.md, "Splitting a pair row"."""

    admm_certified: bool = True
    """Apply the command of the split ledger (``core.ledger``): every pair row's halves provably sum to the row,
    so the answer is certified whenever the robot's shares are feasible. Default true. Read by
    ``core.admm.AdmmAgent``. docs/algorithms.md, "The certified answer"."""

    admm_uncertified: UncertifiedAnswer = "iterate"
    """When the ledger's shares are infeasible (no certificate): ``iterate`` applies C-ADMM's own iterate,
    ``least-violating`` the slack solution over the robot's shares. Default ``iterate``; one of the two. Read
    by ``core.admm.AdmmAgent``. docs/algorithms.md, "The certified answer"."""

    admm_rescue: bool = False
    """Partners of a robot whose shares are infeasible offer it more than the target asks (up to 0.2 m/s more per
    row, ``core.ledger``). Default false (measured: it does not pay). Read by ``core.admm.AdmmAgent``.
    docs/algorithms.md, "The certified answer"."""

    admm_relaxation: float | None = None
    """Over-relaxation alpha of the dual and link updates. Unitless; default None: the per-variant default
    (``core.admm.DEFAULT_RELAXATION``, 1.8 / 1.5); otherwise strictly between 0 and 2 (1: no relaxation). Read
    by ``core.agent`` (passed to ``core.admm.AdmmAgent``). docs/algorithms.md, "C-ADMM"."""

    admm_warm_duals: bool = True
    """Warm-start C-ADMM's duals (and the ledger's splits) from the previous step, not only the values. Default
    true. Read by ``core.agent``. docs/algorithms.md, "C-ADMM"."""

    local_solver: LocalSolver = "daqp"
    """The QP solver of a robot's local problems: ``daqp`` (dense dual active set, exact) or ``osqp``. Default
    ``daqp``; one of the two. Read by ``core.admm.AdmmAgent`` (``core.localqp.LocalQp``). docs/algorithms.md,
    "C-ADMM"."""

    # ---------------------------------------------------------------- the step's message rounds (dec-lct)
    step_round_budget: int = 0
    """Message rounds a step may use in all (1 beacon + tree + C-ADMM, its final round included); when spent,
    each robot sends its deadline answer. Rounds; default 0 (no budget); 0 or >= 3 (the beacon, a tree round and
    the final C-ADMM round). Read by ``core.agent_state`` (``StepState.over_budget``).
    docs/algorithms.md, "The step budget"."""

    tree_round_budget: int = 60
    """The most Dec-LCT flooding rounds a step spends on the tree agreement; then the robot enforces the tree it
    has. Rounds; default 60; >= 1. Read by ``core.agent`` (``_tree_over``). docs/algorithms.md, "Dec-LCT
    agreement"."""

    tree_overlap: bool = False
    """Run the tree agreement inside the C-ADMM rounds (its messages ride in the C-ADMM packets): C-ADMM starts
    after the first tree round on the rows of the previous tree and switches to the agreed tree's rows when the
    agreement ends. Default false (the tree first): it saves 8 rounds a step but more robots answer uncertified
    (measured). Read by ``core.agent``. docs/algorithms.md, "Tree and C-ADMM in the same rounds"."""

    admm_after_rebase: int = 0
    """With ``tree_overlap``: C-ADMM iterations a robot runs at least after its rows changed, whatever the budget
    K (the changed connectivity rows start at the half split and need them). Iterations; default 0; >= 0. Read
    by ``core.agent`` (``_tree_settle``). docs/algorithms.md, "Tree and C-ADMM in the same rounds"."""

    beacon_copies: int = 2
    """Each beacon is sent this many times (independent losses; duplicates are ignored), so a lossy channel loses
    a beacon with probability p ** beacon_copies. Copies; default 2; >= 1. Read by ``core.agent`` and the
    shell's channel (``runtime.host``, ``runtime.channel``); recorded in summary.json (``runtime.run``).
    docs/algorithms.md, "One robot's step"."""

    silent_horizon_steps: int = 3
    """A robot heard within this many steps but missing from this step's beacon table is a silent neighbour, kept
    clear of alone. Steps; default 3; >= 1. Read by ``core.agent_rows`` (``static_bodies``).
    docs/algorithms.md, "One robot's step"."""

    def __post_init__(self) -> None:
        for name in ("sigma_s", "sigma_o", "sigma_c"):
            _prob(name, getattr(self, name))
        for name in ("gamma_s", "gamma_o", "gamma_c", "r_safe_m", "r_obs_m", "r_comm_m", "alpha_mps",
                     "gain", "dt_s", "obstacle_filter_m", "slack_weight", "admm_rho"):
            _pos(name, float(getattr(self, name)))
        for name in ("admm_delta_mps", "admm_eps_abs", "admm_eps_rel", "los_radius_m"):
            _pos(name, float(getattr(self, name)), zero_ok=True)
        if self.rows not in ROW_FAMILIES:
            raise ConfigError(f"rows: must be one of {', '.join(ROW_FAMILIES)}, got {self.rows!r}")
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
            raise ConfigError("gamma_s: gamma_s * dt_s must be <= 1 (a step may not carry the safety margin past "
                              f"zero), got {self.gamma_s * self.dt_s}")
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
        """Amount subtracted from each unnormalised C-BOX constant: dt (2 alpha)^2 (``discrete_margin``)."""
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
    """What a method changes in the per-step problem; built by ``for_method`` (docs/algorithms.md, "The
    experiment and metrics", and "The MCCST baseline, both ways")."""

    name: str
    """The method, one of ``METHODS`` (``for_method`` refuses any other). No default."""

    constrained: bool = True
    """False for ``nominal`` alone: each robot applies its u_nom (no rows, no tree, no messages).
    Default true. Read by ``core.central.CentralPlanner``."""

    conn_rows: RowFamily = "certified"
    """The row family the method builds (despite the name, the safety and obstacle rows follow it too:
    ``faithful`` gives F-S, F-O, F-C): ``ControlConfig.rows`` for the LCT methods, ``deterministic`` (C-DET
    connectivity rows) for the mccst methods. Default ``certified``; one of ``RowFamily``. Read by
    ``core.problem.conn_rows``, ``safety_rows`` and ``obstacle_rows``. docs/algorithms.md, "Safety rows"."""

    tree: Literal["lct", "fixed-lct", "fixed-graph"] = "lct"
    """Which connectivity edges are enforced: ``lct`` the tree chosen anew every step (centrally, or by the Dec-LCT
    agreement), ``fixed-lct`` the first step's tree kept, ``fixed-graph`` every eligible edge of the first step's
    graph kept. Default ``lct``; one of the three. Read by ``core.central`` (``select_tree``).
    docs/algorithms.md, "The least-constraining tree"."""

    safety_z: bool = True
    """The certified and deterministic safety and obstacle rows (S-LIN, O-LIN) include the uncertainty term
    z(sigma) s; false for ``mccst`` (deterministic safety, z = 0) unless ``ControlConfig.mccst_uncertain_safety``.
    Default true. Read by ``core.problem.safety_rows`` and ``obstacle_rows``. docs/algorithms.md, "The MCCST
    baseline, both ways"."""

    decentralized: bool = False
    """True for ``dec-lct`` alone: the agents solve the step (Dec-LCT agreement and C-ADMM); the central planner
    refuses such a spec. Default false. Read by ``core.central.CentralPlanner`` and ``core.agent.AgentCore`` (which
    refuses any other spec)."""

    notes: tuple[str, ...] = field(default_factory=tuple)
    """Free-text remarks on the method. Default empty; ``for_method`` sets none and nothing reads them."""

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
