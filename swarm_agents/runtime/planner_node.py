"""The central planner as a node on the bus: every observation in, every command out (centralised methods).

It keeps one estimator per robot (the same raw or Kalman filter a robot would run) and calls
:class:`swarm_agents.core.central.CentralPlanner` once the step's radio model and every live robot's
observation are in (the planner is the centralised reference: it may see the radio, a robot's core never
does). It is the reference the agents are graded against and the home of the baselines.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Sequence

import numpy as np

from swarm_agents.core.agent import estimate_diag
from swarm_agents.core.central import CentralPlanner
from swarm_agents.core.config import ControlConfig
from swarm_agents.core.estimator import Estimator, make_estimator
from transport import codec, keyexpr
from transport import messages as wire
from transport.base import QoS, Subscription, Transport
from transport.droplog import DropLog
from transport.tasks import task_scope


class PlannerNode:
    """Solves ``method`` for all ``n`` robots each step over ``transport``."""

    def __init__(self, cfg: ControlConfig, method: str, groups: Sequence[int], transport: Transport,
                 ns: str) -> None:
        self.cfg = cfg
        self.n = len(groups)
        self.planner = CentralPlanner(cfg, method, groups)
        self.transport = transport
        self.ns = ns
        self.drops = DropLog("planner")
        self.estimators: list[Estimator] = [make_estimator(cfg.estimator, cfg.dt_s, np.asarray(cfg.actuation_cov))
                                            for _ in range(self.n)]
        self.last_u: list[np.ndarray | None] = [None] * self.n
        self._subs: list[Subscription] = []

    async def start(self) -> None:
        """Subscribe (before the sim publishes its first step)."""
        self._subs = [await self.transport.subscribe(keyexpr.all_obs(self.ns)),
                      await self.transport.subscribe(keyexpr.radio(self.ns))]

    async def run(self, steps: int) -> None:
        if not self._subs:
            await self.start()
        obs_sub, radio_sub = self._subs
        queue: asyncio.Queue[tuple[str, object]] = asyncio.Queue()

        async def pump(kind: str, sub: Subscription) -> None:
            with contextlib.suppress(Exception):
                while True:
                    queue.put_nowait((kind, await sub.get()))

        try:
            async with task_scope() as scope:  # the pumps feed the queue until the last step is planned
                scope.start(pump("obs", obs_sub), name="planner: obs")
                scope.start(pump("radio", radio_sub), name="planner: radio")
                obs: dict[int, dict[int, wire.Observation]] = {}
                radio: dict[int, wire.Radio] = {}
                for k in range(steps):
                    while True:
                        cur_obs = obs.get(k, {})
                        r_k = radio.get(k)
                        # the length test first: all() over N robots after each of N arrivals is O(N^2) a step
                        if r_k is not None and len(cur_obs) >= len(r_k.alive) and all(r in cur_obs for r in r_k.alive):
                            break
                        kind, sample = await queue.get()
                        self._absorb(kind, sample, k, obs, radio)
                    await self._plan(k, obs.pop(k), radio.pop(k))
        finally:
            for s in self._subs:
                s.close()

    def _absorb(self, kind: str, sample: object, k: int, obs: dict[int, dict[int, wire.Observation]],
                radio: dict[int, wire.Radio]) -> None:
        from transport.base import Sample

        assert isinstance(sample, Sample)
        try:
            if kind == "obs":
                rid = keyexpr.parse_rid(sample.key, "obs")
                m = codec.decode(sample.payload, wire.Observation, key_rid=rid, step_window=(k, k + 2))
                obs.setdefault(m.step, {})[m.rid] = m
            else:
                ln = codec.decode(sample.payload, wire.Radio, step_window=(k, k + 2))
                radio.setdefault(ln.step, ln)
        except codec.DecodeError as exc:
            self.drops.drop(sample.key, exc.reason, str(exc))

    async def _plan(self, k: int, obs: dict[int, wire.Observation], radio: wire.Radio) -> None:
        n = self.n
        alive_set = set(radio.alive)
        alive = sorted(r for r in obs if r in alive_set)
        x = np.zeros((n, 2))
        cov = np.tile(np.eye(2), (n, 1, 1))
        tgt = np.zeros((n, 2))
        for r in alive:
            o = obs[r]
            est = self.estimators[r].update(np.asarray(o.x_hat), np.asarray(o.cov), self.last_u[r])
            x[r], cov[r], tgt[r] = est.x_hat, est.cov, np.asarray(o.target)
        edges = {(min(i, j), max(i, j)) for i, j in radio.links}
        plan = self.planner.plan(x, cov, tgt, sorted(edges), live=alive)
        infeasible = plan.qp_status not in (None, "optimal")
        incident_of: dict[int, list[tuple[int, int]]] = {}
        for e in plan.tree:  # in tree order, as a scan of plan.tree per robot would list them
            for end in dict.fromkeys(e):
                incident_of.setdefault(end, []).append(e)
        for r in alive:
            self.last_u[r] = plan.u[r].copy()
            incident = tuple(incident_of.get(r, ()))
            cmd = wire.Command(rid=r, step=k, u=plan.u[r], u_nom=plan.u_nom[r],
                               diag={"infeasible": int(infeasible), "tree_fallback": int(plan.tree_fallback),
                                     **estimate_diag(x[r], cov[r])}, edges=incident)
            await self.transport.publish(keyexpr.cmd(self.ns, r), codec.encode(cmd), QoS.PROTOCOL)
