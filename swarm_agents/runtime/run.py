"""One run end to end: scenario + method -> run directory (docs/outputs.md, "The run directory").

``run_memory`` puts the sim server and either the agents (a decentralised method, ``MethodSpec.decentralized``:
dec-lct) or the central planner (every other method) on one in-memory bus in one process, on a virtual-time
event loop (deterministic; delays cost no wall time). The Zenoh launcher (:mod:`launcher`) reuses
:func:`prepare` and :func:`finish`.

Faults in memory: the message fault plan (``RunOptions.faults``, a :class:`FaultPlan`) goes to the channel of
the one :class:`AgentHost` that holds every robot (:mod:`channel`: one draw per copy and receiver, with the sim's
radio, exactly as in each agent process over Zenoh). ``kills``
((rid, step) pairs) stop a robot at a step: the sim freezes it (``SimServer.kill_at``) and its host stops its
core and withdraws its liveliness token when the step before is recorded, so the others get ``PeerLost``.

Why one module past 400 lines: the run's preparation, the in-memory run and the summary it writes are shared by both
transports (the Zenoh launcher calls prepare and finish), and keeping them together keeps the two paths' summaries
the same.
"""

from __future__ import annotations

import asyncio
import dataclasses
import datetime as _dt
import json
import sys
import time
from collections.abc import Coroutine, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim_server.recording import McapRecorder, scenario_meta
from sim_server.rundir import DISCONNECTED_TOL, RunDirWriter, RunMeta, replace_text, summarize
from sim_server.scenario import Scenario, check_initial_connectivity, group_of, load_scenario
from sim_server.server import SimServer, SimSettings, StepRecord
from swarm_agents.core.agent import AgentCore, AgentTiming
from swarm_agents.core.config import METHODS, ConfigError, ControlConfig, MethodSpec, method_label
from transport.droplog import merge_counts
from transport.fault import FaultPlan
from transport.keyexpr import fresh_namespace
from transport.memory import MemoryBus, MemoryTransport
from transport.messages import Message
from transport.tasks import task_scope

from .host import DROP_DIAG_PREFIX, AgentHost
from .planner_node import PlannerNode
from .progress import Progress
from .setup import control_config
from .vclock import run_virtual


class RunError(ValueError):
    """A user-facing problem with run options (one line, says what to do)."""


def parse_control(items: Sequence[str]) -> tuple[tuple[str, Any], ...]:
    """``--control KEY=VALUE`` options as ``RunOptions.control_overrides``: VALUE is JSON, or else the string
    itself. The keys are checked when the config is built (:func:`load`)."""
    out: list[tuple[str, Any]] = []
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise RunError(f"--control: expected KEY=VALUE, got {item!r}")
        try:
            value: Any = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out.append((key, value))
    return tuple(out)


@dataclass(frozen=True)
class RunOptions:
    scenario: str = "paper48"
    method: str = "dec-lct"
    robots: int | None = None
    steps: int | None = None
    seed: int = 0
    out: Path | None = None
    transport: str = "memory"
    estimator: str | None = None
    cov_scale: float | None = None
    sigma: float | None = None
    faults: FaultPlan = dataclasses.field(default_factory=FaultPlan)
    """The agent-to-agent message faults (drops, delays, duplicates, partitions), one value from the command line
    (``cli.options.fault_plan``) to every process of the run; :func:`load` checks its partitions name robots
    that exist. Default: none."""
    figures: bool = False
    progress: bool = True
    round_timeout_ms: float = 2000.0
    control_overrides: tuple[tuple[str, Any], ...] = ()
    realtime_hz: float | None = None
    step_deadline_s: float = 60.0
    kills: tuple[tuple[int, int], ...] = ()
    """(robot id, step): the robot dies at the start of that step (memory: see the module docstring)."""
    step_budget_ms: float | None = None
    """Real-time budget of a step (``AgentTiming.step_budget_ns``); None: none."""


@dataclass
class Prepared:
    opts: RunOptions
    scenario: Scenario
    cfg: ControlConfig
    groups: list[int]
    out: Path
    steps: int
    faults: FaultPlan
    spec: MethodSpec
    """What the method is (``spec.decentralized``: Dec-LCT agents, else one central planner)."""


def prepare(opts: RunOptions) -> Prepared:
    """Validate options, load the scenario and config, create the run directory."""
    p = load(opts)
    p.out.mkdir(parents=True, exist_ok=True)
    return p


def load(opts: RunOptions) -> Prepared:
    """Validate options and load the scenario and config (what an agent process needs); creates nothing."""
    if opts.method not in METHODS:
        raise RunError(f"--method: must be one of {', '.join(METHODS)}, got {opts.method!r}")
    if opts.robots is not None and opts.robots < 2:
        raise RunError(f"--robots: need at least 2 robots, got {opts.robots}")
    if opts.steps is not None and opts.steps < 1:
        raise RunError(f"--steps: must be >= 1, got {opts.steps}")
    scenario = load_scenario(opts.scenario).with_overrides(robots=opts.robots, steps=opts.steps,
                                                           cov_scale=opts.cov_scale)
    check_initial_connectivity(scenario)
    overrides: dict[str, Any] = dict(opts.control_overrides)
    if opts.estimator is not None:
        overrides["estimator"] = opts.estimator
    if opts.sigma is not None:
        overrides.update(sigma_s=opts.sigma, sigma_o=opts.sigma, sigma_c=opts.sigma)
    cfg = control_config(scenario, overrides)
    opts = dataclasses.replace(opts, method=method_label(opts.method, cfg))
    spec = MethodSpec.for_method(opts.method, cfg)  # refuses a method the config cannot serve (dec-lct + measured)
    faults = opts.faults
    for part in faults.partitions:
        outside = sorted(r for g in part.groups for r in g if r >= scenario.n_robots)
        if outside:
            raise RunError(f"--partition {part.spec()}: robots {outside} do not exist ({scenario.n_robots} robots)")
    for rid, step in opts.kills:
        if not 0 <= rid < scenario.n_robots:
            raise RunError(f"--kill {rid}@{step}: no robot {rid} ({scenario.n_robots} robots)")
        if not 0 <= step < scenario.world.steps:
            raise RunError(f"--kill {rid}@{step}: step must lie in [0, {scenario.world.steps})")
    try:
        SimSettings(steps=scenario.world.steps, step_deadline_s=opts.step_deadline_s, realtime_hz=opts.realtime_hz)
    except ValueError as exc:
        raise RunError(f"--{str(exc).replace('_', '-')}") from None
    if not opts.round_timeout_ms > 0:
        raise RunError(f"--round-timeout-ms: must be > 0, got {opts.round_timeout_ms}")
    if opts.step_budget_ms is not None and not opts.step_budget_ms > 0:
        raise RunError(f"--step-budget-ms: must be > 0, got {opts.step_budget_ms}")
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = opts.out or Path("runs") / f"{scenario.name}-{opts.method}-s{opts.seed}-{stamp}"
    return Prepared(opts, scenario, cfg, [int(g) for g in group_of(scenario)], out, scenario.world.steps, faults,
                    spec)


def sim_settings(p: Prepared) -> SimSettings:
    """The sim server's pacing for this run (lockstep unless ``realtime_hz``)."""
    return SimSettings(steps=p.steps, step_deadline_s=p.opts.step_deadline_s, realtime_hz=p.opts.realtime_hz)


def lockstep(p: Prepared) -> bool:
    """Lockstep simulation (no ``--realtime``): the channel closes rounds, no early close."""
    return p.opts.realtime_hz is None


def budget_ns(opts: RunOptions) -> int | None:
    return None if opts.step_budget_ms is None else int(opts.step_budget_ms * 1e6)


def make_cores(p: Prepared, rids: list[int]) -> list[AgentCore]:
    timing = AgentTiming(round_timeout_ns=int(p.opts.round_timeout_ms * 1e6), early_close=not lockstep(p),
                         step_budget_ns=budget_ns(p.opts))
    return [AgentCore(r, p.groups[r], len(p.groups), p.cfg, p.opts.method, timing) for r in rids]


async def _run_memory(p: Prepared) -> tuple[list[StepRecord], dict[str, Any]]:
    bus = MemoryBus()
    ns = fresh_namespace(prefix="mem")
    sim_t = MemoryTransport(bus, "sim")
    node_t = MemoryTransport(bus, "agents")
    node_ts = [node_t]
    kills: dict[int, list[int]] = {}
    for rid, step in p.opts.kills:
        kills.setdefault(step, []).append(rid)
    host_of: dict[int, AgentHost] = {}
    writer = RunDirWriter(p.out)
    progress = Progress(p.steps, f"{p.scenario.name} {p.opts.method} (memory)", enabled=p.opts.progress)
    recorder = McapRecorder(p.out / "recording.mcap", scenario_meta(p.scenario, p.opts.seed, p.opts.method))

    def kill(step: int) -> None:
        for rid in kills.get(step, ()):
            if rid in host_of:
                host_of[rid].kill(rid)

    def on_step(rec: StepRecord) -> None:
        recorder.write_step(rec, rec.telemetry)
        progress.update(rec)
        kill(rec.step + 1)  # before the sim starts the next step (it freezes the robot then)

    sim = SimServer(p.scenario, p.opts.seed, sim_t, ns, sim_settings(p), writer, on_step=on_step)
    for rid, step in p.opts.kills:
        sim.kill_at(step, rid)
    writer.write_run_json({"namespace": ns, "transport": "memory", "endpoints": [], "robot_ids": list(range(
        len(p.groups))), "scenario": p.scenario.name, "method": p.opts.method, "seed": p.opts.seed,
        "wire_version": Message.VERSION})
    hosts: list[AgentHost] = []
    planner: PlannerNode | None = None
    rids = list(range(len(p.groups)))
    if p.spec.decentralized:
        # a token on the bus never flaps (no reconnects): a withdrawn one is a lost robot at once
        host = AgentHost(make_cores(p, rids), node_t, ns, peer_lost_grace_s=0.0, faults=p.faults,
                         seed=p.opts.seed, close_rounds=lockstep(p))
        hosts.append(host)
        host_of.update(dict.fromkeys(rids, host))
        await host.start()
        work, name = host.run(), f"agent host (robots {rids[0]}..{rids[-1]})"
    else:
        planner = PlannerNode(p.cfg, p.opts.method, p.groups, node_t, ns)
        await planner.start()
        work, name = planner.run(p.steps), "planner"
    stopping = asyncio.Event()
    try:
        async with task_scope() as scope:  # the worker and the sim: a failure of either ends both
            worker = scope.start(_worker(work, name, stopping), name=name)
            kill(0)
            sim_task = scope.start(sim.run(), name="sim")
            try:
                records = await sim_task
            finally:
                stopping.set()  # a worker failing from here on fails at shutdown
                for host in hosts:
                    host.stop()
            await asyncio.wait({worker}, timeout=1.0)  # let it end on its own (a host stops at its next turn)
    finally:
        for host in hosts:
            await host.close()
        writer.close()
        recorder.close()
        progress.close()
    drop_logs = [sim.drops, *(h.drops for h in hosts), *([planner.drops] if planner is not None else [])]
    stats = {
        "messages_sent": sim_t.stats.messages_sent + sum(t.stats.messages_sent for t in node_ts),
        "messages_dropped_fault": int(sum(h.channel.stats.fault_dropped for h in hosts)),
        "bad_messages_dropped": sum(d.total for d in drop_logs),
        "bad_messages_by_reason": merge_counts(*(d.counts() for d in drop_logs)),
        "extra": {"killed_robots": sorted(r for h in hosts for r in h.killed),
                  "peers_lost": int(sum(h.stats.peers_lost for h in hosts)), "agent_hosts": len(hosts),
                  "channel": channel_summary(hosts)},
    }
    return records, stats


def channel_summary(hosts: list[AgentHost]) -> dict[str, int]:
    """The channels' counters over the hosts (``summary.json`` ``extra.channel``)."""
    keys = ("offered", "out_of_range", "fault_dropped", "delayed", "duplicated", "delivered", "rounds_closed")
    return {k: int(sum(getattr(h.channel.stats, k) for h in hosts)) for k in keys}


class AgentCrashed(RuntimeError):
    """An agent host or the planner raised: the run stops there rather than go on with robots silent."""


async def _worker(work: Coroutine[Any, Any, None], name: str, stopping: asyncio.Event) -> None:
    """Run an agent host or the planner beside the sim. A failure before ``stopping`` is set raises
    :class:`AgentCrashed` with the worker's exception as its cause, and the scope cancels the sim (before, the
    failure was swallowed at shutdown and the sim applied u = 0 to the dead robots for the rest of the run); a
    failure once the sim is done is a warning on stderr (the run is complete)."""
    try:
        await work
    except Exception as exc:  # not a CancelledError (a BaseException)
        if stopping.is_set():
            print(f"warning: {name} failed at shutdown: {type(exc).__name__}: {exc}", file=sys.stderr)
            return
        raise AgentCrashed(f"an agent process task failed: {type(exc).__name__}: {exc}") from exc


def run_memory(opts: RunOptions) -> dict[str, Any]:
    """Run one in-memory experiment; return the summary (also written to summary.json)."""
    p = prepare(opts)
    t0 = time.perf_counter()
    records, stats = run_virtual(_run_memory(p))
    return finish(p, records, stats, "memory", time.perf_counter() - t0)


def finish(p: Prepared, records: list[StepRecord], stats: dict[str, Any], transport: str,
           wall_s: float) -> dict[str, Any]:
    """Write summary.json (and figures); return the summary."""
    diag_keys = ("tree_fallback", "half_split_partners", "timeouts", "anchored", "admm_rounds", "uncertified",
                 "deadline_answer")
    fallbacks = {k: int(sum(1 for r in records if any(d.get(k, 0) for d in r.diags.values())))
                 for k in diag_keys}
    answers, answers_by_robot = answer_counts(records, len(p.groups))
    deadlines_fired = int(sum(d.get("timeouts", 0) for r in records for d in r.diags.values()))
    by_reason = stats.get("bad_messages_by_reason")
    if by_reason is None:  # agents in other processes: their counters ride in the commands' diagnostics
        by_reason = merge_counts(dict(stats.get("sim_drops_by_reason", {})), agent_drops_by_reason(records))
    meta = RunMeta(scenario=p.scenario.name, method=p.opts.method, transport=transport, seed=p.opts.seed,
                   n_robots=len(p.groups), messages_sent=int(stats.get("messages_sent", 0)),
                   bad_messages_dropped=int(stats.get("bad_messages_dropped", 0)),
                   extra={
                       "estimator": p.cfg.estimator, "sigma": [p.cfg.sigma_s, p.cfg.sigma_o, p.cfg.sigma_c],
                       "graph": p.cfg.graph, "radio_los": p.scenario.radio.los, "los_radius_m": p.cfg.los_radius_m,
                       "conn_split": p.cfg.conn_split,
                       "steps_requested": p.steps, "wall_s": wall_s,
                       "messages_dropped_by_fault": int(stats.get("messages_dropped_fault", 0)),
                       "fallback_steps": fallbacks,
                       "answers": answers,
                       "answers_by_robot": answers_by_robot,
                       "rounds_per_step": _rounds_per_step(records),
                       "bad_messages_by_reason": dict(by_reason),
                       "disconnected_steps_global": sum(1 for r in records
                                                        if r.metrics.lambda2 <= DISCONNECTED_TOL),
                       "disconnected_steps_subgroup": sum(1 for r in records
                                                          if r.metrics.lambda2_min_subgroup <= DISCONNECTED_TOL),
                       "kills": [list(k) for k in p.opts.kills],
                       "round_deadlines_fired": deadlines_fired,
                       "rounds_closed_by_shell": int(sum(d.get("rounds_closed_by_shell", 0) for r in records
                                                         for d in r.diags.values())),
                       "beacon_copies": p.cfg.beacon_copies,
                       "beacon_loss": p.faults.drop ** p.cfg.beacon_copies,
                       "admm_rounds_median": _median([max((d.get("admm_rounds", 0) for d in r.diags.values()),
                                                          default=0) for r in records]),
                       "faults": _faults_json(p.faults),
                       **_nees_summary(records),
                       **dict(stats.get("extra", {})),
                   })
    final = records[-1].truth_after if records else np.zeros((len(p.groups), 2))
    summary = summarize([r.metrics for r in records], [r.extras for r in records], meta, final)
    replace_text(p.out / "summary.json", json.dumps(_jsonable(summary), indent=2) + "\n")
    if p.opts.figures and records:
        render_figures(p, records)
    return summary


ANSWERS = ("certified", "uncertified", "deadline", "anchored", "other", "missing")
"""How a robot's command of a step was obtained (summary.json ``answers``, docs/algorithms.md "The certified
answer"): the split ledger's answer satisfying its shares (certified) or not (uncertified), an answer cut short
by the step budget (deadline; also counted as certified or uncertified), the anchored split without a ledger,
anything else (own copy, nominal methods), or no command at all (missing: the sim's u = 0 stand-in)."""


def answer_counts(records: list[StepRecord], n: int) -> tuple[dict[str, int], dict[str, dict[str, int]]]:
    """Robot-steps per answer kind, in total and per robot (keys are robot ids as strings, for JSON)."""
    per = {r: dict.fromkeys(ANSWERS, 0) for r in range(n)}
    for rec in records:
        for r in rec.missing:
            per[r]["missing"] += 1
        for r, d in rec.diags.items():
            kind = "certified" if d.get("certified") else "uncertified" if d.get("uncertified") else \
                "anchored" if d.get("anchored") else "other"
            per[int(r)][kind] += 1
            if d.get("deadline_answer"):
                per[int(r)]["deadline"] += 1
    total = {k: sum(c[k] for c in per.values()) for k in ANSWERS}
    return total, {str(r): c for r, c in per.items()}


def step_rounds(diag: Mapping[str, float]) -> float:
    """The message rounds one robot used in a step: its ``step_rounds`` diagnostic (the beacon, the tree rounds
    before C-ADMM and C-ADMM's; overlapped tree rounds are C-ADMM rounds); older recordings: 1 + tree + C-ADMM."""
    if "step_rounds" in diag:
        return float(diag["step_rounds"])
    return 1.0 + float(diag.get("tree_rounds", 0)) + float(diag.get("admm_rounds", 0))


def _rounds_per_step(records: list[StepRecord]) -> dict[str, float | None]:
    """Message rounds of a step (the most any robot used): median and max."""
    per = [max((step_rounds(d) for d in r.diags.values()), default=0.0) for r in records if r.diags]
    return {"median": _median([float(v) for v in per]), "max": float(max(per)) if per else None}


def _faults_json(plan: FaultPlan) -> dict[str, Any] | None:
    return None if plan.is_noop else dict(plan.to_dict())


def agent_drops_by_reason(records: list[StepRecord]) -> dict[str, int]:
    """``{reason: count}`` of the agents' validation drops, from the cumulative ``host_drop_<reason>``
    counters in their commands' diagnostics (the latest value each robot reported, summed over robots)."""
    latest: dict[str, dict[int, float]] = {}
    for r in records:
        for rid, d in r.diags.items():
            for key, value in d.items():
                if key.startswith(DROP_DIAG_PREFIX):
                    per_robot = latest.setdefault(key[len(DROP_DIAG_PREFIX):], {})
                    per_robot[rid] = max(per_robot.get(rid, 0.0), float(value))
    return merge_counts({k: int(sum(v.values())) for k, v in latest.items()})


def render_figures(p: Prepared, records: list[StepRecord], at: tuple[int, ...] | None = None) -> None:
    from sim_server import figures  # matplotlib: only when figures are asked for

    fig_dir = p.out / "figures"
    fig_dir.mkdir(exist_ok=True)
    names = [g.name for g in p.scenario.groups]
    obstacles = np.asarray(p.scenario.world.obstacles, dtype=np.float64).reshape(-1, 2)
    steps = at or (0, len(records) // 2, len(records) - 1)
    for k in sorted(set(steps)):
        r = records[min(k, len(records) - 1)]
        figures.fig2_snapshot(r.truth_after, np.asarray(p.groups), names, obstacles,
                              p.scenario.world.obstacle_radius_m, r.edges, r.targets,
                              fig_dir / f"fig2_step{r.step:04d}.png",
                              title=f"{p.scenario.name} {p.opts.method}, step {r.step}")
    from sim_server.rundir import load_metrics_csv

    figures.fig3_metrics({p.opts.method: load_metrics_csv(p.out / "metrics.csv")}, fig_dir / "fig3_metrics.png",
                         title=f"{p.scenario.name} seed {p.opts.seed}")


def _nees_summary(records: list[StepRecord]) -> dict[str, float | None]:
    """Estimator consistency over the run: mean and worst NEES, and the mean of the per-step means."""
    allv = np.concatenate([r.nees for r in records]) if records else np.zeros(0)
    if not allv.size:
        return {"nees_mean": None, "nees_max": None, "nees_step_mean_max": None}
    step_means = [float(np.mean(r.nees)) for r in records if r.nees.size]
    return {"nees_mean": float(np.mean(allv)), "nees_max": float(np.max(allv)),
            "nees_step_mean_max": float(np.max(step_means))}


def _median(v: list[float]) -> float | None:
    return float(np.median(v)) if v else None


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def config_error_exit(exc: Exception) -> int:
    print(f"swarm: error: {exc}", file=sys.stderr)
    return 2


__all__ = ["ConfigError", "RunError", "RunOptions", "finish", "load", "prepare", "run_memory", "sim_settings"]
