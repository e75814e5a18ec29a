"""Conversions between the pure core's events/effects and the wire messages of :mod:`transport.messages`.

The thin ``x_to_wire`` / ``x_from_wire`` layer of the shell (pyrobosim style): the core never sees msgpack
or keys, the transport never sees the core.
"""

from __future__ import annotations

from typing import get_args

import numpy as np

from swarm_agents.core import agent as core
from swarm_agents.core.admm import AdmmPacket, Phase
from swarm_agents.core.dmst import NodeRecord, TreeRound
from transport import messages as wire


def beacon_to_wire(rid: int, b: core.BeaconOut) -> wire.Beacon:
    return wire.Beacon(rid=rid, step=b.step, x_hat=b.x_hat, cov=b.cov, u_nom=b.u_nom, group=b.group,
                       tree_edges=b.tree_edges)


def beacon_from_wire(m: wire.Beacon) -> core.BeaconIn:
    return core.BeaconIn(m.rid, m.step, np.asarray(m.x_hat), np.asarray(m.cov), np.asarray(m.u_nom), m.group,
                         tuple(m.tree_edges))


def tree_to_wire(step: int, t: TreeRound) -> wire.TreeMsg:
    # hot path: our own protocol state, sent without re-checking it (receivers validate)
    records = tuple(wire.NodeRecord.unchecked(r.node, tuple(r.nbrs), tuple(r.weights), r.group) for r in t.records)
    return wire.TreeMsg.unchecked(rid=t.sender, step=step, round=t.round, records=records,
                                  adopted=tuple(t.adopted), complete=t.complete, have=tuple(t.have))


def tree_from_wire(m: wire.TreeMsg) -> core.TreeIn:
    recs = tuple(NodeRecord(r.node, r.group, tuple(r.nbrs), tuple(r.weights)) for r in m.records)
    return core.TreeIn(m.step, TreeRound(m.rid, m.round, recs, tuple(m.have), m.complete, tuple(m.adopted)))


def admm_to_wire(step: int, p: AdmmPacket) -> wire.AdmmMsg:
    # the hot path (one message per robot per ADMM round): our own values, sent without re-checking them;
    # every receiver validates what arrives
    return wire.AdmmMsg.unchecked(rid=p.sender, step=step, iteration=p.iteration, own=p.own, copies=dict(p.copies),
                                  aux=dict(p.duals), streak=p.streak, done=p.done, round=p.round, phase=p.phase,
                                  gifts=dict(p.gifts), short=p.short,
                                  tree=None if p.tree is None else tree_to_wire(step, p.tree))


class BadPhase(ValueError):
    """An ADMM message names a phase the algorithm does not have (counted and dropped by the shell)."""


def admm_from_wire(m: wire.AdmmMsg) -> core.AdmmIn:
    if m.phase not in _PHASES:
        raise BadPhase(m.phase)
    copies = dict(m.copies)  # read-only (2,) float64 rows, as validated
    duals = dict(m.aux)
    phase: Phase = m.phase  # type: ignore[assignment]
    return core.AdmmIn(m.step, AdmmPacket(sender=m.rid, round=m.round, iteration=m.iteration, phase=phase,
                                          own=np.asarray(m.own), copies=copies, streak=m.streak, done=m.done,
                                          duals=duals, gifts=dict(m.gifts), short=m.short,
                                          tree=None if m.tree is None else tree_from_wire(m.tree).msg))


_PHASES = frozenset(get_args(Phase))


def obs_from_wire(m: wire.Observation) -> core.ObsIn:
    return core.ObsIn(m.step, np.asarray(m.x_hat), np.asarray(m.cov), np.asarray(m.target))


def command_to_wire(rid: int, c: core.SendCommand, edges: tuple[tuple[int, int], ...],
                    extra: dict[str, float] | None = None) -> wire.Command:
    """The command with its diagnostics' wire form (``StepDiag.to_wire``) and the shell's ``extra`` keys."""
    diag = c.diag.to_wire() if extra is None else {**c.diag.to_wire(), **extra}
    return wire.Command(rid=rid, step=c.step, u=c.u, u_nom=c.u_nom, diag=diag, edges=edges)
