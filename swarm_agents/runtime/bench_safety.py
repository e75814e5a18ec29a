"""``swarm bench safety``: collisions and connectivity over seeds x estimator x method (issue: Kalman).

Runs paper48 (raw estimator, the paper's per-step noise) and paper48-kf (actuation noise, Kalman estimate)
with dec-lct and mccst over several seeds in memory, and tabulates per configuration: collisions, steps
with a negative safety margin, min lambda2 (global and subgroup), final task distance, mean perturbation,
and the estimator's mean NEES. Every run directory is kept under ``--out`` for ``swarm report``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from . import benches
from .run import RunOptions, run_memory

CONFIGS = (("raw", "paper48"), ("kalman", "paper48-kf"))


Job = tuple[str, str, int]  # (scenario, method, seed)


def _run_one(job: Job, steps: int | None, out: Path) -> tuple[dict[str, Any], float]:
    """Run one configuration; return its summary and the wall seconds it took."""
    scenario, method, seed = job
    t0 = time.perf_counter()
    s = run_memory(RunOptions(scenario=scenario, method=method, seed=seed, steps=steps, progress=False,
                              out=_run_dir(out, job), transport="memory"))
    return s, time.perf_counter() - t0


def _run_dir(out: Path, job: Job) -> Path:
    scenario, method, seed = job
    return out / f"{scenario}-{method}-s{seed}"


def _finished(out: Path, job: Job, steps: int | None) -> dict[str, Any] | None:
    """The summary of a complete earlier run of ``job`` under ``out`` (same step count), if there is one."""
    path = _run_dir(out, job) / "summary.json"
    try:
        s: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    requested = s.get("steps_requested")
    complete = requested is not None and s.get("steps_completed") == requested
    return s if complete and (steps is None or requested == steps) else None


def bench_safety(seeds: int = 10, methods: tuple[str, ...] = ("dec-lct", "mccst"), steps: int | None = None,
                 out: Path = Path("runs/bench-safety"), progress: bool = True, workers: int = 1,
                 resume: bool = True) -> str:
    """Run every (scenario, method, seed) and return the markdown table. ``workers`` > 1 runs configurations
    in parallel processes (each single-threaded); ``resume`` reuses complete run directories under ``out``."""
    jobs: list[Job] = [(sc, m, seed) for _est, sc in CONFIGS for m in methods for seed in range(seeds)]
    rows: dict[Job, dict[str, Any]] = {}
    todo: list[Job] = []
    for job in jobs:
        done = _finished(out, job, steps) if resume else None
        if done is not None:
            rows[job] = done
        else:
            todo.append(job)
    if progress and rows:
        print(f"[bench safety] reusing {len(rows)} complete runs under {out}", file=sys.stderr, flush=True)

    def report(job: Job, s: dict[str, Any], wall: float) -> None:
        rows[job] = s
        if progress:
            print(f"[bench safety] {len(rows)}/{len(jobs)} {job[0]} {job[1]} seed {job[2]}: {wall:.0f} s, "
                  f"collisions {s['collisions']}, negative-margin steps {s['steps_negative_margin']}, "
                  f"min lambda2 {s['min_lambda2']:.4f}", file=sys.stderr, flush=True)

    if workers <= 1:
        for job in todo:
            report(job, *_run_one(job, steps, out))
    else:
        os.environ.update({k: "1" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")})
        with concurrent.futures.ProcessPoolExecutor(workers) as pool:
            started = {pool.submit(_run_one, job, steps, out): job for job in todo}
            for fut in concurrent.futures.as_completed(started):
                report(started[fut], *fut.result())
    return table([rows[j] for j in jobs])


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| estimator | scenario | method | seeds | collisions (total) | seeds with collisions | negative-margin "
            "steps (total) | min lambda2 | min lambda2 subgroup | disconnected steps (total) | final task distance "
            "(median) | mean perturbation (median) | NEES mean |")
    lines = [head, "|" + "---|" * 13]
    keys = sorted({(r["estimator"], r["scenario"], r["method"]) for r in rows})
    for est, sc, m in keys:
        rs = [r for r in rows if (r["estimator"], r["scenario"], r["method"]) == (est, sc, m)]
        nees = [r["nees_mean"] for r in rs if r.get("nees_mean") is not None]
        lines.append(
            f"| {est} | {sc} | {m} | {len(rs)} | {sum(r['collisions'] for r in rs)} | "
            f"{sum(1 for r in rs if r['collisions'])} | {sum(r['steps_negative_margin'] for r in rs)} | "
            f"{min(r['min_lambda2'] for r in rs):.4f} | {min(r['min_lambda2_subgroup'] for r in rs):.3f} | "
            f"{sum(r['disconnected_steps'] for r in rs)} | "
            f"{statistics.median(r['final_task_distance'] for r in rs):.3f} | "
            f"{statistics.median(r['mean_perturbation'] for r in rs):.4f} | "
            f"{(statistics.fmean(nees) if nees else float('nan')):.2f} |")
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``swarm bench safety [--seeds N] [--quick] [--workers W]``."""
    p = benches.add_bench_parser(sub, "safety", __doc__, _command)
    benches.add_seeds(p)
    benches.add_quick(p)
    benches.add_workers(p)


def _command(args: argparse.Namespace) -> int:
    if args.workers < 1:
        return benches.error(f"--workers must be >= 1, got {args.workers}")
    print(bench_safety(seeds=2 if args.quick else (args.seeds or 10), workers=args.workers))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m swarm_agents.runtime.bench_safety")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--methods", default="dec-lct,mccst")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--out", type=Path, default=Path("runs/bench-safety"))
    ap.add_argument("--workers", type=int, default=1, help="configurations run in parallel processes")
    ap.add_argument("--fresh", action="store_true", help="rerun configurations that have a complete run dir")
    a = ap.parse_args(argv)
    print(bench_safety(a.seeds, tuple(a.methods.split(",")), a.steps, a.out, workers=a.workers, resume=not a.fresh))
    return 0


if __name__ == "__main__":
    sys.exit(main())
