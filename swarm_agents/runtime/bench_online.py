"""``swarm bench admm --online``: closed-loop dec-lct at a fixed C-ADMM budget K per step, against central-lct.

For each scenario and seed, central-lct runs once and dec-lct once per K (``admm_max_iter = K`` is the budget;
the propagated-streak early stop may end a step sooner; warm starts across steps; the split ledger's certified
answer), in memory on a perfect channel, for ``steps`` steps. Each dec-lct run is graded against the central
run of the same scenario and seed:

- perturbation ratio: its mean perturbation over the central run's;
- rows violated: pair and obstacle rows the applied commands violate, rebuilt centrally from the recording per
  step (:mod:`rowcheck`);
- collisions, negative-margin steps and the smallest true margin (sim metrics); min lambda2 (global and the
  smallest subgroup's); message rounds per step (median over steps, of the most any robot used); the robot-steps
  answered certified / uncertified.

Run directories go to ``out/<scenario>-s<seed>-<central|kK>`` and are reused when complete (same seed, steps and
options), so an interrupted sweep resumes. ``default_k`` applies the issue's rule: the smallest K whose runs
violate no row, whose perturbation ratio is within 2 % of central and which has no collision, negative-margin
step or lambda2 = 0 step that the K = 40 runs do not have.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sim_server.scenario import ScenarioError
from swarm_agents.core.config import ConfigError
from swarm_agents.runtime.benches import error
from swarm_agents.runtime.rowcheck import check_run
from swarm_agents.runtime.run import RunError, RunOptions, load, parse_control, run_memory

KS: tuple[int, ...] = (2, 4, 6, 8, 12, 16, 24, 40)
SCENARIOS: tuple[str, ...] = ("paper48", "paper48-kf")
REFERENCE_K = 40
ROWCHECK_VERSION = 2


@dataclasses.dataclass(frozen=True)
class Job:
    scenario: str
    seed: int
    k: int | None  # None: central-lct
    steps: int
    out: Path
    control: tuple[tuple[str, Any], ...] = ()  # further overrides of the dec-lct runs (``--control``)

    def options(self) -> RunOptions:
        over: tuple[tuple[str, Any], ...] = () if self.k is None else (("admm_max_iter", self.k), *self.control)
        return RunOptions(scenario=self.scenario, method="central-lct" if self.k is None else "dec-lct",
                          steps=self.steps, seed=self.seed, out=self.out, transport="memory", progress=False,
                          control_overrides=over)


def _complete(job: Job) -> dict[str, Any] | None:
    try:
        s: dict[str, Any] = json.loads((job.out / "summary.json").read_text())
        mark = json.loads((job.out / "online.json").read_text())
    except (OSError, ValueError):
        return None
    ok = s.get("steps_completed") == job.steps and s.get("seed") == job.seed and mark.get("k") == job.k \
        and mark.get("control", []) == ([] if job.k is None else [list(kv) for kv in job.control])
    if not ok:
        return None
    if mark.get("rowcheck_version") != ROWCHECK_VERSION:  # the run is complete; only its check is older
        mark = _check(job, mark.get("wall_s", 0.0))
    return {**s, "rowcheck": mark["rowcheck"]}


def _check(job: Job, wall_s: float) -> dict[str, Any]:
    opts = job.options()
    p = load(opts)
    chk = check_run(job.out, p.scenario, p.cfg, job.seed, opts.method)
    mark = {"k": job.k, "rowcheck": dataclasses.asdict(chk), "rowcheck_version": ROWCHECK_VERSION,
            "wall_s": wall_s, "control": [] if job.k is None else [list(kv) for kv in job.control]}
    (job.out / "online.json").write_text(json.dumps(mark) + "\n")
    return mark


def _run(job: Job) -> dict[str, Any]:
    for name in ("sim_server", "swarm_agents.host"):
        logging.getLogger(name).setLevel(logging.ERROR)
    t0 = time.perf_counter()
    run_memory(job.options())
    mark = _check(job, time.perf_counter() - t0)
    s: dict[str, Any] = json.loads((job.out / "summary.json").read_text())
    return {**s, "rowcheck": mark["rowcheck"]}


def _violated(s: dict[str, Any]) -> int:
    """Rows violated at steps whose central problem is feasible (where some command satisfies every row)."""
    return int(s["rowcheck"]["rows_violated_where_feasible"])


def _bad(s: dict[str, Any]) -> tuple[int, int, int]:
    """(collisions, negative-margin steps, steps with lambda2 = 0 globally or in a subgroup)."""
    return (int(s.get("collisions") or 0), int(s.get("steps_negative_margin") or 0),
            int(s.get("disconnected_steps_global") or 0) + int(s.get("disconnected_steps_subgroup") or 0))


def bench_online(ks: Sequence[int] = KS, scenarios: Sequence[str] = SCENARIOS, seeds: int = 3, steps: int = 60,
                 out: Path = Path("runs/bench-online"), jobs: int = 1, progress: bool = True,
                 control: tuple[tuple[str, Any], ...] = ()) -> str:
    """``control``: extra ControlConfig overrides of every dec-lct run (e.g. ``tree_overlap = False``); a run
    directory made with other overrides is run again."""
    work = [Job(sc, seed, k, steps, out / f"{sc}-s{seed}-{'central' if k is None else f'k{k}'}", control)
            for sc in scenarios for seed in range(seeds) for k in (None, *ks)]
    results: dict[tuple[str, int, int | None], dict[str, Any]] = {}
    todo = []
    for job in work:
        got = _complete(job)
        if got is None:
            todo.append(job)
        else:
            results[(job.scenario, job.seed, job.k)] = got
    t0 = time.perf_counter()

    def note(job: Job, s: dict[str, Any]) -> None:
        results[(job.scenario, job.seed, job.k)] = s
        if progress:
            done = len(results)
            print(f"[bench admm --online] {done}/{len(work)} {job.scenario} seed {job.seed} "
                  f"{'central-lct' if job.k is None else f'K={job.k}'}: {time.perf_counter() - t0:.0f} s, "
                  f"rows violated {_violated(s)}", file=sys.stderr, flush=True)

    if jobs <= 1:
        for job in todo:
            note(job, _run(job))
    else:
        with concurrent.futures.ProcessPoolExecutor(max_workers=jobs) as pool:
            futs = [(job, pool.submit(_run, job)) for job in todo]
            for job, fut in futs:
                note(job, fut.result())
    return table(results, ks, scenarios, seeds, steps)


def command(args: argparse.Namespace) -> int:
    """``swarm bench admm --online`` (options: ``bench_admm.add_parser``); a bad option is one line, exit 2,
    before any run."""
    try:
        ks = KS if args.ks is None else tuple(int(k) for k in args.ks.split(","))
    except ValueError:
        return error(f"--ks: a comma list of integers, got {args.ks!r}")
    if not ks or min(ks) < 1 or args.workers < 1:
        return error("--ks must be >= 1 each and --jobs >= 1")
    scen = SCENARIOS if args.scenario is None else tuple(args.scenario.split(","))
    try:
        control = parse_control(args.control)
        if control:  # unknown keys and bad values fail here, before any run
            load(RunOptions(scenario=scen[0], method="dec-lct", control_overrides=control))
    except (ScenarioError, ConfigError, RunError) as exc:
        return error(str(exc))
    print(bench_online(ks, scen, seeds=args.seeds or 3, steps=args.steps or 60,
                       out=args.out or Path("runs/bench-online"), jobs=args.workers, control=control))
    return 0


def table(results: dict[tuple[str, int, int | None], dict[str, Any]], ks: Sequence[int], scenarios: Sequence[str],
          seeds: int, steps: int) -> str:
    head = ("scenario", "K", "perturbation ratio (mean over seeds)", "max ratio", "rows violated (feasible steps)",
            "rows violated (all)", "infeasible steps", "rows violated by certified robots", "collisions",
            "negative-margin steps", "min margin", "min lambda2",
            "min lambda2 (subgroup)", "rounds/step (median)", "uncertified robot-steps", "deadline")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    choice: dict[str, int | None] = {}
    for sc in scenarios:
        ref_bad = [_bad(results[(sc, s, REFERENCE_K)]) for s in range(seeds) if (sc, s, REFERENCE_K) in results]
        rows_k: list[tuple[int, bool]] = []
        for k in (None, *ks):
            runs = [results[(sc, s, k)] for s in range(seeds) if (sc, s, k) in results]
            if not runs:
                continue
            cen = [results[(sc, s, None)] for s in range(seeds) if (sc, s, k) in results]
            ratios = [r["mean_perturbation"] / c["mean_perturbation"] for r, c in zip(runs, cen, strict=True)]
            feas = sum(_violated(r) for r in runs)
            every = sum(r["rowcheck"]["pair_rows_violated"] + r["rowcheck"]["obstacle_rows_violated"] for r in runs)
            infeasible = sum(r["rowcheck"]["infeasible_steps"] for r in runs)
            cert_bad = sum(r["rowcheck"]["certified_rows_violated"] for r in runs)
            bad = [_bad(r) for r in runs]
            margins = [r["min_safety_margin"] for r in runs if r.get("min_safety_margin") is not None]
            l2 = [r["min_lambda2"] for r in runs if r.get("min_lambda2") is not None]
            l2s = [r["min_lambda2_subgroup"] for r in runs if r.get("min_lambda2_subgroup") is not None]
            rps = [r.get("rounds_per_step", {}).get("median") for r in runs]
            ans = [r.get("answers", {}) for r in runs]
            mean_ratio = sum(ratios) / len(ratios)
            lines.append("| " + " | ".join([
                sc, "central-lct" if k is None else str(k), f"{mean_ratio:.4f}", f"{max(ratios):.4f}", str(feas),
                str(every), str(infeasible), "-" if k is None else str(cert_bad), str(sum(b[0] for b in bad)),
                str(sum(b[1] for b in bad)),
                f"{min(margins):+.4f}" if margins else "-", f"{min(l2):.4f}" if l2 else "-",
                f"{min(l2s):.4f}" if l2s else "-",
                "-" if k is None else "/".join(f"{v:g}" for v in rps if v is not None) or "-",
                str(sum(int(a.get("uncertified", 0)) for a in ans)) if k is not None else "-",
                str(sum(int(a.get("deadline", 0)) for a in ans)) if k is not None else "-",
            ]) + " |")
            if k is not None and len(runs) == seeds:
                no_worse = all(all(b[i] <= max(rb[i] for rb in ref_bad) for i in range(3)) for b in bad) \
                    if ref_bad else False
                rows_k.append((k, feas == 0 and mean_ratio <= 1.02 and no_worse))
        choice[sc] = next((k for k, ok in sorted(rows_k) if ok), None)
    lines.append("")
    lines.append(f"{seeds} seed(s), {steps} steps, in memory, perfect channel. Rows are rebuilt centrally per step; "
                 "'infeasible steps' have no command satisfying every row (the central QP needs slack there). "
                 "Default-K rule (smallest K with no violated row at a feasible step, ratio <= 1.02, and no "
                 f"collision / negative-margin / lambda2 = 0 step beyond K = {REFERENCE_K}'s): "
                 + ", ".join(f"{sc}: {'none' if k is None else k}"
                                                      for sc, k in choice.items()))
    return "\n".join(lines)
