"""What a robot knows at the start of C-ADMM, as arrays and rows (docs/algorithms.md, "One robot's step" and
"Rows on a robot's own control"; what a robot may know: docs/architecture.md, "What a robot knows").

Pure functions of the robot's id, its config, this step's neighbour table (the beacons that arrived before the
beacon round closed), the last beacon heard of every robot, and the robots lost by liveliness:
swarm-indexed arrays of estimates, covariances and nominal controls (NaN where unknown); the stale tree
partners at their inflated last beacon; the robots it keeps clear of alone (dead ones, silent neighbours); and
the step's :class:`~localqp.LocalProblem` for a given set of enforced tree edges. Kept out: the row families
themselves (:mod:`problem`, :mod:`ownrows`), when the rows are built (:mod:`agent`).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping

import numpy as np
from numpy.typing import NDArray

from . import ownrows, problem
from .agent_events import BeaconIn
from .agent_state import Own, RowsBase
from .config import ControlConfig, MethodSpec
from .localqp import LocalProblem
from .tree import Edge, canonical

__all__ = ["arrays", "local_problem", "stale_partners", "static_bodies", "with_stale"]

F = NDArray[np.float64]
Bodies = dict[int, tuple[F, F, float]]


def arrays(n: int, rid: int, own: Own, beacons: Mapping[int, BeaconIn]) -> tuple[F, F, F]:
    """Swarm-indexed arrays holding what this robot knows (own estimate and neighbours' beacons)."""
    x = np.full((n, 2), np.nan)
    c = np.full((n, 2, 2), np.nan)
    u = np.full((n, 2), np.nan)
    x[rid], c[rid], u[rid] = own.x_hat, own.cov, own.u_nom
    for j, b in beacons.items():
        x[j], c[j], u[j] = b.x_hat, b.cov, b.u_nom
    return x, c, u


def stale_partners(rid: int, prev_tree: tuple[Edge, ...], lost: Collection[int], beacons: Mapping[int, BeaconIn],
                   last_beacons: Mapping[int, BeaconIn]) -> dict[int, BeaconIn]:
    """Live previous-tree partners whose beacon did not arrive this step: their last beacon (docs/architecture.md,
    "What a robot knows": keep the edge's rows at the last received values, inflated by the possible motion)."""
    prev = {e[0] if e[1] == rid else e[1] for e in prev_tree if rid in e}
    return {j: last_beacons[j] for j in sorted(prev - set(lost)) if j not in beacons and j in last_beacons}


def with_stale(cfg: ControlConfig, own: Own, step: int, stale: Mapping[int, BeaconIn], x: F, c: F, u: F) -> None:
    """Put the stale partners into the arrays, each moved towards us by the motion it may have made since."""
    for j, b in stale.items():
        d = b.x_hat - own.x_hat
        nrm = float(np.hypot(d[0], d[1]))
        grow = cfg.alpha_mps * cfg.dt_s * (step - b.step)
        x[j] = b.x_hat + (d / nrm * grow if nrm > 0 else 0.0)
        c[j], u[j] = b.cov, b.u_nom


def _dead_bodies(cfg: ControlConfig, rid: int, own: Own, last_beacons: Mapping[int, BeaconIn],
                 lost: Collection[int]) -> dict[int, BeaconIn]:
    """Robots lost by liveliness whose last beacon puts them within R_c: a dead robot stays where it
    stopped, so it is a static body to keep clear of."""
    out: dict[int, BeaconIn] = {}
    for j, b in sorted(last_beacons.items()):
        if j == rid or j not in lost:
            continue
        d = b.x_hat - own.x_hat
        if float(np.hypot(d[0], d[1])) <= cfg.r_comm_m + cfg.alpha_mps * cfg.dt_s:
            out[j] = b
    return out


def _silent_neighbours(cfg: ControlConfig, rid: int, step: int, own: Own, beacons: Mapping[int, BeaconIn],
                       last_beacons: Mapping[int, BeaconIn], lost: Collection[int]) -> dict[int, BeaconIn]:
    """Robots heard recently (a beacon of the last ``cfg.silent_horizon_steps`` steps, or one of this step
    that came after the beacon round closed) but not in this step's table, not lost, and close enough
    that they could reach us: their beacon was lost, or they left range; a robot cannot tell which. They
    may not have heard us either, so no safety row couples us this step: we keep clear of them alone."""
    out: dict[int, BeaconIn] = {}
    step_m = cfg.alpha_mps * cfg.dt_s
    for j, b in sorted(last_beacons.items()):
        if j == rid or j in beacons or j in lost or step - b.step > cfg.silent_horizon_steps:
            continue
        d = b.x_hat - own.x_hat
        # both may have moved towards each other since that beacon
        if float(np.hypot(d[0], d[1])) <= cfg.r_comm_m + 2.0 * step_m * (step - b.step + 1):
            out[j] = b
    return out


def static_bodies(cfg: ControlConfig, rid: int, step: int, own: Own, beacons: Mapping[int, BeaconIn],
                  last_beacons: Mapping[int, BeaconIn], lost: Collection[int]) -> tuple[Bodies, int, int]:
    """The robots we keep clear of alone this step (theta = 1, 3.5): id -> (estimate, covariance, how far it
    may have moved towards us), for ``ownrows.with_bodies``; and how many are dead and how many silent.

    A dead robot: its last beacon's estimate moved towards us by one step of motion (it applied one more
    command before the sim froze it), with that beacon's covariance. A silent live neighbour: its last beacon's
    estimate moved towards us by the motion it may have made since then and during this step (alpha * dt per
    step), its control taken as zero; at most half the distance, so the row stays a separation row."""
    dead = _dead_bodies(cfg, rid, own, last_beacons, lost)
    silent = _silent_neighbours(cfg, rid, step, own, beacons, last_beacons, lost)
    step_m = cfg.alpha_mps * cfg.dt_s
    moved = {j: (b.x_hat, b.cov, step_m) for j, b in dead.items()}
    moved.update({j: (b.x_hat, b.cov, step_m * (step - b.step + 1)) for j, b in silent.items()})
    return moved, len(dead), len(silent)


def local_problem(cfg: ControlConfig, spec: MethodSpec, rid: int, n: int, lost: Collection[int], own: Own,
                  base: RowsBase, enforced: tuple[Edge, ...]) -> LocalProblem:
    """The robot's rows for this step with ``enforced`` as its tree edges (everything else from ``base``):
    S-LIN with the mutual neighbours, C-BOX with the live tree partners it knows, the half split with the
    one-sided neighbours (3.5), rows on its own control for the static bodies."""
    b = base
    tree_partners = [e[0] if e[1] == rid else e[1] for e in enforced]
    tree_partners = [j for j in tree_partners if not np.isnan(b.x[j, 0]) and j not in lost]
    conn = [canonical(rid, j) for j in sorted(tree_partners)]
    safety = [canonical(rid, j) for j in sorted(b.mutual)]
    rows = problem.build_rows(cfg, spec, b.x, b.c, safety, conn, robots=[rid], u_nom=b.u)
    # neighbours that did not hear us: their safety rows enter as our half of the split (3.5)
    rows = ownrows.with_own_share(cfg, spec, rid, rows, b.x, b.c, sorted(b.one_sided), theta=0.5)
    if b.bodies:
        rows = ownrows.with_bodies(cfg, spec, rid, n, rows, own.x_hat, own.cov, b.bodies)
    return LocalProblem.from_rows(rid, rows, own.u_nom)
