"""The sim server shell: owns the World, publishes observations and the radio model, integrates commands.

One lockstep step (docs/architecture.md): publish the step's radio model (``<ns>/sim/radio``: live robots and
their links, read only by the agent hosts' delivery layer) and ``obs`` of step k to every live robot, wait for
every live robot's ``cmd`` of step k (or the step deadline: a missing command counts and applies u = 0),
integrate, compute the metrics from truth, publish telemetry and append to the run directory and the
recording. With ``realtime_hz`` the step runs on a wall-clock period instead and the deadline is the period.
Commands are validated (sender id in the key equals the payload, the step is the current one); anything
else is counted per reason and dropped. Kept out: any robot-side math (the sim is the oracle).

Failures (docs/architecture.md, "Failures"). Given the robots' liveliness subscription (``alive_sub``,
``<ns>/alive/*``), the server keeps the set of robots whose token is up. At every step boundary a live robot
whose token is gone is frozen in the World (a static body, out of the ``alive`` tuple, the radio links and the
live-robot metrics) and a frozen robot whose token is back (a restarted agent) is unfrozen: it gets observations
again and moves from where it stopped. Both are logged in ``SimStats.robot_events`` with the first step they
affect. A death scheduled with :meth:`kill_at` (``--kill``) is applied at its step boundary; with liveliness the
step waits for the token to go first. While a step collects commands, a robot whose token goes away is no longer
waited for (and not counted missing); a robot that is up but silent (a hung process: Zenoh keeps its token until
the lease expires) is waited for until the step deadline and counted missing, as before.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from transport import codec, keyexpr
from transport.base import LivelinessSubscription, QoS, Subscription, SubscriptionClosed, Transport
from transport.droplog import DropLog
from transport.messages import Command, Observation, Radio, StepTelemetry
from transport.tasks import task_scope

from .metrics import MetricSpec, StepMetrics, evaluate
from .rundir import RunDirWriter, StepExtras
from .scenario import Scenario
from .world import World

log = logging.getLogger("sim_server")
F = NDArray[np.float64]
_LIVELINESS_POLL_S = 0.2
"""While collecting commands, how often the set of robots to wait for is re-read (a robot may die meanwhile)."""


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


@dataclass(frozen=True)
class RobotEvent:
    """A robot left (``died``: its liveliness token went away) or came back (``rejoined``); ``step`` is the first
    step it affects (the first step the robot is frozen, or the first it gets an observation again)."""

    step: int
    robot: int
    event: str

    def as_dict(self) -> dict[str, int | str]:
        return {"step": self.step, "robot": self.robot, "event": self.event}


@dataclass
class SimStats:
    missing_commands: int = 0
    records: list[StepRecord] = field(default_factory=list)
    robot_events: list[RobotEvent] = field(default_factory=list)
    lost_during_step: int = 0
    """Robots that were expected to command a step but whose token went away while it was collecting."""


class SimServer:
    """Runs one scenario over a transport; see the module docstring."""

    def __init__(self, scenario: Scenario, seed: int, transport: Transport, ns: str, settings: SimSettings,
                 writer: RunDirWriter | None = None,
                 on_step: Callable[[StepRecord], None] | None = None,
                 alive_sub: LivelinessSubscription | None = None, present: Iterable[int] | None = None) -> None:
        """``alive_sub``: the robots' liveliness (see the module docstring; None: every robot is taken as up);
        ``present``: the robots whose token is known to be up when the run starts (default: all)."""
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
        self.alive_sub = alive_sub
        self.present: set[int] = set(range(self.world.n_robots)) if present is None else {int(r) for r in present}
        self._token_lost: set[int] = set()  # frozen because their token went away (unfrozen when it is back)

    def kill_at(self, step: int, rid: int) -> None:
        """Freeze robot ``rid`` from ``step`` on (its agent is dead; the launcher kills the process).

        With liveliness (``alive_sub``) step ``step`` starts once the robot's token is gone (at most the step
        deadline later): the kill lands between two steps, the same in every run. A robot killed this way
        comes back like any other when its token does (a restarted agent)."""
        self.kills.setdefault(step, set()).add(rid)

    async def run(self) -> list[StepRecord]:
        sub = await self.transport.subscribe(keyexpr.all_cmds(self.ns))
        try:
            async with task_scope() as scope:  # the liveliness watcher lives as long as the steps
                if self.alive_sub is not None:
                    scope.start(self._watch(self.alive_sub), name="sim: liveliness")
                for k in range(self.settings.steps):
                    await self._apply_kills(k)
                    self._apply_liveliness(k)
                    rec = await self._step(k, sub)
                    self.stats.records.append(rec)
                    if self.on_step is not None:
                        self.on_step(rec)
        finally:
            sub.close()
        return self.stats.records

    async def _watch(self, sub: LivelinessSubscription) -> None:
        """Keep ``present`` up to date from the liveliness subscription (until it closes)."""
        with contextlib.suppress(SubscriptionClosed):
            while True:
                ev = await sub.get()
                rid = keyexpr.parse_rid(ev.key, "alive")
                if rid is None or not 0 <= rid < self.world.n_robots:
                    continue
                if ev.alive:
                    self.present.add(rid)
                else:
                    self.present.discard(rid)

    async def _apply_kills(self, k: int) -> None:
        """Freeze the robots scheduled to die at step ``k`` (see :meth:`kill_at`)."""
        due = sorted(r for r in self.kills.get(k, ()) if r not in self.world.frozen)
        if not due:
            return
        if self.alive_sub is not None:
            loop = asyncio.get_running_loop()
            deadline = loop.time() + self.settings.step_deadline_s
            while set(due) & self.present and loop.time() < deadline:
                await asyncio.sleep(0.02)
            still = sorted(set(due) & self.present)
            if still:
                log.warning("step %d: robots %s, due to die, still have a liveliness token after %g s; frozen anyway",
                            k, still, self.settings.step_deadline_s)
        for rid in due:
            self.world.freeze(rid)
            self.stats.robot_events.append(RobotEvent(k, rid, "died"))
            if self.alive_sub is not None and rid not in self.present:
                self._token_lost.add(rid)  # a token that comes back brings it back
        log.warning("step %d: robots %s killed as scheduled; frozen where they stopped", k, due)

    def _apply_liveliness(self, k: int) -> None:
        """At the boundary before step ``k``: freeze live robots whose token is gone, unfreeze returned ones."""
        world = self.world
        for rid in sorted(self._token_lost & self.present):
            world.unfreeze(rid)
            self._token_lost.discard(rid)
            self.stats.robot_events.append(RobotEvent(k, rid, "rejoined"))
            log.warning("step %d: robot %d is back (its liveliness token returned); unfrozen", k, rid)
        frozen = world.frozen
        for rid in range(world.n_robots):
            if rid not in self.present and rid not in frozen:
                world.freeze(rid)
                self._token_lost.add(rid)
                self.stats.robot_events.append(RobotEvent(k, rid, "died"))
                log.warning("step %d: robot %d is gone (no liveliness token); frozen where it stopped", k, rid)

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
        # the radio model goes to the agent hosts' delivery layer (the channel), never to a robot's core: it
        # decides which of the step's peer messages reach whom (docs/architecture.md, "The channel")
        radio = Radio(step=k, alive=alive, links=tuple((int(i), int(j)) for i, j in world.radio_links()
                                                      if live[i] and live[j]))
        await self.transport.publish(keyexpr.radio(self.ns), codec.encode(radio), QoS.PROTOCOL)
        for rid in alive:
            o = Observation(rid=rid, step=k, x_hat=obs.measured[rid], cov=obs.cov[rid], target=obs.targets[rid],
                            n_robots=n)
            await self.transport.publish(keyexpr.obs(self.ns, rid), codec.encode(o), QoS.PROTOCOL)
        period = None if self.settings.realtime_hz is None else 1.0 / self.settings.realtime_hz
        deadline = t0_loop + (period if period is not None else self.settings.step_deadline_s)
        cmds = await self._collect(k, set(alive), sub, deadline)
        u = np.zeros((n, 2))
        u_nom = np.zeros((n, 2))
        diags: dict[int, dict[str, float | int]] = {}
        for rid, c in cmds.items():
            u[rid], u_nom[rid] = c.u, c.u_nom
            diags[rid] = dict(c.diag)
        gone = set(alive) - self.present - set(cmds)  # died during this step: not waited for, not missing
        self.stats.lost_during_step += len(gone)
        missing = tuple(sorted(set(alive) - set(cmds) - gone))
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
            missing_commands=len(missing),
        )
        edges = tuple(sorted({(min(a, b), max(a, b)) for c in cmds.values() for a, b in c.edges}))
        if self.writer is not None:
            self.writer.write_step(m, extras)
        # each robot's own estimate and posterior covariance (its command's est_* diagnostics), of the position
        # the step's measurement was taken at; NaN rows for robots that reported none or an unusable one
        est, est_cov = np.full((n, 2), np.nan), np.full((n, 2, 2), np.nan)
        for rid, d in diags.items():
            e = [d.get(key) for key in ("est_x", "est_y", "est_cxx", "est_cxy", "est_cyy")]
            if 0 <= rid < n and all(isinstance(v, int | float) and np.isfinite(v) for v in e):
                ex, ey, cxx, cxy, cyy = (float(v) for v in e)  # type: ignore[arg-type]
                if cxx >= 0.0 and cyy >= 0.0 and cxx * cyy - cxy * cxy >= 0.0:
                    est[rid], est_cov[rid] = (ex, ey), ((cxx, cxy), (cxy, cyy))
        has_est = bool(np.isfinite(est[:, 0]).any())
        telemetry = StepTelemetry(step=k, truth=truth_after, measured=obs.measured,
                                  groups=tuple(int(g) for g in world.group),
                                  edges=edges, targets=obs.targets,
                                  estimates=est if has_est else None, est_cov=est_cov if has_est else None,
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
                                           # the wire keeps this name (docs/wire.md): missing commands
                                           "messages_dropped": float(extras.missing_commands)},
                                  status="running")
        payload = codec.encode(telemetry)
        await self.transport.publish(keyexpr.telemetry_step(self.ns), payload, QoS.TELEMETRY)
        return StepRecord(k, truth_before, truth_after, obs.measured, obs.targets, u, u_nom, m, extras, edges, diags,
                          missing, payload, nees)

    async def _collect(self, k: int, expected: set[int], sub: Subscription, deadline: float) -> dict[int, Command]:
        loop = asyncio.get_running_loop()
        got: dict[int, Command] = {}
        watching = self.alive_sub is not None
        while not (expected & self.present if watching else expected) <= set(got):
            timeout = deadline - loop.time()
            if timeout <= 0:
                break
            try:  # with liveliness: wake up now and then to stop waiting for a robot that died meanwhile
                sample = await asyncio.wait_for(sub.get(), min(timeout, _LIVELINESS_POLL_S) if watching
                                                else timeout)
            except TimeoutError:
                if watching:
                    continue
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
