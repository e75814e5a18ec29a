"""A minimal lockstep shell for core tests: delivers what robots publish to their radio neighbours and closes
rounds the way the runtime's channel does (swarm_agents/runtime/channel.py), without any transport.

A beacon round of robot i closes once every radio neighbour of i has published its beacon (delivered or lost);
a tree or C-ADMM round once every sender i still waits for had that round's message lost (or, in C-ADMM, its
final packet to i: it sends nothing more), or is not a radio neighbour of i (nothing of its can arrive). When
nothing is in flight and nothing can be closed, the clock jumps to the earliest deadline and those robots get a Tick.
"""

from __future__ import annotations

import random
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from swarm_agents.core import agent as core
from swarm_agents.core import problem
from swarm_agents.core.config import ControlConfig, MethodSpec

Lose = Callable[[int, int, core.Publish], bool]


def event_of(step: int, sender: int, pub: core.Publish) -> core.Event:
    """The event a receiver gets for ``sender``'s publication ``pub`` of ``step``."""
    if isinstance(pub, core.PublishBeacon):
        b = pub.body
        return core.BeaconIn(sender, step, b.x_hat, b.cov, b.u_nom, b.group, b.tree_edges)
    if isinstance(pub, core.PublishTree):
        return core.TreeIn(step, pub.body)
    return core.AdmmIn(step, pub.body)


def run_step(cores: Mapping[int, core.AgentCore], k: int, first: Mapping[int, Sequence[core.Event]],
             nbrs: Mapping[int, Sequence[int]], *, lose: Lose | None = None, rng: random.Random | None = None,
             now_ns: int = 0, close_rounds: bool | Literal["beacon"] = True) -> tuple[dict[int, core.SendCommand], int]:
    """Run step ``k``: robot r first gets ``first[r]`` (its observation, liveliness events), then the messages
    of its neighbours ``nbrs[r]`` minus what ``lose(sender, receiver, publish)`` drops. With ``rng`` a random
    robot gets everything queued for it at once (batched delivery), else robots take one message each in turn.
    ``close_rounds``: close every round the way the channel does (True), only beacon rounds ("beacon"), or
    none (False: every round ends by the core itself or its deadline). Returns the commands and the clock at
    the end."""
    inbox: dict[int, deque[core.Event]] = {r: deque() for r in cores}
    wake: dict[int, int] = {}
    commands: dict[int, core.SendCommand] = {}
    beacons_out: set[int] = set()
    lost: set[tuple[int, str, int, int]] = set()  # (receiver, kind, sender, round)
    closed: set[tuple[int, str, int]] = set()
    left: set[tuple[int, int]] = set()  # (receiver, sender): the sender's final C-ADMM packet to it was lost
    now = now_ns
    linked = {r: set(nbrs[r]) for r in cores}  # the radio: nothing of an unlinked sender can arrive

    def apply(rid: int, effects: list[core.Effect]) -> None:
        for eff in effects:
            if isinstance(eff, core.SendCommand):
                commands[rid] = eff
                wake.pop(rid, None)
            elif isinstance(eff, core.WakeAt):
                wake[rid] = eff.now_ns
            else:
                if isinstance(eff, core.PublishBeacon):
                    beacons_out.add(rid)
                for j in nbrs[rid]:
                    if j not in cores:
                        continue
                    if lose is not None and lose(rid, j, eff):
                        lost.add((j, eff.kind, rid, eff.round))
                        if isinstance(eff, core.PublishAdmm) and eff.body.done:
                            left.add((j, rid))  # its final packet: it sends j nothing more (as the channel)
                    else:
                        inbox[j].append(event_of(k, rid, eff))

    for r in sorted(cores):
        apply(r, cores[r].handle_many(list(first.get(r, ())), now_ns=now))
    while len(commands) < len(cores):
        if any(inbox.values()):
            if rng is not None:
                r = rng.choice([q for q, box in inbox.items() if box])
                batch = list(inbox[r])
                inbox[r].clear()
                apply(r, cores[r].handle_many(batch, now_ns=now))
            else:
                for r in sorted(inbox):
                    if inbox[r]:
                        apply(r, cores[r].handle(inbox[r].popleft(), now_ns=now))
            continue
        closers: list[tuple[int, core.Awaiting]] = []
        for r in sorted(cores):
            a = cores[r].awaiting() if close_rounds else None
            if a is None or (r, a.phase, a.round) in closed:
                continue
            if a.phase != "beacon" and close_rounds == "beacon":
                continue
            if a.phase == "beacon":
                ready = all(j in beacons_out for j in nbrs[r] if j in cores)
            else:
                ready = a.missing is not None and all((r, a.phase, j, a.round) in lost or j not in linked[r]
                                                      or (a.phase == "admm" and (r, j) in left) for j in a.missing)
            if ready:
                closers.append((r, a))
        if closers:
            for r, a in closers:
                closed.add((r, a.phase, a.round))
                apply(r, cores[r].handle(core.RoundClosed(a.step, a.phase, a.round), now_ns=now))
            continue
        pending = [t for r, t in wake.items() if r not in commands]
        assert pending, f"step {k}: robots {sorted(set(cores) - set(commands))} wait for nothing"
        now = min(pending)
        for r in sorted(r for r, t in wake.items() if t <= now and r not in commands):
            apply(r, cores[r].handle(core.Tick(now), now_ns=now))
    return commands, now


class CountingCore(core.AgentCore):
    """An AgentCore that records the message rounds it publishes in: (kind, round) of every tree and C-ADMM
    message (the beacon round is one more), counted from its effects, not from its diagnostics."""

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self.published: set[tuple[str, int]] = set()

    def handle_many(self, events, now_ns=None):  # type: ignore[no-untyped-def]
        out = super().handle_many(events, now_ns)
        for e in out:
            if isinstance(e, core.PublishTree | core.PublishAdmm):
                self.published.add((e.kind, e.round))
        return out


def rounds_used(cores: Mapping[int, core.AgentCore]) -> list[int]:
    """Per robot (id order), the message rounds it published in this step, the beacon's included."""
    return [1 + len(cores[r].published) for r in sorted(cores)]  # type: ignore[attr-defined]


def assert_certified_rows_hold(cmds: Mapping[int, core.SendCommand], cores: Mapping[int, core.AgentCore],
                               x: NDArray[np.float64], cov: NDArray[np.float64], links: Sequence[tuple[int, int]],
                               cfg: ControlConfig, label: str) -> None:
    """Wherever both robots of a row are certified, the row of the central problem rebuilt here from the same
    estimates (``problem.build_rows``, the central planner's builder) holds: a safety row once both heard each
    other's beacon, a connectivity row once both enforce the edge; and every certified robot's obstacle rows.
    Asserts that at least a quarter of the rows were checked (the property is not vacuous)."""
    n = len(cores)
    spec = MethodSpec.for_method("central-lct", cfg)
    safety = problem.candidate_edges(x, cfg.r_comm_m, links)
    held = {r: set(cores[r].prev_tree) for r in cores}
    tree = sorted(set().union(*held.values()))
    u_nom = np.array([cmds[r].u_nom for r in range(n)])  # the nominal controls choose the C-BOX splits
    rows = problem.build_rows(cfg, spec, x, cov, safety, tree, u_nom=u_nom)
    u = np.array([cmds[r].u for r in range(n)])
    ok = np.array([cmds[r].diag.certified for r in range(n)])
    pair, single = rows.residuals(u)
    both = ok[rows.pi] & ok[rows.pj]
    conn = rows.kind == problem.CONNECTIVITY
    edge_held = np.array([(int(a), int(b)) in held[int(a)] and (int(a), int(b)) in held[int(b)]
                          for a, b in zip(rows.pi, rows.pj, strict=True)], dtype=bool)
    heard = {r: cores[r].heard for r in cores}
    mutual = np.array([int(b) in heard[int(a)] and int(a) in heard[int(b)]
                       for a, b in zip(rows.pi, rows.pj, strict=True)], dtype=bool)
    check = both & np.where(conn, edge_held, mutual)
    print(f"{label}: {int(ok.sum())}/{n} certified, {int(check.sum())}/{rows.b.shape[0]} rows checked")
    assert check.sum() >= 0.25 * rows.b.shape[0]
    assert pair[check].min() >= -1e-9
    assert single[ok[rows.si]].min(initial=0.0) >= -1e-9
