"""Synchronous harness for C-ADMM: all robots' :class:`AdmmAgent` driven in lock-step (docs/algorithms.md,
"C-ADMM").

The tests' and benchmarks' model of the runtime: it calls only the public agent API (``start``,
``on_round``, ``result``), with optional dropped packets and delivery permutations. Kept out: clocks and
wire encoding (the runtime).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .admm import AdmmAgent, AdmmPacket, AdmmResult, AdmmStatus, AdmmWarm
from .admm_types import _STATUS_RANK
from .config import AdmmVariant, ControlConfig
from .localqp import LocalProblem
from .problem import RowSet

F = NDArray[np.float64]

@dataclass(frozen=True, eq=False)
class SyncResult:
    """Outcome of :func:`run_sync`: applied u (N,2), per-robot results, message rounds used, the most local
    iterations any robot ran, the global primal residual r^k per iteration (k,), and the worst status."""

    u: F
    results: tuple[AdmmResult, ...]
    rounds: int
    iterations: int
    residual: F
    status: AdmmStatus

    def warm(self) -> tuple[AdmmWarm, ...]:
        """Every robot's carry-over for the next control step."""
        return tuple(r.warm for r in self.results)

    def trajectory(self) -> F:
        """Own values u_i^(i) after every local solve, (K, N, 2); a robot that stopped early keeps its last."""
        k = max(r.own_history.shape[0] for r in self.results)
        out = np.empty((k, len(self.results), 2))
        for i, r in enumerate(self.results):
            h = r.own_history
            out[: h.shape[0], i] = h
            out[h.shape[0]:, i] = h[-1]
        return out


DropRule = Callable[[int, int, int], bool]
Permutation = Callable[[int, int, list[int]], Sequence[int]]
Observer = Callable[[int, Sequence[AdmmAgent]], None]


def run_sync(cfg: ControlConfig, rows: RowSet, u_nom: F, *, variant: AdmmVariant | None = None,
             warm: F | Sequence[AdmmWarm] | None = None, drop: DropRule | None = None,
             stop_streak: int | None = None, max_iter: int | None = None, permute: Permutation | None = None,
             observer: Observer | None = None, relaxation: float | None = None,
             interrupt_at: int | None = None) -> SyncResult:
    """Run one AdmmAgent per robot in lock-step rounds through the public API (the runtime's model).

    u_nom (N,2). ``warm``: None (cold start from u_nom), an (N,2) array of initial copies / z, or one
    :class:`AdmmWarm` per robot (e.g. the previous step's ``SyncResult.warm()``; values it lacks fall back
    to u_nom). ``drop(sender, receiver, round)`` True loses that packet; ``permute(receiver, round,
    senders)`` reorders a receiver's inbox; ``observer(round, agents)`` is called before each round is
    delivered. ``variant`` and ``max_iter`` override the config. ``interrupt_at`` stops every robot still
    running when that round is due (:meth:`AdmmAgent.interrupt`, a deadline), before its packets are delivered.
    """
    over: dict[str, object] = {}
    if variant is not None:
        over["admm_variant"] = variant
    if max_iter is not None:
        over["admm_max_iter"] = max_iter
    run_cfg = dataclasses.replace(cfg, **over) if over else cfg  # type: ignore[arg-type]
    n = u_nom.shape[0]
    problems = [LocalProblem.from_rows(i, rows, u_nom[i]) for i in range(n)]
    starts: list[AdmmWarm] = []
    for pb in problems:
        ids = (pb.rid, *pb.partners)
        if warm is None or isinstance(warm, np.ndarray):
            src = u_nom if warm is None else warm
            starts.append(AdmmWarm({v: src[v] for v in ids}))
        else:
            w = warm[pb.rid]
            starts.append(AdmmWarm({v: w.values.get(v, u_nom[v]) for v in ids}, w.copy_duals, w.own_duals,
                                   w.splits))
    agents = [AdmmAgent(run_cfg, pb, st, stop_streak=stop_streak, relaxation=relaxation)
              for pb, st in zip(problems, starts, strict=True)]
    out: dict[int, AdmmPacket | None] = {i: a.start() for i, a in enumerate(agents)}
    rnd = 1
    while True:
        if observer is not None:
            observer(rnd, agents)
        active = [i for i in range(n) if not agents[i].finished]
        if not active:
            break
        if interrupt_at is not None and rnd >= interrupt_at:
            for i in active:
                agents[i].interrupt()
            break
        nxt: dict[int, AdmmPacket | None] = {}
        for r in active:
            senders = [s for s in problems[r].partners
                       if out.get(s) is not None and not (drop is not None and drop(s, r, rnd))]
            if permute is not None:
                senders = list(permute(r, rnd, senders))
            inbox: dict[int, AdmmPacket] = {}
            for s in senders:
                pkt = out[s]
                assert pkt is not None
                inbox[s] = pkt
            nxt[r] = agents[r].on_round(inbox)
        out = nxt
        rnd += 1
    results = tuple(a.result() for a in agents)
    k = max((res.residual_history.shape[0] for res in results), default=0)
    sq = np.zeros(k)
    for res in results:
        h = res.residual_history
        if h.shape[0]:
            sq[: h.shape[0]] += h * h
            sq[h.shape[0]:] += h[-1] * h[-1]
    status: AdmmStatus = "converged"
    for res in results:
        if _STATUS_RANK[res.status] > _STATUS_RANK[status]:
            status = res.status
    return SyncResult(u=np.array([res.u for res in results]).reshape(n, 2), results=results, rounds=rnd - 1,
                      iterations=max((res.iterations for res in results), default=0), residual=np.sqrt(sq),
                      status=status)
