"""The plain data C-ADMM's agents exchange and return (docs/algorithms.md, "C-ADMM"): packets, results, warm
starts.

Split out of :mod:`admm` (which re-exports every name) so that the state machine reads on its own. Kept out:
the iteration (:mod:`admm`), the wire mapping (:mod:`swarm_agents.runtime.wire`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .dmst import TreeRound
from .localqp import LocalStatus

__all__ = ["AdmmPacket", "AdmmProtocolError", "AdmmResult", "AdmmStatus", "AdmmWarm", "Applied", "Phase",
           "StopReason"]

F = NDArray[np.float64]
Phase = Literal["exchange", "copies", "consensus", "final"]
AdmmStatus = Literal["converged", "max_iter", "stalled", "local_infeasible"]
Applied = Literal["certified", "uncertified", "anchored", "own_copy", "zero"]
StopReason = Literal["streak", "max_iter", "partner", "isolated", "deadline"]

_STATUS_RANK: dict[AdmmStatus, int] = {"converged": 0, "max_iter": 1, "stalled": 2, "local_infeasible": 3}


class AdmmProtocolError(RuntimeError):
    """The caller drove the agent illegally (on_round before start or after finishing, a future packet)."""


@dataclass(frozen=True, eq=False)
class AdmmPacket:
    """One robot's message of one round (plain fields; the runtime maps it to the wire).

    phase ``exchange`` (one-exchange): own = u_i^(i), copies = {j: u_j^(i)}, duals = {j: lambda_{i,j}}.
    phase ``copies`` (two-exchange message A): own = u_i^(i), copies = {j: u_j^(i) + w_{i,j}}.
    phase ``consensus`` (two-exchange message B): own = z_i, copies empty.
    phase ``final`` (done=True): own = the sender's anchor for itself, copies = {j: its anchor for j}.
    A coupled partner missing from ``copies`` (non-consensus phases) means the sender half-split that link.
    ``duals`` may be left empty: the owner then falls back to accumulating its own link term (plain 6.7,
    exact under perfect delivery but drifting under one-sided loss). ``gifts[j]`` (one entry per pair row
    shared with j, in row order) is the slack the sender has given j so far, cumulative (:mod:`ledger`);
    ``short``: the sender's shares are infeasible, partners give it what they can afford. ``tree``: the
    sender's Dec-LCT message of the same message round, when the tree agreement overlaps C-ADMM
    (``ControlConfig.tree_overlap``; the runtime fills it, C-ADMM itself neither reads nor writes it).
    """

    sender: int
    round: int
    iteration: int
    phase: Phase
    own: F
    copies: Mapping[int, F]
    streak: int
    done: bool
    duals: Mapping[int, F] = dataclasses.field(default_factory=dict)
    gifts: Mapping[int, F] = dataclasses.field(default_factory=dict)
    short: bool = False
    tree: TreeRound | None = None


@dataclass(frozen=True, eq=False)
class AdmmResult:
    """Robot rid's outcome: the control to apply u (2,) and how it was obtained.

    own_history (k,2): u_i^(i) after each local solve; residual_history (k,): the copy-side local primal
    residual after each iteration (its squares summed over robots give the global r^k of 6.4 / 6.7).
    """

    rid: int
    u: F
    iterations: int
    rounds: int
    primal_residual_local: float
    status: AdmmStatus
    stop_reason: StopReason
    applied: Applied
    anchored: bool
    half_split_partners: tuple[int, ...]
    local_status: LocalStatus
    own_history: F
    residual_history: F
    warm: AdmmWarm
    interrupted: bool = False


@dataclass(frozen=True, eq=False)
class AdmmWarm:
    """One robot's carry-over between control steps (init of 6.3 / 6.7, plus the duals).

    values: id -> (2,) initial own control and copies (one-exchange) or z (two-exchange).
    copy_duals: partner p -> lambda_{i,p} (one-exchange) or w_{i,p} (two-exchange).
    own_duals: partner p -> mu_{ip}, the owner-side link term (one-exchange), or {rid: w_{i,i}} (two-exchange).
    Ids absent from the dual maps start at 0 (new links). Duals carry over only at the same rho and
    variant. In one-exchange the owner re-derives mu_{ip} from the holder's first packet, so stale warm
    duals cannot break sum_i lambda_{i,v} = 0 (see the module docstring).
    """

    values: Mapping[int, F]
    copy_duals: Mapping[int, F] = dataclasses.field(default_factory=dict)
    own_duals: Mapping[int, F] = dataclasses.field(default_factory=dict)
    splits: Mapping[int, tuple[tuple[int, ...], F]] = dataclasses.field(default_factory=dict)
    """partner -> (row kinds, net slack received minus given per row): the ledger's split (:mod:`ledger`)."""
