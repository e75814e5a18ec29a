"""A step's diagnostics as typed records, and their wire form (docs/wire.md, "cmd"; docs/algorithms.md,
"One robot's step").

:class:`StepDiag` is what an :class:`~agent.AgentCore` reports with its command: how C-ADMM, the tree and the
rounds went, how the answer was obtained, what the robot knew, and its estimate (:class:`EstimateDiag`). The
wire carries a flat ``dict[str, float]`` (``Command.diag``), which :meth:`StepDiag.to_wire` builds: the same
keys in the same order as ever, flags as 0/1, and the C-ADMM status as its code (:data:`STATUS_CODE`), so
recordings and ``summary.json`` read as before. The shell adds its own keys (timings, counters) to that dict.
Kept out: what the sim makes of the keys (``sim_server``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .admm_types import AdmmStatus, Applied

__all__ = ["STATUS_CODE", "EstimateDiag", "StepDiag", "estimate_diag"]

F = NDArray[np.float64]

STATUS_CODE: dict[AdmmStatus, int] = {"converged": 0, "max_iter": 1, "stalled": 2, "local_infeasible": 3}
"""The wire code of each C-ADMM status (``admm_status`` in a command's diag; docs/wire.md, "cmd")."""


@dataclass(frozen=True)
class EstimateDiag:
    """The estimate a command reports, so the sim can grade the estimator (NEES) against truth: position (m)
    and covariance entries (m²)."""

    x: float
    y: float
    cxx: float
    cxy: float
    cyy: float

    @classmethod
    def of(cls, x_hat: F, cov: F) -> EstimateDiag:
        return cls(float(x_hat[0]), float(x_hat[1]), float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1]))

    def as_dict(self) -> dict[str, float]:
        return {"est_x": self.x, "est_y": self.y, "est_cxx": self.cxx, "est_cxy": self.cxy, "est_cyy": self.cyy}


def estimate_diag(x_hat: F, cov: F) -> dict[str, float]:
    """The wire form of :class:`EstimateDiag` (the central planner reports it for every robot)."""
    return EstimateDiag.of(x_hat, cov).as_dict()


@dataclass(frozen=True)
class StepDiag:
    """One robot's step as its command reports it (counts are of this step unless said otherwise)."""

    admm_iterations: int
    """Local C-ADMM solves."""
    admm_rounds: int
    """C-ADMM message rounds."""
    admm_residual: float
    """The last local primal residual (m/s)."""
    admm_status: AdmmStatus
    tree_rounds: int
    """Dec-LCT rounds run (inside the C-ADMM rounds too, with the tree overlapped)."""
    tree_rebased: int
    """Times C-ADMM went on over new rows because the overlapped agreement ended on another tree."""
    gifts_rejected: int
    """Partners' gifts the ledger could not attribute (the two ends held different rows for the link)."""
    step_rounds: int
    """Message rounds of the whole step: the beacon, the tree rounds before C-ADMM, C-ADMM's."""
    tree_fallback: bool
    """The agreement did not end on a valid tree: the previous tree's incident edges were kept."""
    tree_edges_incident: int
    """Enforced tree edges at this robot."""
    half_split_partners: int
    """Neighbours held on the half split: one-sided ones, and partners half-split during C-ADMM."""
    static_bodies: int
    """Dead robots kept clear of alone."""
    silent_neighbours: int
    """Robots heard recently but not this step, kept clear of alone."""
    applied: Applied
    """How the command was obtained (certified, uncertified, anchored, own copy, zero)."""
    deadline_answer: bool
    """The step's budget ran out: the answer from the shares held."""
    timeouts: int
    """Round deadlines that fired."""
    rounds_closed_by_shell: int
    bad_measurements: int
    """Unusable measurements so far (cumulative)."""
    stale_dropped: int
    """Messages of earlier steps dropped so far (cumulative)."""
    estimate: EstimateDiag

    @property
    def anchored(self) -> bool:
        return self.applied == "anchored"

    @property
    def certified(self) -> bool:
        return self.applied == "certified"

    @property
    def uncertified(self) -> bool:
        return self.applied == "uncertified"

    @property
    def infeasible(self) -> bool:
        return self.admm_status == "local_infeasible"

    def to_wire(self) -> dict[str, float]:
        """The wire's ``diag``: every key a float, in the order the sim and recordings have always had."""
        return {
            "admm_iterations": float(self.admm_iterations),
            "admm_rounds": float(self.admm_rounds),
            "admm_residual": float(self.admm_residual),
            "admm_status": float(STATUS_CODE[self.admm_status]),
            "tree_rounds": float(self.tree_rounds),
            "tree_rebased": float(self.tree_rebased),
            "gifts_rejected": float(self.gifts_rejected),
            "step_rounds": float(self.step_rounds),
            "tree_fallback": float(self.tree_fallback),
            "tree_edges_incident": float(self.tree_edges_incident),
            "half_split_partners": float(self.half_split_partners),
            "static_bodies": float(self.static_bodies),
            "silent_neighbours": float(self.silent_neighbours),
            "anchored": float(self.anchored),
            "certified": float(self.certified),
            "uncertified": float(self.uncertified),
            "deadline_answer": float(self.deadline_answer),
            "infeasible": float(self.infeasible),
            "timeouts": float(self.timeouts),
            "rounds_closed_by_shell": float(self.rounds_closed_by_shell),
            "bad_measurements": float(self.bad_measurements),
            "stale_dropped": float(self.stale_dropped),
            **self.estimate.as_dict(),
        }
