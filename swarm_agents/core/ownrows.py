"""Safety rows a robot holds on its own control alone, for neighbours it cannot couple with (docs/algorithms.md,
"Rows on a robot's own control").

C-ADMM couples a robot with a neighbour through a pair row on both controls, which needs both to have heard
each other this step. Where that fails the robot takes a share ``theta`` of the pair row on its own control:

* ``theta = 1/2`` (the half split) with a neighbour that did not list us back: it holds the other half;
* ``theta = 1`` with a robot that will not answer: a dead robot (the sim keeps it where it stopped) or a live
  neighbour whose beacon of the step was lost (it may not have heard us either). Such a robot enters at a
  *stand-in* position: its last beacon's estimate moved towards us by the motion it may have made since,
  at most half the distance so that the row stays a separation row, with that beacon's covariance.

Pure functions of arrays; :class:`~swarm_agents.core.agent.AgentCore` decides who is in which set.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from . import barrier, problem
from .config import ControlConfig, MethodSpec
from .tree import canonical

F = NDArray[np.float64]


def with_own_share(cfg: ControlConfig, spec: MethodSpec, rid: int, rows: problem.RowSet, x: F, c: F,
                   others: Sequence[int], theta: float) -> problem.RowSet:
    """``rows`` plus robot ``rid``'s share ``theta`` of its safety row with each robot of ``others``, as single
    rows on its own control. ``x`` (n, 2) and ``c`` (n, 2, 2) hold the estimates the rows are built from."""
    if not others:
        return rows
    pairs = [canonical(rid, j) for j in others]
    pi, _, ai, aj, b, _ = problem.build_pair_rows(cfg, spec, x, c, pairs, [])
    own_a = np.where((pi == rid)[:, None], ai, aj)
    (a_own, b_own), _ = barrier.half_split(own_a, own_a, b, theta=theta)
    return problem.RowSet(rows.pi, rows.pj, rows.ai, rows.aj, rows.b, rows.kind,
                          np.concatenate([rows.si, np.full(len(pairs), rid, np.int64)]),
                          np.concatenate([rows.sa, a_own]), np.concatenate([rows.sb, b_own]))


def stand_in(me: F, last: F, shift_m: float) -> F:
    """Where a robot last estimated at ``last`` may be now, seen from ``me``: ``last`` moved towards ``me`` by
    ``shift_m``, at most half the distance (a robot on top of us stays where it was)."""
    d = me - last
    nrm = float(np.hypot(d[0], d[1]))
    if nrm == 0.0:
        return np.array(last, dtype=np.float64)
    return np.asarray(last + d / nrm * min(shift_m, 0.5 * nrm), dtype=np.float64)


def with_bodies(cfg: ControlConfig, spec: MethodSpec, rid: int, n: int, rows: problem.RowSet, me: F, me_cov: F,
                bodies: Mapping[int, tuple[F, F, float]]) -> problem.RowSet:
    """``rows`` plus a full-share (theta = 1) safety row with each body: robot -> (last estimate, its
    covariance, motion towards us since), placed at its :func:`stand_in` position."""
    if not bodies:
        return rows
    x = np.full((n, 2), np.nan)
    c = np.full((n, 2, 2), np.nan)
    x[rid], c[rid] = me, me_cov
    for j, (last, cov, shift) in bodies.items():
        x[j], c[j] = stand_in(me, last, shift), cov
    return with_own_share(cfg, spec, rid, rows, x, c, sorted(bodies), theta=1.0)
