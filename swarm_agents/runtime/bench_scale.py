"""``swarm bench scale``: dec-lct and central-lct in memory at N = 48, 200, 1000 on the generated grid scenario.

One run, each configuration in a child process of its own (so its peak memory is its own): the generated
``grid`` scenario at every N (docs/algorithms.md, "Scenarios for N robots"), feasible at rest, so the rows time
the method and not the slack fallback. Per configuration: steps/s (steps over the run's wall time) and the
median step's wall time, CPU per robot per step (the child's CPU time, sim and recording included, over
N x steps), message rounds per step (summary.json ``rounds_per_step``, median), messages per robot per step
(``messages_sent`` over N x steps), the child's peak RSS (``ru_maxrss``), and the steps with a slack (infeasible)
answer or a disconnected graph. ``--zenoh`` adds dec-lct over Zenoh (router topology) with ``--zenoh-robots``
robots, ``--agents-per-process`` to a process (default 200 in 8 processes of 25): its CPU counts the child's
processes too and its memory is the largest agent process's. Progress on stderr, a markdown table on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from . import benches

METHODS = ("dec-lct", "central-lct")
SCENARIO = "grid"
_ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Config:
    """One measured run."""

    method: str
    robots: int
    steps: int
    seed: int = 0
    scenario: str = SCENARIO
    agents_per_process: int | None = None
    """None: in memory; else over Zenoh with this many robots per agent process."""


def _cpu_s(who: int) -> float:
    u = resource.getrusage(who)
    return u.ru_utime + u.ru_stime


def measure(cfg: Config) -> dict[str, Any]:
    """Run ``cfg`` in this process and return its figures (module docstring); writes into a temporary directory."""
    from .launcher import LaunchOptions, run_zenoh
    from .run import RunOptions, run_memory

    cpu0 = _cpu_s(resource.RUSAGE_SELF) + _cpu_s(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="swarm-bench-scale-") as tmp:
        opts = RunOptions(scenario=cfg.scenario, method=cfg.method, robots=cfg.robots, steps=cfg.steps,
                          seed=cfg.seed, out=Path(tmp) / "run", progress=True,
                          round_timeout_ms=2000.0 if cfg.agents_per_process is None else 60000.0,
                          step_deadline_s=600.0)
        if cfg.agents_per_process is None:
            summary = run_memory(opts)
        else:
            summary = run_zenoh(opts, LaunchOptions(agents_per_process=cfg.agents_per_process))
    total_s = time.perf_counter() - t0
    cpu = _cpu_s(resource.RUSAGE_SELF) + _cpu_s(resource.RUSAGE_CHILDREN) - cpu0
    n, steps = cfg.robots, int(summary.get("steps_completed") or 0)
    rps = summary.get("rounds_per_step") or {}
    peak = summary.get("agent_peak_rss_mb") if cfg.agents_per_process else None
    return {
        "wall_s": float(summary.get("wall_s") or total_s), "total_s": total_s, "steps": steps,
        "step_wall_s_median": summary.get("step_wall_s_median"),
        "cpu_s": cpu, "cpu_per_robot_step_s": cpu / max(1, n * steps),
        "rounds_per_step": rps.get("median"),
        "messages_per_robot_step": float(summary.get("messages_sent") or 0) / max(1, n * steps),
        "peak_mb": float(peak) if peak is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "slack_steps": summary.get("infeasible_steps"), "disconnected_steps": summary.get("disconnected_steps"),
        "collisions": summary.get("collisions"),
    }


def run_child(cfg: Config, timeout_s: float | None = None) -> dict[str, Any]:
    """:func:`measure` in a fresh ``python -m swarm_agents.runtime.bench_scale --child`` process (its stderr, the
    run's progress, is ours)."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join(p for p in (str(_ROOT), os.environ.get("PYTHONPATH", "")) if p)}
    proc = subprocess.run([sys.executable, "-m", "swarm_agents.runtime.bench_scale", "--child",
                           json.dumps(asdict(cfg))], stdout=subprocess.PIPE, stderr=None, env=env, text=True,
                          timeout=timeout_s, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"bench scale: {cfg.method} N={cfg.robots} failed (exit {proc.returncode})")
    result: dict[str, Any] = json.loads(lines[-1])
    return result


def _fmt(v: object, spec: str) -> str:
    return "-" if v is None else format(v, spec)


HEADER = ("| method | transport | N | steps | steps/s | steps / CPU s | median step ms | CPU ms / robot / step "
          "| rounds / step | messages / robot / step | peak MB | slack steps | disconnected steps |")


def row(cfg: Config, r: dict[str, Any]) -> str:
    transport = "memory" if cfg.agents_per_process is None else \
        f"zenoh, {-(-cfg.robots // cfg.agents_per_process)} x {cfg.agents_per_process}"
    rate = r["steps"] / r["wall_s"] if r["wall_s"] > 0 else None
    step_ms = None if r["step_wall_s_median"] is None else r["step_wall_s_median"] * 1e3
    per_cpu = r["steps"] / r["cpu_s"] if r["cpu_s"] > 0 else None
    cells = [cfg.method, transport, str(cfg.robots), str(r["steps"]), _fmt(rate, ".3g"), _fmt(per_cpu, ".3g"),
             _fmt(step_ms, ".0f"), f"{r['cpu_per_robot_step_s'] * 1e3:.2f}", _fmt(r["rounds_per_step"], ".0f"),
             f"{r['messages_per_robot_step']:.1f}", f"{r['peak_mb']:.0f}", _fmt(r["slack_steps"], "d"),
             _fmt(r["disconnected_steps"], "d")]
    return "| " + " | ".join(cells) + " |"


def bench_scale(ns: tuple[int, ...] = (48, 200, 1000), steps: int = 5, methods: tuple[str, ...] = METHODS,
                zenoh: bool = False, zenoh_robots: int = 200, agents_per_process: int = 25) -> str:
    configs = [Config(m, n, steps) for m in methods for n in ns]
    if zenoh:
        configs.append(Config("dec-lct", zenoh_robots, steps, agents_per_process=agents_per_process))
    lines = [f"{SCENARIO} scenario (generated per N), seed 0, {steps} lockstep steps per configuration, each in a "
             "child process", "", HEADER, "|" + "---|" * HEADER.count(" | ") + "---|"]
    results: dict[Config, dict[str, Any]] = {}
    for cfg in configs:
        where = "memory" if cfg.agents_per_process is None else f"zenoh {cfg.agents_per_process}/process"
        print(f"bench scale: {cfg.method} N={cfg.robots} ({where}), {steps} steps ...", file=sys.stderr, flush=True)
        results[cfg] = r = run_child(cfg)
        print(f"bench scale: {cfg.method} N={cfg.robots}: {r['steps']} steps in {r['wall_s']:.1f} s, CPU "
              f"{r['cpu_s']:.1f} s, peak {r['peak_mb']:.0f} MB", file=sys.stderr, flush=True)
        lines.append(row(cfg, r))
    lines.append("")
    lo, hi = min(ns), max(ns)
    for m in methods if hi > lo else ():
        ratio = results[Config(m, hi, steps)]["cpu_per_robot_step_s"] / results[Config(m, lo, steps)][
            "cpu_per_robot_step_s"]
        lines.append(f"{m}: CPU per robot per step at N = {hi} is {ratio:.2f}x that at N = {lo}.")
    lines.append("CPU: the child's user + system time (the sim, the metrics and the recording included; over Zenoh "
                 "also its router, sim and agent processes, their start-up included); peak MB: the child's peak "
                 "RSS (over Zenoh the largest agent process's); steps/s: steps over the run's wall time, the first "
                 "step (solver set-up) included; steps / CPU s: the rate of one idle core (in memory everything "
                 "runs in one thread).")
    return "\n".join(lines)


def _ints(text: str) -> tuple[int, ...]:
    try:
        out = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a comma list of integers, got {text!r}") from None
    if not out or min(out) < 2:
        raise argparse.ArgumentTypeError(f"expected robot counts >= 2, got {text!r}")
    return out


def _methods(text: str) -> tuple[str, ...]:
    out = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [m for m in out if m not in METHODS]
    if not out or bad:
        raise argparse.ArgumentTypeError(f"expected a comma list of {', '.join(METHODS)}, got {text!r}")
    return out


def _command(args: argparse.Namespace) -> int:
    from sim_server.scenario import ScenarioError, load_scenario

    if args.steps < 1:
        return benches.error(f"--steps: must be >= 1, got {args.steps}")
    try:  # a request the generator refuses is a one-line error before anything runs
        for n in (*args.ns, *((args.zenoh_robots,) if args.zenoh else ())):
            load_scenario(SCENARIO).with_overrides(robots=n)
    except ScenarioError as err:
        return benches.error(str(err))
    print(bench_scale(args.ns, args.steps, args.methods, args.zenoh, args.zenoh_robots, args.agents_per_process))
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``swarm bench scale [--ns 48,200,1000] [--steps 5] [--methods dec-lct,central-lct] [--zenoh]``."""
    p = benches.add_bench_parser(sub, "scale", __doc__, _command)
    p.add_argument("--ns", type=_ints, default=(48, 200, 1000), help="robot counts (default 48,200,1000)")
    p.add_argument("--steps", type=int, default=5, help="steps per configuration (default 5)")
    p.add_argument("--methods", type=_methods, default=METHODS, help="comma list (default dec-lct,central-lct)")
    p.add_argument("--zenoh", action="store_true", help="also dec-lct over Zenoh (--zenoh-robots in processes of "
                   "--agents-per-process)")
    p.add_argument("--zenoh-robots", type=int, default=200, help="robots of the Zenoh run (default 200)")
    p.add_argument("--agents-per-process", type=int, default=25, help="robots per agent process (default 25)")


def _child(argv: list[str]) -> int:
    cfg = Config(**json.loads(argv[1]))
    print(json.dumps(measure(cfg)), flush=True)
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        sys.exit(_child(sys.argv[1:]))
    print(bench_scale())
