"""``swarm bench safety``: collisions and connectivity over seeds x estimator x method (issue: Kalman).

Runs paper48 (raw estimator, the paper's per-step noise) and paper48-kf (actuation noise, Kalman estimate)
with dec-lct and mccst over several seeds in memory, and tabulates per configuration: collisions, steps
with a negative safety margin, min lambda2 (global and subgroup), final task distance, mean perturbation,
and the estimator's mean NEES. Every run directory is kept under ``--out`` for ``swarm report``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from .run import RunOptions, run_memory

CONFIGS = (("raw", "paper48"), ("kalman", "paper48-kf"))


def bench_safety(seeds: int = 10, methods: tuple[str, ...] = ("dec-lct", "mccst"), steps: int | None = None,
                 out: Path = Path("runs/bench-safety"), progress: bool = True) -> str:
    rows: list[dict[str, Any]] = []
    for _estimator, scenario in CONFIGS:
        for method in methods:
            for seed in range(seeds):
                t0 = time.perf_counter()
                s = run_memory(RunOptions(scenario=scenario, method=method, seed=seed, steps=steps, progress=False,
                                          out=out / f"{scenario}-{method}-s{seed}", transport="memory"))
                rows.append(s)
                if progress:
                    print(f"[bench safety] {scenario} {method} seed {seed}: {time.perf_counter() - t0:.0f} s, "
                          f"collisions {s['collisions']}, negative-margin steps {s['steps_negative_margin']}, "
                          f"min lambda2 {s['min_lambda2']:.4f}", file=sys.stderr, flush=True)
    return table(rows)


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m swarm_agents.runtime.bench_safety")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--methods", default="dec-lct,mccst")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--out", type=Path, default=Path("runs/bench-safety"))
    a = ap.parse_args(argv)
    print(bench_safety(a.seeds, tuple(a.methods.split(",")), a.steps, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
