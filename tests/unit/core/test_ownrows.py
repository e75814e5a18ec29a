"""Rows a robot holds on its own control (swarm_agents.core.ownrows) against the central pair rows.

References: the pair row of the central QP (problem.build_rows over both robots), evaluated with numpy at random
controls, and plane geometry for the stand-in position.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from sim_server.scenario import load_scenario
from swarm_agents.core import ownrows, problem
from swarm_agents.core.config import MethodSpec
from swarm_agents.runtime.setup import control_config

CFG = dataclasses.replace(control_config(load_scenario("paper48")), obstacles=())
SPEC = MethodSpec.for_method("dec-lct", CFG)
COV = np.diag([0.003, 0.004])
coord = st.floats(-1.0, 1.0, allow_nan=False)


def _empty(x: np.ndarray, c: np.ndarray, rid: int) -> problem.RowSet:
    return problem.build_rows(CFG, SPEC, x, c, [], [], robots=[rid])


def _pair(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    x = rng.uniform(-0.3, 0.3, (3, 2))
    x[1] = x[0] + rng.uniform(0.1, 0.4) * np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a)])
    c = np.stack([COV * rng.uniform(0.2, 1.5) for _ in range(3)])
    return x, c


def _instance(seed: int) -> tuple[np.ndarray, np.ndarray, problem.RowSet, np.ndarray]:
    """Estimates of robots 0 and 1 (and a bystander 2), their central pair row, random controls."""
    rng = np.random.default_rng(seed)
    x, c = _pair(rng)
    return x, c, problem.build_rows(CFG, SPEC, x, c, [(0, 1)], [], robots=[]), rng.uniform(-0.5, 0.5, (3, 2))


@given(st.integers(0, 2**32 - 1))
def test_half_split_rows_of_both_robots_sum_to_the_central_pair_row(seed: int) -> None:
    x, c, central, u = _instance(seed)
    pair_value = central.residuals(u)[0]
    assert pair_value.shape == (1,)
    own = []
    for rid, other in ((0, 1), (1, 0)):
        rows = ownrows.with_own_share(CFG, SPEC, rid, _empty(x, c, rid), x, c, [other], theta=0.5)
        assert rows.n_pair_rows == 0 and list(rows.si) == [rid]
        own.append(rows.residuals(u)[1][0])
    assert np.isclose(own[0] + own[1], pair_value[0], rtol=0, atol=1e-12)


@given(st.integers(0, 2**32 - 1))
def test_a_full_share_row_is_the_pair_row_with_the_other_robot_standing_still(seed: int) -> None:
    x, c, central, u = _instance(seed)
    u_still = u.copy()
    u_still[1] = 0.0
    rows = ownrows.with_own_share(CFG, SPEC, 0, _empty(x, c, 0), x, c, [1], theta=1.0)
    assert np.isclose(rows.residuals(u)[1][0], central.residuals(u_still)[0][0], rtol=0, atol=1e-12)


@given(coord, coord, coord, coord, st.floats(0.0, 2.0))
def test_stand_in_moves_along_the_line_towards_us_by_the_shift_or_half_the_distance(
        mx: float, my: float, lx: float, ly: float, shift: float) -> None:
    me, last = np.array([mx, my]), np.array([lx, ly])
    p = ownrows.stand_in(me, last, shift)
    dist = float(np.hypot(*(me - last)))
    moved = float(np.hypot(*(p - last)))
    assert np.isclose(moved, min(shift, dist / 2), rtol=0, atol=1e-12)
    # on the segment from last to me: the two pieces add up to the whole
    assert np.isclose(moved + float(np.hypot(*(me - p))), dist, rtol=0, atol=1e-12)


def test_with_bodies_places_each_body_at_its_stand_in_and_keeps_the_rows_before() -> None:
    rng = np.random.default_rng(7)
    x, c = _pair(rng)
    base = ownrows.with_own_share(CFG, SPEC, 0, _empty(x, c, 0), x, c, [2], theta=0.5)
    rows = ownrows.with_bodies(CFG, SPEC, 0, 3, base, x[0], c[0], {1: (x[1], c[1], 0.05)})
    x_ref = x.copy()
    x_ref[1] = ownrows.stand_in(x[0], x[1], 0.05)
    ref = ownrows.with_own_share(CFG, SPEC, 0, base, x_ref, c, [1], theta=1.0)
    for f in ("si", "sa", "sb"):
        np.testing.assert_array_equal(getattr(rows, f), getattr(ref, f))
    assert len(rows.sb) == len(base.sb) + 1
    assert ownrows.with_bodies(CFG, SPEC, 0, 3, base, x[0], c[0], {}) is base
