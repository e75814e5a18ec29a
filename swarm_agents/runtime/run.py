"""One run end to end: scenario + method -> run directory (ARCHITECTURE.md 6).

``run_memory`` puts the sim server and either the agents (``dec-lct``) or the central planner (every other
method) on one in-memory bus in one process, on a virtual-time event loop (deterministic; delays cost no
wall time). The Zenoh launcher (:mod:`launcher`) reuses :func:`prepare` and :func:`finish`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import datetime as _dt
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim_server.recording import McapRecorder, scenario_meta
from sim_server.rundir import RunDirWriter, RunMeta, summarize
from sim_server.scenario import Scenario, check_initial_connectivity, group_of, load_scenario
from sim_server.server import SimServer, SimSettings, StepRecord
from swarm_agents.core.agent import AgentCore, AgentTiming
from swarm_agents.core.config import METHODS, ConfigError, ControlConfig
from transport.fault import FaultPlan, FaultyTransport
from transport.keyexpr import fresh_namespace, is_agent_to_agent
from transport.memory import MemoryBus, MemoryTransport

from .host import AgentHost
from .planner_node import PlannerNode
from .progress import Progress
from .setup import control_config
from .vclock import run_virtual


class RunError(ValueError):
    """A user-facing problem with run options (one line, says what to do)."""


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
    drop: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate: float = 0.0
    figures: bool = False
    progress: bool = True
    round_timeout_ms: float = 2000.0
    control_overrides: tuple[tuple[str, Any], ...] = ()
    realtime_hz: float | None = None
    step_deadline_s: float = 60.0


@dataclass
class Prepared:
    opts: RunOptions
    scenario: Scenario
    cfg: ControlConfig
    groups: list[int]
    out: Path
    steps: int
    faults: FaultPlan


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
    try:
        faults = FaultPlan(drop=opts.drop, delay_ms=opts.delay_ms, jitter_ms=opts.jitter_ms,
                           duplicate=opts.duplicate)
    except ValueError as exc:
        raise RunError(f"fault options: {exc}") from None
    try:
        SimSettings(steps=scenario.world.steps, step_deadline_s=opts.step_deadline_s, realtime_hz=opts.realtime_hz)
    except ValueError as exc:
        raise RunError(f"--{str(exc).replace('_', '-')}") from None
    if not opts.round_timeout_ms > 0:
        raise RunError(f"--round-timeout-ms: must be > 0, got {opts.round_timeout_ms}")
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = opts.out or Path("runs") / f"{scenario.name}-{opts.method}-s{opts.seed}-{stamp}"
    return Prepared(opts, scenario, cfg, [int(g) for g in group_of(scenario)], out, scenario.world.steps, faults)


def sim_settings(p: Prepared) -> SimSettings:
    """The sim server's pacing for this run (lockstep unless ``realtime_hz``)."""
    return SimSettings(steps=p.steps, step_deadline_s=p.opts.step_deadline_s, realtime_hz=p.opts.realtime_hz)


def make_cores(p: Prepared, rids: list[int]) -> list[AgentCore]:
    timing = AgentTiming(round_timeout_ns=int(p.opts.round_timeout_ms * 1e6))
    return [AgentCore(r, p.groups[r], len(p.groups), p.cfg, p.opts.method, timing) for r in rids]


async def _run_memory(p: Prepared) -> tuple[list[StepRecord], dict[str, Any]]:
    bus = MemoryBus()
    ns = fresh_namespace(prefix="mem")
    sim_t = MemoryTransport(bus, "sim")
    node_t: Any = MemoryTransport(bus, "agents")
    if not p.faults.is_noop:
        node_t = FaultyTransport(node_t, p.faults, seed=p.opts.seed, applies_to=is_agent_to_agent)
    writer = RunDirWriter(p.out)
    progress = Progress(p.steps, f"{p.scenario.name} {p.opts.method} (memory)", enabled=p.opts.progress)
    recorder = McapRecorder(p.out / "recording.mcap", scenario_meta(p.scenario, p.opts.seed, p.opts.method))

    def on_step(rec: StepRecord) -> None:
        recorder.write_step(rec, rec.telemetry)
        progress.update(rec)

    sim = SimServer(p.scenario, p.opts.seed, sim_t, ns, sim_settings(p), writer, on_step=on_step)
    writer.write_run_json({"namespace": ns, "transport": "memory", "endpoints": [], "robot_ids": list(range(
        len(p.groups))), "scenario": p.scenario.name, "method": p.opts.method, "seed": p.opts.seed})
    host: AgentHost | None = None
    if p.opts.method == "dec-lct":
        host = AgentHost(make_cores(p, list(range(len(p.groups)))), node_t, ns)
        await host.start()
        worker = asyncio.create_task(host.run())
    else:
        planner = PlannerNode(p.cfg, p.opts.method, p.groups, node_t, ns)
        await planner.start()
        worker = asyncio.create_task(planner.run(p.steps))
    try:
        records = await sim.run()
    finally:
        if host is not None:
            host.stop()
        worker.cancel()
        with contextlib_suppress():
            await worker
        if host is not None:
            await host.close()
        writer.close()
        recorder.close()
        progress.close()
    stats = {
        "messages_sent": sim_t.stats.messages_sent + node_t.stats.messages_sent,
        "messages_dropped_fault": int(getattr(node_t.stats, "dropped_by_fault", 0)),
        "bad_messages_dropped": sim.drops.total + (host.drops.total if host else 0),
        "missing_commands": sim.stats.missing_commands,
    }
    return records, stats


class contextlib_suppress:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> bool:
        return True


def run_memory(opts: RunOptions) -> dict[str, Any]:
    """Run one in-memory experiment; return the summary (also written to summary.json)."""
    p = prepare(opts)
    t0 = time.perf_counter()
    records, stats = run_virtual(_run_memory(p))
    return finish(p, records, stats, "memory", time.perf_counter() - t0)


def finish(p: Prepared, records: list[StepRecord], stats: dict[str, Any], transport: str,
           wall_s: float) -> dict[str, Any]:
    """Write summary.json (and figures); return the summary."""
    diag_keys = ("tree_fallback", "half_split_partners", "timeouts", "anchored", "admm_rounds")
    fallbacks = {k: int(sum(1 for r in records if any(d.get(k, 0) for d in r.diags.values())))
                 for k in diag_keys}
    deadlines_fired = int(sum(d.get("timeouts", 0) for r in records for d in r.diags.values()))
    meta = RunMeta(scenario=p.scenario.name, method=p.opts.method, transport=transport, seed=p.opts.seed,
                   n_robots=len(p.groups), messages_sent=int(stats.get("messages_sent", 0)),
                   bad_messages_dropped=int(stats.get("bad_messages_dropped", 0)),
                   extra={
                       "estimator": p.cfg.estimator, "sigma": [p.cfg.sigma_s, p.cfg.sigma_o, p.cfg.sigma_c],
                       "steps_requested": p.steps, "wall_s": wall_s,
                       "messages_dropped_by_fault": int(stats.get("messages_dropped_fault", 0)),
                       "missing_commands": int(stats.get("missing_commands", 0)),
                       "fallback_steps": fallbacks,
                       "round_deadlines_fired": deadlines_fired,
                       "admm_rounds_median": _median([max((d.get("admm_rounds", 0) for d in r.diags.values()),
                                                          default=0) for r in records]),
                       "faults": dataclasses.asdict(p.faults) if not p.faults.is_noop else None,
                       **_nees_summary(records),
                       **dict(stats.get("extra", {})),
                   })
    final = records[-1].truth_after if records else np.zeros((len(p.groups), 2))
    summary = summarize([r.metrics for r in records], [r.extras for r in records], meta, final)
    (p.out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    if p.opts.figures and records:
        render_figures(p, records)
    return summary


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
