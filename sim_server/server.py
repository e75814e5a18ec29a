"""The sim server shell: owns the World, publishes observations and radio links, integrates commands.

One lockstep step (ARCHITECTURE.md 4): publish ``obs`` and ``links`` of step k to every live robot, wait for
every live robot's ``cmd`` of step k (or the step deadline: a missing command counts and applies u = 0),
integrate, compute the metrics from truth, publish telemetry and append to the run directory and the
recording. With ``realtime_hz`` the step runs on a wall-clock period instead and the deadline is the period.
Commands are validated (sender id in the key equals the payload, the step is the current one); anything
else is counted per reason and dropped. Kept out: any robot-side math (the sim is the oracle).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from transport import codec, keyexpr
from transport.base import QoS, Subscription, Transport
from transport.droplog import DropLog
from transport.messages import Command, Links, Observation, StepTelemetry

from .metrics import MetricSpec, StepMetrics, evaluate
from .radio import neighbors_of
from .rundir import RunDirWriter, StepExtras
from .scenario import Scenario
from .world import World

log = logging.getLogger("sim_server")
F = NDArray[np.float64]


@dataclass(frozen=True)
class SimSettings:
    """How the server paces steps. ``step_deadline_s``: lockstep wait for commands before u = 0."""

    steps: int
    step_deadline_s: float = 60.0
    realtime_hz: float | None = None

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps: must be >= 1, got {self.steps}")
        if not self.step_deadline_s > 0:
            raise ValueError(f"step_deadline_s: must be > 0, got {self.step_deadline_s}")
        if self.realtime_hz is not None and not self.realtime_hz > 0:
            raise ValueError(f"realtime: must be > 0 Hz, got {self.realtime_hz}")


@dataclass
class StepRecord:
    """Everything the server knows about one finished step (for recorders and telemetry)."""

    step: int
    truth_before: F
    truth_after: F
    measured: F
    targets: F
    u: F
    u_nom: F
    metrics: StepMetrics
    extras: StepExtras
    edges: tuple[tuple[int, int], ...]
    diags: dict[int, dict[str, float | int]]
    missing: tuple[int, ...]
    telemetry: bytes = b""
    nees: F = field(default_factory=lambda: np.zeros(0))


@dataclass
class SimStats:
    missing_commands: int = 0
    records: list[StepRecord] = field(default_factory=list)


class SimServer:
    """Runs one scenario over a transport; see the module docstring."""

    def __init__(self, scenario: Scenario, seed: int, transport: Transport, ns: str, settings: SimSettings,
                 writer: RunDirWriter | None = None,
                 on_step: Callable[[StepRecord], None] | None = None) -> None:
        self.scenario = scenario
        self.world = World(scenario, seed)
        self.transport = transport
        self.ns = ns
        self.settings = settings
        self.writer = writer
        self.on_step = on_step
        self.spec = MetricSpec.from_scenario(scenario)
        self.drops = DropLog("sim")
        self.stats = SimStats()
        self.kills: dict[int, set[int]] = {}

    def kill_at(self, step: int, rid: int) -> None:
        """Freeze robot ``rid`` from ``step`` on (its agent is dead; the launcher kills the process)."""
        self.kills.setdefault(step, set()).add(rid)

    async def run(self) -> list[StepRecord]:
        sub = await self.transport.subscribe(keyexpr.all_cmds(self.ns))
        try:
            for k in range(self.settings.steps):
                for rid in sorted(self.kills.get(k, ())):
                    self.world.freeze(rid)
                rec = await self._step(k, sub)
                self.stats.records.append(rec)
                if self.on_step is not None:
                    self.on_step(rec)
        finally:
            sub.close()
        return self.stats.records

    async def _step(self, k: int, sub: Subscription) -> StepRecord:
        loop = asyncio.get_running_loop()
        t0 = time.perf_counter()
        t0_loop = loop.time()
        world = self.world
        n = world.n_robots
        live = world.live
        alive = tuple(int(i) for i in np.flatnonzero(live))
        obs = world.observe()
        truth_before = world.positions
        nbrs = neighbors_of(world.radio_links(), n)
        for rid in alive:
            o = Observation(rid=rid, step=k, x_hat=obs.measured[rid], cov=obs.cov[rid], target=obs.targets[rid],
                            n_robots=n, alive=alive)
            await self.transport.publish(keyexpr.obs(self.ns, rid), codec.encode(o), QoS.PROTOCOL)
            ln = Links(rid=rid, step=k, neighbors=tuple(j for j in nbrs[rid] if live[j]))
            await self.transport.publish(keyexpr.links(self.ns, rid), codec.encode(ln), QoS.PROTOCOL)
        period = None if self.settings.realtime_hz is None else 1.0 / self.settings.realtime_hz
        deadline = t0_loop + (period if period is not None else self.settings.step_deadline_s)
        cmds = await self._collect(k, set(alive), sub, deadline)
        u = np.zeros((n, 2))
        u_nom = np.zeros((n, 2))
        diags: dict[int, dict[str, float | int]] = {}
        for rid, c in cmds.items():
            u[rid], u_nom[rid] = c.u, c.u_nom
            diags[rid] = dict(c.diag)
        missing = tuple(sorted(set(alive) - set(cmds)))
        if missing:
            self.stats.missing_commands += len(missing)
            log.warning("step %d: no command from robots %s; applying u = 0", k, list(missing))
        world.advance(u)
        if period is not None:
            await asyncio.sleep(max(0.0, t0_loop + period - loop.time()))
        truth_after = world.positions
        m = evaluate(self.spec, k, truth_after, obs.targets, u, u_nom, live)
        nees = estimator_nees(truth_before, diags)
        extras = StepExtras(
            tree_edges=len({(min(a, b), max(a, b)) for c in cmds.values() for a, b in c.edges}),
            infeasible_robots=int(sum(1 for d in diags.values() if d.get("infeasible", 0))),
            admm_iterations_max=int(max((d.get("admm_iterations", 0) for d in diags.values()), default=0)),
            tree_rounds=int(max((d.get("tree_rounds", 0) for d in diags.values()), default=0)),
            step_wall_s=time.perf_counter() - t0,
            messages_dropped=len(missing),
        )
        edges = tuple(sorted({(min(a, b), max(a, b)) for c in cmds.values() for a, b in c.edges}))
        if self.writer is not None:
            self.writer.write_step(m, extras)
        telemetry = StepTelemetry(step=k, truth=truth_after, measured=obs.measured,
                                  groups=tuple(int(g) for g in world.group),
                                  edges=edges, targets=obs.targets,
                                  metrics={"safety_margin": _finite(m.safety_margin), "lambda2": _finite(m.lambda2),
                                           "lambda2_min_subgroup": _finite(m.lambda2_min_subgroup),
                                           "perturbation": _finite(m.perturbation),
                                           "task_distance": _finite(m.task_distance),
                                           "collisions": float(m.collisions),
                                           "nees_mean": _finite(float(np.mean(nees))) if nees.size else -1.0,
                                           "admm_iterations_max": float(extras.admm_iterations_max),
                                           "tree_rounds": float(extras.tree_rounds),
                                           "tree_edges": float(extras.tree_edges),
                                           "infeasible_robots": float(extras.infeasible_robots),
                                           "messages_dropped": float(extras.messages_dropped)},
                                  status="running")
        payload = codec.encode(telemetry)
        await self.transport.publish(keyexpr.telemetry_step(self.ns), payload, QoS.TELEMETRY)
        return StepRecord(k, truth_before, truth_after, obs.measured, obs.targets, u, u_nom, m, extras, edges, diags,
                          missing, payload, nees)

    async def _collect(self, k: int, expected: set[int], sub: Subscription, deadline: float) -> dict[int, Command]:
        loop = asyncio.get_running_loop()
        got: dict[int, Command] = {}
        while not expected <= set(got):
            timeout = deadline - loop.time()
            if timeout <= 0:
                break
            try:
                sample = await asyncio.wait_for(sub.get(), timeout)
            except TimeoutError:
                break
            rid = keyexpr.parse_rid(sample.key, "cmd")
            if rid is None:  # a key that names no robot: never someone's command
                self.drops.drop(sample.key, "bad_key")
                continue
            try:
                msg = codec.decode(sample.payload, Command, key_rid=rid, step_window=(k, k))
            except codec.DecodeError as exc:
                if exc.reason == "stale_step":
                    continue  # a late command of an earlier step: expected after a deadline, not hostile
                self.drops.drop(sample.key, exc.reason, str(exc))
                continue
            if msg.rid not in expected:
                self.drops.drop(sample.key, "not_live")
                continue
            got[msg.rid] = msg
        return got


def estimator_nees(truth: F, diags: dict[int, dict[str, float | int]]) -> F:
    """Normalized estimation error squared e^T P^-1 e of every robot that reported its estimate (est_* keys)
    against the true position the estimate was of. A consistent filter averages the state dimension (2)."""
    out = []
    for rid in sorted(diags):
        d = diags[rid]
        if not all(k in d for k in ("est_x", "est_y", "est_cxx", "est_cxy", "est_cyy")):
            continue
        ex, ey = float(d["est_x"]) - truth[rid, 0], float(d["est_y"]) - truth[rid, 1]
        a, b, c = float(d["est_cxx"]), float(d["est_cxy"]), float(d["est_cyy"])
        det = a * c - b * b
        if det > 0:
            out.append((c * ex * ex - 2 * b * ex * ey + a * ey * ey) / det)
    return np.asarray(out, dtype=np.float64)


def _finite(v: float) -> float:
    return float(v) if np.isfinite(v) else -1.0
