"""``swarm bench reliability``: dec-lct on paper48 over seeds x fault plans, in memory (issue 5).

Every run uses the in-memory transport on the virtual clock (:func:`run.run_memory`), so message delays and
round deadlines cost no wall time and a run is reproducible. The plans (``PLAN_FACTORIES``, name -> factory;
``PLANS`` their names in table order):

- ``none``: no fault;
- ``drop10``, ``drop30``: 10 % / 30 % of agent-to-agent message copies lost, one seeded draw per copy and
  receiver (a beacon goes out ``beacon_copies`` times, so it is lost with probability p ** copies: the table's
  "beacon loss" column);
- ``delay20``: every agent-to-agent message 20 ms late;
- ``delay50j20``: 50 ms +- 20 ms late (30 ms + uniform [0, 40) ms);
- ``kill``: robot N // 2 dies at step 100 (the sim freezes it, its core stops and its liveliness token goes);
- ``partition``: for 30 steps from step 100, robots of the first half of the subgroups cannot hear those of
  the second half (paper48: magenta + blue | red + green).

The partition is by subgroup, not by x coordinate: the robots move, so a split by (initial) position would be
an arbitrary cut by step 100, and one through subgroups, which mixes two effects; a split along subgroups keeps
every subgroup able to talk internally, so what it tests is the global tree across the cut and its repair after
the heal (subgroup connectivity should hold throughout). With short runs (``--steps`` below 250) the fault step
and the partition length scale down (``fault_window``). Every plan runs with the same per-round deadline
(``ROUND_TIMEOUT_MS``).

Per plan the table sums over seeds: collisions, steps with lambda2 = 0 (global, and the smallest subgroup
lambda2; both over live robots), steps in which some robot used a fallback (tree fallback, half split, a round
deadline, the slack QP), missing commands, steps recorded of steps run, robots killed and peer losses the
agents saw, and messages dropped by the fault layer vs by validation; the smallest safety margin, the steps with
a negative margin and the mean perturbation over the runs. Every number is read from the run's
``summary.json``. Run directories are kept under ``--out``; one progress line per run goes to stderr;
``--jobs J`` runs J at a time in worker processes; a complete run directory of the same options left by an
earlier invocation is reused (delete ``--out`` to re-run everything).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import logging
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim_server.scenario import group_of, load_scenario
from transport.fault import FaultPlan, Partition

from . import benches
from .run import RunOptions, run_memory

ROUND_TIMEOUT_MS = 150.0
"""Every plan's per-round deadline: twice the longest delay of any plan (70 ms), so a late message is waited
for and a lost one costs 150 ms. With the memory default (2 s), 40 ADMM rounds that each lose a message would
outlast the 60 s step deadline and the sim would apply u = 0 (what a first run of this bench showed)."""
FAULT_STEP = 100
PARTITION_STEPS = 30
DEFAULT_STEPS = 250


@dataclass(frozen=True)
class Plan:
    """One fault plan of the bench: the message faults and the kills its runs get."""

    name: str
    description: str
    faults: FaultPlan = dataclasses.field(default_factory=FaultPlan)
    kills: tuple[tuple[int, int], ...] = ()

    def options(self, base: RunOptions) -> RunOptions:
        """``base`` with this plan's faults and kills."""
        return dataclasses.replace(base, faults=self.faults, kills=self.kills)


def fault_window(steps: int) -> tuple[int, int]:
    """(step of the kill and of the partition's start, partition length) for a run of ``steps`` steps: 100
    and 30 for 250 steps or more, else scaled so both fit (at 40 % and 20 % of the run, at least 1 step)."""
    if steps >= DEFAULT_STEPS:
        return FAULT_STEP, PARTITION_STEPS
    return max(1, steps * 2 // 5), max(1, steps // 5)


@dataclass(frozen=True)
class Site:
    """What a plan factory is given: the bench's scenario, robot count and run length."""

    scenario: str
    robots: int | None
    steps: int

    def groups(self) -> list[int]:
        """Each robot's subgroup."""
        return [int(g) for g in group_of(load_scenario(self.scenario).with_overrides(robots=self.robots))]


def _kill(name: str, site: Site) -> Plan:
    rid, (at, _) = len(site.groups()) // 2, fault_window(site.steps)
    return Plan(name, f"robot {rid} killed at step {at}", kills=((rid, at),))


def _partition(name: str, site: Site) -> Plan:
    at, length = fault_window(site.steps)
    groups = site.groups()
    n_groups = max(groups) + 1
    first = {g for g in range(n_groups) if g < (n_groups + 1) // 2}
    a = frozenset(r for r, g in enumerate(groups) if g in first)
    b = frozenset(r for r, g in enumerate(groups) if g not in first)
    if not a or not b:
        raise ValueError(f"partition plan: cannot split {n_groups} subgroup(s) in two")
    return Plan(name, f"subgroups {sorted(first)} cut from the rest, steps {at}-{at + length - 1}",
                FaultPlan(partitions=(Partition((a, b), at, at + length),)))


def _messages(description: str, faults: FaultPlan) -> Callable[[str, Site], Plan]:
    """A plan of message faults alone (the same for every site)."""
    return lambda name, site: Plan(name, description, faults)


PLAN_FACTORIES: Mapping[str, Callable[[str, Site], Plan]] = {
    "none": _messages("no fault", FaultPlan()),
    "drop10": _messages("10 % drops", FaultPlan(drop=0.1)),
    "drop30": _messages("30 % drops", FaultPlan(drop=0.3)),
    "delay20": _messages("20 ms delay", FaultPlan(delay_ms=20.0)),
    "delay50j20": _messages("50 +- 20 ms delay", FaultPlan(delay_ms=30.0, jitter_ms=40.0)),
    "kill": _kill,
    "partition": _partition,
}
"""Each plan's name and the factory that makes it (given the name and the bench's :class:`Site`)."""
PLANS = tuple(PLAN_FACTORIES)


def make_plan(name: str, scenario: str, robots: int | None, steps: int) -> Plan:
    """The plan called ``name`` (``PLANS``) for this scenario, robot count and run length."""
    factory = PLAN_FACTORIES.get(name)
    if factory is None:
        raise ValueError(f"unknown plan {name!r}: choose from {', '.join(PLANS)}")
    return factory(name, Site(scenario, robots, steps))


def _done(opts: RunOptions) -> dict[str, Any] | None:
    """The summary of a complete run directory of these options from an earlier invocation, else None."""
    assert opts.out is not None
    try:
        summary: dict[str, Any] = json.loads((opts.out / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    same = summary.get("seed") == opts.seed and summary.get("steps_requested") == opts.steps and \
        summary.get("steps_completed") == opts.steps and summary.get("scenario") == opts.scenario
    return summary if same else None


def _quiet() -> None:
    """Faults make these loggers chatty; the summaries count what they would say."""
    for name in ("sim_server", "swarm_agents.host", "transport.drop"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _one(opts: RunOptions) -> tuple[dict[str, Any], float]:
    t0 = time.perf_counter()
    _quiet()  # in worker processes too
    run_memory(opts)
    assert opts.out is not None
    return json.loads((opts.out / "summary.json").read_text()), time.perf_counter() - t0


def bench_reliability(seeds: int = 3, steps: int = DEFAULT_STEPS, plans: Sequence[str] = PLANS,
                      out: Path = Path("runs/bench-reliability"), scenario: str = "paper48",
                      robots: int | None = None, progress: bool = True, jobs: int = 1) -> str:
    """Run every plan x seed (``jobs`` at a time); return the markdown table (``table``)."""
    base = RunOptions(scenario=scenario, method="dec-lct", robots=robots, steps=steps, progress=False,
                      transport="memory", round_timeout_ms=ROUND_TIMEOUT_MS)
    made = [make_plan(name, scenario, robots, steps) for name in plans]
    # seed-major: an interrupted invocation leaves whole seeds, which a rerun with fewer --seeds reuses
    work = [(plan, seed, dataclasses.replace(plan.options(base), seed=seed, out=out / f"{plan.name}-s{seed}"))
            for seed in range(seeds) for plan in made]
    rows: list[tuple[Plan, dict[str, Any]]] = []

    def report(plan: Plan, seed: int, summary: dict[str, Any], wall_s: float) -> None:
        rows.append((plan, summary))
        if progress:
            print(f"[bench reliability] {plan.name} seed {seed}: {wall_s:.0f} s, "
                  f"{summary['steps_completed']}/{summary['steps_requested']} steps, collisions "
                  f"{summary['collisions']}, lambda2=0 steps {summary['disconnected_steps_global']}, fault drops "
                  f"{summary['messages_dropped_by_fault']}", file=sys.stderr, flush=True)

    todo = []
    for plan, seed, opts in work:
        kept = _done(opts)
        if kept is not None:
            report(plan, seed, kept, 0.0)  # complete from an earlier invocation: reused
        else:
            todo.append((plan, seed, opts))
    if jobs <= 1:
        for plan, seed, opts in todo:
            report(plan, seed, *_one(opts))
    else:
        with concurrent.futures.ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [(plan, seed, pool.submit(_one, opts)) for plan, seed, opts in todo]
            for plan, seed, fut in futures:
                report(plan, seed, *fut.result())
    order = [p.name for p in made]
    rows.sort(key=lambda row: order.index(row[0].name))  # plan order, whatever was reused
    return table(rows)


COLUMNS = ("plan", "fault", "beacon loss", "runs", "steps recorded / run", "collisions", "negative-margin steps",
           "min margin", "lambda2=0 steps (global)", "lambda2=0 steps (subgroup)", "mean perturbation",
           "tree-fallback steps", "half-split steps", "deadline steps", "slack steps", "missing commands",
           "robots killed", "peer losses seen", "dropped by fault layer", "dropped by validation")


def plan_row(plan: Plan, summaries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The table row of one plan: sums over its runs' summaries."""

    def total(key: str) -> int:
        return int(sum(s.get(key) or 0 for s in summaries))

    def fallback(key: str) -> int:
        return int(sum((s.get("fallback_steps") or {}).get(key, 0) for s in summaries))

    drop = plan.faults.drop
    copies = {int(s.get("beacon_copies") or 1) for s in summaries} or {1}
    margins = [float(s["min_safety_margin"]) for s in summaries if s.get("min_safety_margin") is not None]
    perturb = [float(s["mean_perturbation"]) for s in summaries if s.get("mean_perturbation") is not None]
    return {
        "plan": plan.name, "fault": plan.description, "runs": len(summaries),
        "beacon loss": " / ".join(f"{drop ** c:.3g} ({c} cop{'y' if c == 1 else 'ies'})" for c in sorted(copies)),
        "negative-margin steps": total("steps_negative_margin"),
        "min margin": f"{min(margins):+.4f}" if margins else "-",
        "mean perturbation": f"{sum(perturb) / len(perturb):.5f}" if perturb else "-",
        "steps recorded / run": f"{total('steps_completed')}/{total('steps_requested')}",
        "collisions": total("collisions"),
        "lambda2=0 steps (global)": total("disconnected_steps_global"),
        "lambda2=0 steps (subgroup)": total("disconnected_steps_subgroup"),
        "tree-fallback steps": fallback("tree_fallback"), "half-split steps": fallback("half_split_partners"),
        "deadline steps": fallback("timeouts"), "slack steps": total("infeasible_steps"),
        "missing commands": total("missing_commands"),
        "robots killed": int(sum(len(s.get("killed_robots") or ()) for s in summaries)),
        "peer losses seen": total("peers_lost"),
        "dropped by fault layer": total("messages_dropped_by_fault"),
        "dropped by validation": total("bad_messages_dropped"),
    }


def table(rows: Sequence[tuple[Plan, dict[str, Any]]]) -> str:
    """Markdown: one row per plan (in first-seen order), sums over its seeds."""
    order: list[Plan] = []
    for plan, _ in rows:
        if plan not in order:
            order.append(plan)
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for plan in order:
        row = plan_row(plan, [s for p, s in rows if p == plan])
        lines.append("| " + " | ".join(str(row[c]) for c in COLUMNS) + " |")
    return "\n".join(lines)


def parse_plans(spec: str) -> tuple[str, ...]:
    """``"none,drop10"`` -> the plan names, checked against ``PLANS`` (``all``: every plan)."""
    names = PLANS if spec.strip() == "all" else tuple(p.strip() for p in spec.split(",") if p.strip())
    unknown = [p for p in names if p not in PLANS]
    if unknown or not names:
        raise ValueError(f"--plans: unknown {unknown or spec!r}; choose from {', '.join(PLANS)}")
    return names


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--seeds", type=int, default=3, help="seeds per plan (default 3)")
    ap.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"steps per run (default {DEFAULT_STEPS})")
    ap.add_argument("--plans", default="all", help=f"comma list of {','.join(PLANS)} (default all)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-reliability"), help="where the run dirs go")
    ap.add_argument("--robots", type=int, default=None, help="fewer robots (a smoke run)")
    ap.add_argument("--scenario", default="paper48", help="scenario name or TOML path (default paper48)")
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time, in worker processes (default 1)")


def run_checked(seeds: int, steps: int, plans: str, out: Path, scenario: str, robots: int | None,
                jobs: int = 1) -> int:
    """Check the options (a bad one is one stderr line and 2, before any run), run, print the table; the exit
    code. ``swarm bench reliability`` and :func:`main` both end here."""
    try:
        names = parse_plans(plans)
        load_scenario(scenario).with_overrides(robots=robots)  # a ScenarioError is a ValueError
    except ValueError as exc:
        print(f"swarm bench reliability: error: {exc}", file=sys.stderr)
        return 2
    if seeds < 1 or steps < 1 or jobs < 1:
        print("swarm bench reliability: error: --seeds, --steps and --jobs must be >= 1", file=sys.stderr)
        return 2
    _quiet()
    print(bench_reliability(seeds, steps, names, out, scenario, robots, jobs=jobs))
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``swarm bench reliability``: the options of :func:`add_arguments` with the bench's shared help texts."""
    p = benches.add_bench_parser(sub, "reliability", __doc__, _command)
    benches.add_seeds(p)
    benches.add_workers(p)
    benches.add_steps(p)
    p.add_argument("--plans", default="all", help="reliability: comma list of fault plans (default all)")
    p.add_argument("--robots", type=int, default=None, help="reliability: fewer robots (a smoke run)")
    benches.add_scenario(p)
    benches.add_out(p)


def _command(args: argparse.Namespace) -> int:
    return run_checked(args.seeds or 3, args.steps or DEFAULT_STEPS, args.plans,
                       args.out or Path("runs/bench-reliability"), args.scenario or "paper48", args.robots,
                       args.workers)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="swarm bench reliability", description=__doc__.split("\n")[0])
    add_arguments(ap)
    a = ap.parse_args(argv)
    return run_checked(a.seeds, a.steps, a.plans, a.out, a.scenario, a.robots, a.jobs)


if __name__ == "__main__":
    sys.exit(main())
