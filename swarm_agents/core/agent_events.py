"""What goes into an :class:`~agent.AgentCore` and what comes out: events, effects, and the shell's timing
(docs/algorithms.md, "One robot's step"; what a robot may know: docs/architecture.md, "What a robot knows").

Events are exactly what a real robot has: its own measurement (:class:`ObsIn`), the messages that reached it
(:class:`BeaconIn`, :class:`TreeIn`, :class:`AdmmIn`), liveliness (:class:`PeerLost`, :class:`PeerFound`), the
shell's round closes (:class:`RoundClosed`) and its clock (:class:`Tick`). Effects are what the shell does for
the core: publish a message (:class:`PublishBeacon`, :class:`PublishTree`, :class:`PublishAdmm`, each with the
body of its kind), send the step's command (:class:`SendCommand`, with its :class:`~agent_diag.StepDiag`), and
wake the core at a deadline (:class:`WakeAt`). All are plain frozen values; :mod:`agent` re-exports every
name. Kept out: the wire mapping (:mod:`swarm_agents.runtime.wire`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from .admm_types import AdmmPacket
from .agent_diag import StepDiag
from .dmst import TreeRound
from .tree import Edge

__all__ = ["AdmmIn", "AgentTiming", "Awaiting", "BeaconIn", "BeaconOut", "Effect", "Event", "ObsIn", "PeerFound",
           "PeerLost", "Publish", "PublishAdmm", "PublishBeacon", "PublishTree", "RoundClosed", "RoundPhase",
           "SendCommand", "Tick", "WakeAt"]

F = NDArray[np.float64]
RoundPhase = Literal["beacon", "tree", "admm"]


# ----------------------------------------------------------------------------------------- events in
@dataclass(frozen=True)
class ObsIn:
    """The robot's own measurement of step ``step`` (``x_meas``/``cov_meas`` None: the step's measurement was
    unusable; the estimate is the last one moved by the last command, its covariance inflated) and its task
    target."""

    step: int
    x_meas: F | None
    cov_meas: F | None
    target: F


@dataclass(frozen=True)
class BeaconIn:
    sender: int
    step: int
    x_hat: F
    cov: F
    u_nom: F
    group: int
    tree_edges: tuple[Edge, ...]


@dataclass(frozen=True)
class TreeIn:
    step: int
    msg: TreeRound


@dataclass(frozen=True)
class AdmmIn:
    step: int
    packet: AdmmPacket


@dataclass(frozen=True)
class Tick:
    now_ns: int


@dataclass(frozen=True)
class PeerLost:
    """Robot ``rid``'s liveliness token is gone (it died or left)."""

    rid: int


@dataclass(frozen=True)
class PeerFound:
    """Robot ``rid``'s liveliness token (re)appeared."""

    rid: int


@dataclass(frozen=True)
class RoundClosed:
    """The shell ends round ``round`` of ``phase`` in step ``step``: what arrived is all there will be."""

    step: int
    phase: RoundPhase
    round: int = 0


@dataclass(frozen=True)
class Awaiting:
    """The round a robot is in and the senders it still waits for (``missing`` None: not known to the core,
    as in the beacon round, where the channel decides who can be heard)."""

    step: int
    phase: RoundPhase
    round: int
    missing: frozenset[int] | None


Event = ObsIn | BeaconIn | TreeIn | AdmmIn | Tick | PeerLost | PeerFound | RoundClosed


# ------------------------------------------------------------------------------------------ effects
@dataclass(frozen=True)
class BeaconOut:
    """The body of a beacon: the step's estimate, nominal control, subgroup and incident previous-tree edges."""

    step: int
    x_hat: F
    cov: F
    u_nom: F
    group: int
    tree_edges: tuple[Edge, ...]


@dataclass(frozen=True)
class PublishBeacon:
    """Broadcast the step's beacon (sent ``ControlConfig.beacon_copies`` times against loss)."""

    kind: ClassVar[Literal["beacon"]] = "beacon"
    step: int
    body: BeaconOut

    @property
    def round(self) -> int:
        return 0


@dataclass(frozen=True)
class PublishTree:
    """Send a round's Dec-LCT message to the graph neighbours."""

    kind: ClassVar[Literal["tree"]] = "tree"
    step: int
    body: TreeRound

    @property
    def round(self) -> int:
        return self.body.round


@dataclass(frozen=True)
class PublishAdmm:
    """Send a round's C-ADMM packet to the coupled partners (with the round's tree message, overlapped)."""

    kind: ClassVar[Literal["admm"]] = "admm"
    step: int
    body: AdmmPacket

    @property
    def round(self) -> int:
        return self.body.round


Publish = PublishBeacon | PublishTree | PublishAdmm
"""Any publication; ``kind`` names it (the round phase it belongs to) and ``round`` its message round."""


@dataclass(frozen=True)
class SendCommand:
    """Send the step's command u (and the nominal control u_nom) with the step's diagnostics; the wire carries
    ``diag.to_wire()``."""

    step: int
    u: F
    u_nom: F
    diag: StepDiag


@dataclass(frozen=True)
class WakeAt:
    """Feed the core a :class:`Tick` at ``now_ns`` (its next deadline) if nothing else comes first."""

    now_ns: int


Effect = PublishBeacon | PublishTree | PublishAdmm | SendCommand | WakeAt


@dataclass(frozen=True)
class AgentTiming:
    """When rounds end without the shell closing them. ``round_timeout_ns``: the per-round deadline (the slot
    clock) after which a phase proceeds with what arrived. ``early_close``: end the beacon round as soon as
    every robot heard in the previous step has answered (real time, real robots); off in lockstep simulation,
    where the shell closes it from what the channel delivered, so the run stays a function of the seed."""

    round_timeout_ns: int = 2_000_000_000
    early_close: bool = False
    step_budget_ns: int | None = None
    """Real-time budget of a whole step, from the measurement's arrival: when it runs out the robot stops where
    it is and sends the deadline answer (the split ledger's command over the shares it holds, docs/algorithms.md,
    "The certified answer"). None: no budget beyond the per-round deadlines."""
