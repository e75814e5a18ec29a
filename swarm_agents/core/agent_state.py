"""One step of an :class:`~agent.AgentCore`: what lives for the whole step, and one state type per phase
(docs/algorithms.md, "One robot's step").

The state design. A step is a :class:`StepState`; its ``phase`` is one of :class:`IdlePhase`,
:class:`BeaconPhase`, :class:`TreePhase`, :class:`AdmmPhase`, :class:`DonePhase`, and each carries exactly what
that phase guarantees (the estimate from the beacon on, the tree protocol from the tree on, the C-ADMM agent and
its rows in C-ADMM), so nothing is an Optional held together by asserts. :meth:`StepState.enter` is the only
place the phase changes, and it refuses a move :data:`TRANSITIONS` does not list::

    idle --(estimate)--> beacon --(round closed)--> tree --(agreement over, or its first round
      |                                                     with the tree overlapped)--> admm --> done
      +--(no usable measurement and no earlier estimate)--> done

What the step counts whatever the phase (deadlines, the shell's closes, tree rounds, which also run inside the
C-ADMM rounds when overlapped) and what may arrive in any phase (beacons, round closes, final packets) stay on
:class:`StepState`. Kept out: how a phase runs (:mod:`agent`), what its rows are built from (:mod:`agent_rows`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from .admm import AdmmAgent
from .admm_types import AdmmPacket
from .agent_events import BeaconIn, ObsIn, RoundPhase
from .dmst import TreeProtocol
from .tree import Edge

__all__ = ["TRANSITIONS", "AdmmPhase", "BeaconPhase", "DonePhase", "IdlePhase", "Own", "Phase", "PhaseState",
           "RowsBase", "StepState", "TreePhase"]

F = NDArray[np.float64]
Phase = Literal["idle", "beacon", "tree", "admm", "done"]


@dataclass(frozen=True)
class Own:
    """The robot's own estimate (x_hat, cov) and nominal control u_nom of the step, fixed once its measurement
    is in."""

    x_hat: F
    cov: F
    u_nom: F


@dataclass(frozen=True)
class RowsBase:
    """What a step's rows are built from besides the tree: fixed when C-ADMM starts, so the rows rebuilt when
    the overlapped agreement ends differ from the first ones only in the tree's connectivity rows."""

    x: F
    c: F
    u: F
    mutual: tuple[int, ...]
    one_sided: tuple[int, ...]
    bodies: dict[int, tuple[F, F, float]]


@dataclass(frozen=True)
class IdlePhase:
    """The step's measurement is in; nothing is computed yet."""

    name: ClassVar[Phase] = "idle"


@dataclass(frozen=True)
class BeaconPhase:
    """The beacon is out; the neighbour table fills until the beacon round closes."""

    name: ClassVar[Phase] = "beacon"
    own: Own


@dataclass(frozen=True)
class TreePhase:
    """The Dec-LCT agreement's rounds (``proto``) over the neighbour table."""

    name: ClassVar[Phase] = "tree"
    own: Own
    proto: TreeProtocol
    silent: dict[int, int] = field(default_factory=dict)
    """Per neighbour still waited for: the tree rounds in a row that ended without a message of it."""


@dataclass(eq=False)
class AdmmPhase:
    """C-ADMM (``agent``) over the rows of ``enforced`` and ``base``; with ``tree_live`` the tree agreement
    (``proto``) still runs inside the C-ADMM rounds."""

    name: ClassVar[Phase] = "admm"
    own: Own
    proto: TreeProtocol
    agent: AdmmAgent
    base: RowsBase
    enforced: tuple[Edge, ...]
    pre_rounds: int
    """Message rounds before C-ADMM's first (the beacon's excluded)."""
    tree_live: bool
    """The tree agreement runs inside the C-ADMM rounds (``ControlConfig.tree_overlap``) and has not ended."""
    half_split: int
    """Neighbours that did not list us back: held on the half split."""
    static_bodies: int
    silent: int
    round: int = 0
    """The C-ADMM round the robot is in."""
    needed: frozenset[int] | None = None
    """The partners whose packet of ``round`` it waits for (None: to be worked out again)."""
    tree_round_taken: int = -1
    """(Overlapped tree) the C-ADMM round whose tree messages were absorbed last."""
    rebased: int = 0
    """Times the rows changed to the agreed tree's (:meth:`AdmmAgent.rebase`)."""

    def with_tree(self, pkt: AdmmPacket) -> AdmmPacket:
        """``pkt`` with this round's tree message, while the agreement runs inside the C-ADMM rounds."""
        if not self.tree_live or pkt.done:
            return pkt
        return dataclasses.replace(pkt, tree=self.proto.outgoing())

    def through(self, tree_left: Mapping[int, int]) -> set[int]:
        """Senders known, from their packets of rounds up to the current one, to send no more tree messages
        (``tree_left``: :attr:`StepState.tree_left`). Only those rounds count: a sender that runs ahead of us
        must not change what this round waits for, or the outcome would depend on arrival times (lockstep runs
        must equal over Zenoh and in memory)."""
        r = self.round
        return {j for j, first in tree_left.items() if first <= r}

    def tree_needed(self, tree_left: Mapping[int, int], lost: Collection[int]) -> frozenset[int]:
        """Senders whose message of the current round the overlapped tree agreement still waits for."""
        if not self.tree_live:
            return frozenset()
        through = self.through(tree_left)
        return frozenset(j for j in self.proto.waiting_for() if j not in lost and j not in through)


@dataclass(frozen=True)
class DonePhase:
    """The step is over. ``after``: the C-ADMM phase that ended it (the command went out; its protocol and agent
    still tell which late messages cannot matter, :meth:`AgentCore.ignores`), or None (no usable measurement
    and no earlier estimate: no command)."""

    name: ClassVar[Phase] = "done"
    after: AdmmPhase | None = None


PhaseState = IdlePhase | BeaconPhase | TreePhase | AdmmPhase | DonePhase

TRANSITIONS: dict[type[PhaseState], tuple[type[PhaseState], ...]] = {
    IdlePhase: (BeaconPhase, DonePhase),
    BeaconPhase: (TreePhase,),
    TreePhase: (AdmmPhase,),
    AdmmPhase: (DonePhase,),
    DonePhase: (),
}
"""Every phase change a step may make (a new observation starts a new step instead)."""


class PhaseError(RuntimeError):
    """A phase change :data:`TRANSITIONS` does not allow (a bug in the core, never an input's fault)."""


@dataclass(eq=False)
class StepState:
    """One control step of one robot."""

    step: int
    obs: ObsIn
    round_budget: int = 0
    """``ControlConfig.step_round_budget``: message rounds the step may use (0: no budget)."""
    deadline_ns: int = 0
    """The current round's deadline (the slot clock)."""
    budget_ns: int | None = None
    """Real-time end of the step's budget (``AgentTiming.step_budget_ns``; None: no budget)."""
    out_of_budget: bool = False
    beacons: dict[int, BeaconIn] = field(default_factory=dict)
    """The neighbour table: this step's beacons that arrived before the beacon round closed."""
    closed: set[tuple[RoundPhase, int]] = field(default_factory=set)
    tree_left: dict[int, int] = field(default_factory=dict)
    """Sender -> first round of a C-ADMM packet of its without a tree message (overlapped tree)."""
    finals: dict[int, AdmmPacket] = field(default_factory=dict)
    """C-ADMM final packets received, by sender."""
    tree_rounds: int = 0
    timeouts: int = 0
    shell_closes: int = 0
    lossy_closes: int = 0
    _phase: PhaseState = field(default_factory=IdlePhase, init=False)

    @property
    def phase(self) -> PhaseState:
        return self._phase

    def over_budget(self, now_ns: int, rounds: int) -> bool:
        """The step's budget is spent: stopping now would use ``rounds`` message rounds in all (the final C-ADMM
        packet included) and that reaches the round budget (lockstep), or the real-time budget passed. Once
        spent it stays spent for the step."""
        if not self.out_of_budget:
            r = self.round_budget
            self.out_of_budget = (r > 0 and rounds >= r) or (self.budget_ns is not None and now_ns >= self.budget_ns)
        return self.out_of_budget

    def expired(self, now_ns: int) -> bool:
        """The round's deadline passed (counted in ``timeouts``)."""
        if now_ns >= self.deadline_ns:
            self.timeouts += 1
            return True
        return False

    def shell_closed(self, phase: RoundPhase, rnd: int) -> bool:
        """The shell closed round ``rnd`` of ``phase`` (counted)."""
        if (phase, rnd) in self.closed:
            self.shell_closes += 1
            if phase != "beacon":  # in lockstep the shell closes every beacon round; a tree or C-ADMM close
                self.lossy_closes += 1  # means something the robot waited for will not come
            return True
        return False

    def enter(self, phase: PhaseState) -> None:
        """Move to ``phase``: the one place the phase changes."""
        if type(phase) not in TRANSITIONS[type(self._phase)]:
            raise PhaseError(f"step {self.step}: no move from {self._phase.name} to {phase.name}")
        self._phase = phase
