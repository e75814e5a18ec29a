"""``swarm reproduce``: the paper's experiment (§IV) over seeds, its figures and a claim-by-claim table.

The run grid is a list of ``Variant`` (a label, a method and ``[control]`` overrides) crossed with the
scenarios and the seeds; every run is in memory on the virtual clock (:func:`run.run_memory`: deterministic, so
a seed's result is the seed's, not one sample of it). Default grid, per scenario (``paper48``, ``paper48-kf``):
the six methods, MCCST twice (``mccst_uncertain_safety`` false and true: "certain" / "uncertain safety"),
and the graph-reading variants ``graph = "measured"`` (the graph from measured positions alone) of the central
methods where the reading matters: central-lct, and MCCST with certain safety rows (the paper's "MCCST
disconnects under uncertainty" is the comparison the default measured-and-heard graph changes). There is no
dec-lct one: dec-lct refuses ``graph = "measured"`` by design (a robot cannot keep an edge to a robot it never
hears), so the claims have no R1 for that reading. A variant whose override names no ``ControlConfig`` field of
this build is left out and the results say so.

Run directories go to ``RUNS/<scenario>/<label>-s<seed>`` with a ``reproduce.json`` mark of what they ran
(label, method, overrides, seed, steps, a digest of the scenario's contents); a complete one with the same mark
is reused (delete ``RUNS`` to re-run everything). ``--jobs J`` runs J at a
time in worker processes; one line per finished run goes to stderr with the time it took and an estimate of
the time left (seconds per step of each method measured so far in this invocation, a prior before); with
``--jobs 1`` a run expected to last over a minute also shows its own step progress.

Outputs, all regenerated on every invocation (the files of an earlier one are removed first), in ``OUT``:
``fig2_<scenario>_step<k>.png`` (Fig. 2: one panel per run label, seed 0, at each snapshot step),
``fig3_<scenario>.png`` (Fig. 3: per label the mean over seeds and the min-max band), ``README.md`` (per
scenario the claims table of :mod:`claims` and a per-label summary table, mean ± sample sd over seeds) and
``results.json`` (the same numbers).

Why one module past 400 lines: planning, running and writing the results share the ``Job`` and ``Variant`` types and
the output layout; split, each part would import the other two.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import logging
import math
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sim_server.recording import RecordingError, read_recording
from sim_server.rundir import MetricsRow, load_metrics_csv
from sim_server.scenario import ScenarioError, load_scenario
from swarm_agents.core.config import METHODS, ConfigError, ControlConfig

from . import claims
from .run import RunError, RunOptions, load, run_memory

if TYPE_CHECKING:
    from sim_server.figures import Band  # matplotlib: imported when the figures are drawn

SCENARIOS: tuple[str, ...] = ("paper48", "paper48-kf")
DEFAULT_SEEDS = 5
MARK = "reproduce.json"
MARK_VERSION = 1
OUTPUT_GLOBS = ("fig2_*.png", "fig3_*.png", "README.md", "results.json")
"""What an invocation writes to OUT (and removes first): nothing else there is touched."""
PRIOR_S_PER_STEP = {"dec-lct": 0.7}
"""Seconds per step assumed for the ETA before a method's first run ends (dec-lct in memory on a busy 2-core
machine; the central methods are given ``PRIOR_CENTRAL_S_PER_STEP``)."""
PRIOR_CENTRAL_S_PER_STEP = 0.2
LONG_RUN_S = 60.0
"""With ``--jobs 1``, a run expected to take longer than this also reports its own steps."""
BAND: Band = "minmax"
"""Fig. 3's band: min-max over seeds around the mean."""


class ReproduceError(ValueError):
    """Bad ``swarm reproduce`` input; the message is one line naming the option."""


@dataclass(frozen=True)
class Variant:
    """One curve of the figures and one run label of the tables: a method with ``[control]`` overrides."""

    label: str
    method: str
    control: tuple[tuple[str, Any], ...] = ()
    colour: str = "black"
    """Its colour in Fig. 3 (the same whatever else runs)."""


VARIANTS: tuple[Variant, ...] = (
    Variant(claims.DEC, "dec-lct", colour="C0"),
    Variant(claims.CENTRAL, "central-lct", colour="C1"),
    Variant(claims.MCCST_CERTAIN, "mccst", (("mccst_uncertain_safety", False),), colour="C2"),
    Variant(claims.MCCST_UNCERTAIN, "mccst", (("mccst_uncertain_safety", True),), colour="C8"),
    Variant(claims.FIXED_LCT, "fixed-lct", colour="C4"),
    Variant(claims.FIXED_GRAPH, "fixed-graph", colour="C5"),
    Variant(claims.NOMINAL, "nominal", colour="C7"),
    Variant(claims.CENTRAL_MEASURED, "central-lct", (("graph", "measured"),), colour="C6"),
    Variant(claims.MCCST_CERTAIN_MEASURED, "mccst", (("mccst_uncertain_safety", False), ("graph", "measured")),
            colour="C9"),
)
"""The default grid. Labels of variants are ``claims.variant(base label, reading)``, which is how ``claims``
finds their rows; ``claims.MEASURED`` is the ``graph`` override's reading."""


def config_fields() -> frozenset[str]:
    """The ``[control]`` keys this build knows (``ControlConfig``'s fields)."""
    return frozenset(f.name for f in dataclasses.fields(ControlConfig))


def grid(variants: Sequence[Variant] = VARIANTS, methods: Sequence[str] = METHODS,
         fields: frozenset[str] | None = None) -> tuple[list[Variant], list[str]]:
    """The variants to run (those of ``methods`` whose overrides this build knows) and a note per variant left
    out for an unknown override."""
    known = config_fields() if fields is None else fields
    keep, notes = [], []
    for v in variants:
        if v.method not in methods:
            continue
        unknown = [k for k, _ in v.control if k not in known]
        if unknown:
            notes.append(f"{v.label}: left out, this build's ControlConfig has no field {', '.join(unknown)}")
        else:
            keep.append(v)
    return keep, notes


@dataclass(frozen=True)
class Options:
    scenarios: tuple[str, ...] = SCENARIOS
    methods: tuple[str, ...] = METHODS
    seeds: int = DEFAULT_SEEDS
    steps: int | None = None
    """None: each scenario's own."""
    out: Path = Path("docs/results")
    runs: Path = Path("runs/reproduce")
    jobs: int = 1
    snapshot_steps: tuple[int, ...] | None = None
    """None: the middle and the last step."""
    progress: bool = True
    readme: Path | None = None
    """A markdown file (the project's README) whose block between ``BEGIN`` and ``END`` is rewritten with the
    compact claims table of each scenario; None: none."""


BEGIN = "<!-- reproduce:begin -->"
END = "<!-- reproduce:end -->"


@dataclass(frozen=True)
class Job:
    scenario: str
    """As given (a name in deploy/scenarios or a TOML path)."""
    name: str
    """The scenario's name (directories, titles)."""
    variant: Variant
    seed: int
    steps: int
    out: Path
    digest: str = ""
    """Of the scenario's contents: a run of an edited scenario file is not reused."""

    def options(self, progress: bool = False) -> RunOptions:
        return RunOptions(scenario=self.scenario, method=self.variant.method, steps=self.steps, seed=self.seed,
                          out=self.out, transport="memory", progress=progress, control_overrides=self.variant.control)

    def mark(self) -> dict[str, Any]:
        return {"version": MARK_VERSION, "scenario": self.name, "label": self.variant.label,
                "method": self.variant.method, "control": [list(kv) for kv in self.variant.control],
                "seed": self.seed, "steps": self.steps, "scenario_digest": self.digest}


def parse_list(text: str, option: str) -> tuple[str, ...]:
    items = tuple(dict.fromkeys(p.strip() for p in text.split(",") if p.strip()))
    if not items:
        raise ReproduceError(f"{option}: expected a comma list, got {text!r}")
    return items


def parse_steps(text: str) -> tuple[int, ...]:
    parts = parse_list(text, "--snapshot-steps")
    if not all(p.isdigit() for p in parts):
        raise ReproduceError(f"--snapshot-steps {text!r}: expected steps >= 0 separated by commas, e.g. 125,249")
    return tuple(int(p) for p in parts)


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9.-]+", "_", label).strip("_") or "run"


def plan(opts: Options) -> tuple[list[Job], list[Variant], list[str], dict[str, tuple[int, ...]]]:
    """Check the options and build the jobs (seed-major within each scenario); a bad option is a
    ``ReproduceError`` before anything runs. Returns (jobs, variants, notes, snapshot steps per scenario)."""
    if opts.seeds < 1:
        raise ReproduceError(f"--seeds: must be >= 1, got {opts.seeds}")
    if opts.steps is not None and opts.steps < 1:
        raise ReproduceError(f"--steps: must be >= 1, got {opts.steps}")
    if opts.jobs < 1:
        raise ReproduceError(f"--jobs: must be >= 1, got {opts.jobs}")
    if not opts.scenarios:
        raise ReproduceError("--scenarios: give at least one scenario")
    bad = [m for m in opts.methods if m not in METHODS]
    if bad or not opts.methods:
        raise ReproduceError(f"--methods: unknown {bad or 'empty list'}; choose from {', '.join(METHODS)}")
    variants, notes = grid(methods=opts.methods)
    jobs: list[Job] = []
    snaps: dict[str, tuple[int, ...]] = {}
    names: dict[str, str] = {}
    for scen in opts.scenarios:
        try:
            s = load_scenario(scen)
        except ScenarioError as exc:
            raise ReproduceError(f"--scenarios: {exc}") from None
        if s.name in names.values():
            raise ReproduceError(f"--scenarios: {scen!r} is scenario {s.name!r} a second time")
        names[scen] = s.name
        steps = opts.steps if opts.steps is not None else s.world.steps
        at = opts.snapshot_steps if opts.snapshot_steps is not None else tuple(sorted({steps // 2, steps - 1}))
        beyond = [k for k in at if k >= steps]
        if beyond:
            raise ReproduceError(f"--snapshot-steps {beyond[0]}: beyond the runs of {s.name} (steps 0..{steps - 1})")
        snaps[s.name] = at
        for v in variants:  # every run's options are checked once here (scenario, method, control values)
            try:
                load(Job(scen, s.name, v, 0, steps, opts.runs).options())
            except (RunError, ConfigError, ScenarioError) as exc:
                raise ReproduceError(f"{s.name} {v.label}: {exc}") from None
        digest = hashlib.sha256(repr(dataclasses.replace(s, source_path=None)).encode()).hexdigest()[:16]
        jobs += [Job(scen, s.name, v, seed, steps, opts.runs / s.name / f"{_slug(v.label)}-s{seed}", digest)
                 for seed in range(opts.seeds) for v in variants]
    return jobs, variants, notes, snaps


def complete(job: Job) -> dict[str, Any] | None:
    """The summary of ``job``'s run directory if an earlier invocation completed the same run, else None."""
    try:
        mark = json.loads((job.out / MARK).read_text())
        summary: dict[str, Any] = json.loads((job.out / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    ok = mark == job.mark() and summary.get("steps_completed") == job.steps and \
        (job.out / "metrics.csv").is_file() and (job.out / "recording.mcap").is_file()
    return summary if ok else None


def _quiet() -> None:
    for name in ("sim_server", "swarm_agents.host", "transport.drop"):
        logging.getLogger(name).setLevel(logging.ERROR)


def run_job(job: Job, progress: bool = False) -> tuple[dict[str, Any], float, float]:
    """Run one job (in a worker process with ``--jobs`` > 1); write its mark last. (summary, wall seconds,
    CPU seconds of this process: on a shared machine the better measure of what the run costs). ``progress``:
    the run's own progress (a bar on a terminal, else a line per 10 % of its steps)."""
    _quiet()
    (job.out / MARK).unlink(missing_ok=True)
    t0, c0 = time.perf_counter(), time.process_time()
    run_memory(job.options(progress))
    (job.out / MARK).write_text(json.dumps(job.mark(), indent=2) + "\n")
    return json.loads((job.out / "summary.json").read_text()), time.perf_counter() - t0, time.process_time() - c0


class Eta:
    """Time left from the seconds per step of each method measured so far (``PRIOR_*`` before)."""

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self.seen: dict[str, list[float]] = {}

    def note(self, job: Job, wall_s: float) -> None:
        self.seen.setdefault(job.variant.method, []).append(wall_s / job.steps)

    def estimate(self, job: Job) -> float:
        got = self.seen.get(job.variant.method)
        per = sum(got) / len(got) if got else PRIOR_S_PER_STEP.get(job.variant.method, PRIOR_CENTRAL_S_PER_STEP)
        return per * job.steps

    def left(self, todo: Sequence[Job]) -> float:
        return sum(self.estimate(j) for j in todo) / max(1, min(self.jobs, len(todo)))


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h"


def execute(jobs: Sequence[Job], workers: int, progress: bool = True) -> dict[Job, dict[str, Any]]:
    """Run what is not complete yet (``workers`` at a time); the summary of every job."""
    results: dict[Job, dict[str, Any]] = {}
    todo = []
    for job in jobs:
        got = complete(job)
        if got is None:
            todo.append(job)
        else:
            results[job] = got
    eta = Eta(workers)
    left = list(todo)
    t0 = time.perf_counter()

    def say(text: str) -> None:
        if progress:
            print(f"[reproduce] {text}", file=sys.stderr, flush=True)

    say(f"{len(jobs)} runs: {len(results)} reused, " + (f"{len(todo)} to run on {min(workers, len(todo))} worker(s), "
        f"about {_duration(eta.left(left))}" if todo else "nothing to run"))

    def done(job: Job, summary: dict[str, Any], wall_s: float, cpu_s: float) -> None:
        results[job] = summary
        left.remove(job)
        eta.note(job, wall_s)
        say(f"{len(results)}/{len(jobs)} {job.name} {job.variant.label} seed {job.seed}: {wall_s:.0f} s "
            f"(CPU {cpu_s:.0f} s), "
            f"collisions {summary.get('collisions')}, disconnected steps {summary.get('disconnected_steps')}, "
            f"final task distance {_g(summary.get('final_task_distance'))}; elapsed "
            f"{_duration(time.perf_counter() - t0)}, ETA {_duration(eta.left(left))}")

    if workers <= 1:  # one at a time: a long run also shows its own progress
        for job in todo:
            done(job, *run_job(job, progress and eta.estimate(job) > LONG_RUN_S))
    elif todo:
        _quiet()
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(run_job, job): job for job in todo}
            for fut in concurrent.futures.as_completed(futures):
                done(futures[fut], *fut.result())
    return results


def _g(v: Any) -> str:
    return claims.fmt(float(v)) if isinstance(v, int | float) and not isinstance(v, bool) else str(v)


def _clean(out: Path) -> None:
    for pattern in OUTPUT_GLOBS:
        for p in out.glob(pattern):
            p.unlink()


def command_line(opts: Options) -> str:
    """The ``swarm reproduce`` command that regenerates these results (defaults left out)."""
    parts = ["swarm reproduce"]
    if opts.scenarios != SCENARIOS:
        parts.append(f"--scenarios {','.join(opts.scenarios)}")
    if tuple(opts.methods) != METHODS:
        parts.append(f"--methods {','.join(opts.methods)}")
    if opts.seeds != DEFAULT_SEEDS:
        parts.append(f"--seeds {opts.seeds}")
    if opts.steps is not None:
        parts.append(f"--steps {opts.steps}")
    if opts.snapshot_steps is not None:
        parts.append(f"--snapshot-steps {','.join(map(str, opts.snapshot_steps))}")
    return " ".join(parts)


def reproduce(opts: Options) -> Path:
    """Plan, run (or reuse), then write the figures, ``README.md`` and ``results.json`` to ``opts.out``;
    returns the README's path."""
    jobs, variants, notes, snaps = plan(opts)
    if opts.readme is not None:
        _block_span(opts.readme)  # a README without the markers fails before anything runs
    try:
        opts.out.mkdir(parents=True, exist_ok=True)
        opts.runs.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReproduceError(f"--out/--runs: cannot create {exc.filename} ({exc.strerror})") from None
    summaries = execute(jobs, opts.jobs, opts.progress)
    _clean(opts.out)
    scen_names = list(dict.fromkeys(j.name for j in jobs))
    seeds_text = f"{opts.seeds} seeds (0..{opts.seeds - 1})" if opts.seeds > 1 else "1 seed (0)"
    doc = ["# Reproduction of the paper's section IV (Figs. 2 and 3)\n",
           f"Generated by `{command_line(opts)}` (every file here is rewritten by each invocation; do not edit).",
           f"{seeds_text} per run label, in memory on the virtual clock (deterministic), perfect channel. "
           "Numbers are mean ± sample standard deviation "
           "(ddof 1) over the seeds of each label's `summary.json` values; Fig. 3's bands are the min-max over "
           "seeds around the mean. Fig. 2 shows seed 0.", ""]
    doc += [f"- {n}" for n in notes] + ([""] if notes else [])
    block: list[tuple[str, int, list[claims.ClaimRow]]] = []
    data: dict[str, Any] = {"command": command_line(opts), "seeds": opts.seeds, "band": BAND, "notes": notes,
                            "scenarios": {}}
    for name in scen_names:
        mine = [j for j in jobs if j.name == name]
        steps = mine[0].steps
        runs = {v.label: [summaries[j] for j in mine if j.variant == v] for v in variants}
        rows = claims.evaluate(runs)
        below = claims.notes(list(runs))
        fig3 = _fig3(mine, variants, opts.out / f"fig3_{name}.png", f"Fig. 3: {name}, {opts.seeds} seed(s)")
        fig2 = _fig2(mine, variants, snaps[name], opts.out, name)
        doc += [f"## {name} ({steps} steps)", "", claims.claims_table(rows, opts.seeds), "",
                *[x for n in below for x in (n, "")],
                "Per run label (mean ± sd over seeds):", "", claims.summary_table(runs), "",
                f"![Fig. 3, {name}]({fig3.name})", ""]
        doc += [f"![Fig. 2, {name}, step {k}]({p.name})\n" for k, p in fig2]
        block.append((name, steps, rows))
        data["scenarios"][name] = {
            "steps": steps, "claims": [dataclasses.asdict(r) for r in rows], "claims_notes": below,
            "runs": {lab: [{"seed": j.seed, "dir": str(j.out), "summary_keys": {
                k: summaries[j].get(k) for k in claims.SUMMARY_COLUMNS}} for j in mine if j.variant.label == lab]
                for lab in runs}}
    readme = opts.out / "README.md"
    readme.write_text("\n".join(doc).rstrip() + "\n", encoding="utf-8")
    (opts.out / "results.json").write_text(json.dumps(_finite(data), indent=1) + "\n", encoding="utf-8")
    if opts.readme is not None:
        replace_block(opts.readme, readme_block(command_line(opts), opts.seeds, opts.out / "README.md", block))
    return readme


def readme_block(command: str, seeds: int, table: Path, scenarios: Sequence[tuple[str, int, Sequence[claims.ClaimRow]]]
                 ) -> str:
    """The project README's block: per scenario (name, steps, claim rows) the compact claims table."""
    seeds_text = f"{seeds} seeds (0..{seeds - 1})" if seeds > 1 else "1 seed (0)"
    out = [f"Generated by `{command}`: {seeds_text} per method, in memory, perfect channel; ours as mean ± sd",
           f"over the seeds. The rules, the metrics and the per-method tables: {table}.", ""]
    for name, steps, rows in scenarios:
        out += [f"**{name}** ({steps} steps)", "", claims.compact_table(rows, seeds), ""]
    return "\n".join(out).rstrip()


def replace_block(path: Path, text: str) -> None:
    """Rewrite what lies between the ``BEGIN`` and ``END`` markers of ``path`` with ``text`` (one current
    version, never appended); a file without both markers, in that order, is a ``ReproduceError``."""
    doc, a, b = _block_span(path)
    path.write_text(doc[:a + len(BEGIN)] + "\n" + text + "\n" + doc[b:], encoding="utf-8")


def _block_span(path: Path) -> tuple[str, int, int]:
    try:
        doc = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ReproduceError(f"--readme: cannot read {path} ({exc.strerror})") from None
    a, b = doc.find(BEGIN), doc.find(END)
    if a < 0 or b < a:
        raise ReproduceError(f"--readme {path}: needs the lines {BEGIN} and {END} (in that order) around the block")
    return doc, a, b


def _finite(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _fig3(jobs: Sequence[Job], variants: Sequence[Variant], path: Path, title: str) -> Path:
    from sim_server.figures import fig3_bands  # matplotlib: only once the runs are done

    curves: dict[str, list[list[MetricsRow]]] = {
        v.label: [load_metrics_csv(j.out / "metrics.csv") for j in jobs if j.variant == v] for v in variants}
    return fig3_bands(curves, path, title=title, band=BAND, colours={v.label: v.colour for v in variants})


def _fig2(jobs: Sequence[Job], variants: Sequence[Variant], steps: Sequence[int], out: Path,
          name: str) -> list[tuple[int, Path]]:
    from sim_server.figures import fig2_grid
    from sim_server.report import ReportError, snapshot_panel

    first = {j.variant: j for j in sorted(jobs, key=lambda j: -j.seed)}  # the lowest seed of each variant
    recs = {}
    for v in variants:
        try:
            recs[v] = read_recording(first[v].out)
        except RecordingError as exc:
            raise ReproduceError(f"{first[v].out}: {exc}; delete the directory and re-run") from None
    paths = []
    for k in steps:
        try:
            panels = [snapshot_panel(recs[v], k, v.label, where=str(first[v].out)) for v in variants]
        except ReportError as exc:
            raise ReproduceError(str(exc)) from None
        seed = min(j.seed for j in jobs)
        paths.append((k, fig2_grid(panels, out / f"fig2_{name}_step{k:04d}.png",
                                   title=f"Fig. 2: {name}, seed {seed}, step {k}")))
    return paths
