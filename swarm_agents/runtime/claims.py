"""The paper's section IV claims, checked against run summaries (the table of ``swarm reproduce``).

Input: for one scenario, each run label's ``summary.json`` dictionaries, one per seed, in seed order
(``Runs``). Output: one ``ClaimRow`` per claim: what the paper says, which summary keys measure it, our
numbers as mean ± sample standard deviation over the seeds, the rule that decides the verdict, and the verdict
itself ("holds" / "does not hold", or "not run" when a run label the claim needs is missing). Every verdict
is computed here from the numbers; none is typed by hand.

The claims (paper §IV, Figs. 2 and 3), by key:

- S1, S2: Dec-LCT is safe: no collision; the Fig. 3a margin (robot-robot distance - 0.06, robot-obstacle
  distance - 0.23) never negative;
- G1, G2: Dec-LCT keeps the swarm and every subgroup connected (lambda2 > 0 at every step);
- F1: the fixed initial communication graph deadlocks (Fig. 2e): it ends far from its tasks;
- F2: the fixed initial LCT has worse task performance than Dec-LCT (Fig. 2d);
- M1, M2: MCCST (the LCT without uncertainty) disconnects (Fig. 2f), with certain and with uncertainty-aware
  safety rows (the paper does not say which; ``mccst_uncertain_safety``);
- B1, B2: Dec-LCT has the best task performance and the least control perturbation of the paper's baselines
  (fixed LCT, fixed graph, MCCST), Fig. 3c/d; B1c, B2c: the same among the baselines that stayed connected
  (the paper's sentence ends "while guaranteeing safety and connectivity": a baseline that wins by
  disconnecting is outside that reading);
- R1: the decentralised solution performs like the centralised one (Fig. 3c): mean perturbation ratio.

Variant rows. A run label ``variant(base, reading)`` (``"central-lct (graph=measured)"``, ``"mccst (certain
safety, graph=measured)"``) is ``base`` run with the ``[control]`` overrides ``reading``; its claims are keyed
``<key>/<reading>``, as of ``base`` in the default reading:

- of ``central-lct``: S1, G1, G2 (the centralised solution is safe and keeps the swarm and every subgroup
  connected when it reads the graph that way);
- of ``mccst (certain safety)``: M1; of ``mccst (uncertain safety)``: M2 (MCCST disconnects under uncertainty);
- of ``dec-lct``: S1, S2, G1, G2, and R1 against ``central-lct`` in the same reading.

A reading with a central-lct run and no dec-lct run has no R1 row, and ``notes`` says so. ``graph=measured``
is such a reading by design: dec-lct refuses ``graph = "measured"`` (a robot cannot keep an edge to a robot it
never hears; docs/algorithms.md, "The communication graph"), so only the central methods run it.

Kept out: running anything and reading files (``reproduce`` does both).

Why one module past 400 lines: every claim's rule sits beside the others in one table, so a reader checks a verdict
against the rule in one place.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

Summary = Mapping[str, Any]
Runs = Mapping[str, Sequence[Summary]]

DEC = "dec-lct"
CENTRAL = "central-lct"
MCCST_CERTAIN = "mccst (certain safety)"
MCCST_UNCERTAIN = "mccst (uncertain safety)"
FIXED_LCT = "fixed-lct"
FIXED_GRAPH = "fixed-graph"
NOMINAL = "nominal"
BASELINES = (FIXED_LCT, FIXED_GRAPH, MCCST_CERTAIN, MCCST_UNCERTAIN)
"""The paper's baselines (Fig. 2d-f), MCCST in both readings of its safety rows."""
MEASURED = "graph=measured"
"""The reading of the communication graph from measured positions alone (the paper's section II), which only
the central methods accept."""


def variant(base: str, reading: str) -> str:
    """The run label of ``base`` with the overrides ``reading``: ``"central-lct (graph=measured)"``,
    ``"mccst (certain safety, graph=measured)"``."""
    return f"{base[:-1]}, {reading})" if base.endswith(")") else f"{base} ({reading})"


def reading_of(label: str, base: str) -> str | None:
    """``reading`` if ``label`` is ``variant(base, reading)``, else None."""
    head = f"{base[:-1]}, " if base.endswith(")") else f"{base} ("
    inner = label[len(head):-1] if label.startswith(head) and label.endswith(")") else ""
    return inner if inner and "(" not in inner and ")" not in inner else None


CENTRAL_MEASURED = variant(CENTRAL, MEASURED)
MCCST_CERTAIN_MEASURED = variant(MCCST_CERTAIN, MEASURED)
READINGS = {MEASURED: ("the communication graph read from measured positions alone (graph = \"measured\", the "
                       "paper's section II) instead of the default measured-and-heard",
                       "dec-lct refuses graph = \"measured\" by design: a robot cannot keep an edge to a robot it "
                       "never hears (docs/algorithms.md, \"The communication graph\")")}
"""For ``notes``: per reading, what it is and why it has no dec-lct run."""

DEADLOCK_FACTOR = 2.0
"""F1: the fixed graph deadlocks if its mean final task distance is at least this many times Dec-LCT's."""
RATIO_TOLERANCE = 0.05
"""R1: decentralised ≈ centralised if every seed's perturbation ratio lies within 1 ± this."""

HOLDS, FAILS, NOT_RUN = "holds", "does not hold", "not run"


@dataclass(frozen=True)
class Stat:
    """One summary key over seeds."""

    values: tuple[float, ...]

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float:
        return statistics.fmean(self.values)

    @property
    def sd(self) -> float | None:
        """The sample standard deviation (ddof 1); None for one value."""
        return statistics.stdev(self.values) if self.n > 1 else None

    def text(self) -> str:
        """``mean ± sd`` (4 and 2 significant digits), just the mean for one value."""
        return fmt(self.mean) if self.sd is None else f"{fmt(self.mean)} ± {self.sd:.2g}"

    def as_json(self) -> dict[str, Any]:
        return {"mean": self.mean, "sd": self.sd, "n": self.n, "values": list(self.values)}


def fmt(v: float) -> str:
    """A number as the tables print it: 4 significant digits."""
    return f"{v:.4g}"


def values(runs: Runs, label: str, key: str) -> tuple[float, ...] | None:
    """``key`` of every run of ``label`` (None if the label has no run); a missing or null value is nan."""
    got = runs.get(label) or ()
    if not got:
        return None
    out = []
    for s in got:
        v = s.get(key)
        out.append(float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan)
    return tuple(out)


def stat(runs: Runs, label: str, key: str) -> Stat | None:
    v = values(runs, label, key)
    return None if v is None else Stat(v)


@dataclass(frozen=True)
class ClaimRow:
    key: str
    claim: str
    metric: str
    ours: str
    rule: str
    verdict: str
    numbers: dict[str, Any] = field(default_factory=dict)


Judge = Callable[[Runs], tuple[str, bool, dict[str, Any]]]
"""runs -> (the "ours" text, whether the claim holds, the numbers behind it)."""


@dataclass(frozen=True)
class _Spec:
    key: str
    claim: str
    metric: str
    rule: str
    needs: tuple[str, ...]
    judge: Judge


def _row(spec: _Spec, runs: Runs) -> ClaimRow:
    missing = [lab for lab in spec.needs if not runs.get(lab)]
    if missing:
        return ClaimRow(spec.key, spec.claim, spec.metric, f"not run: {', '.join(missing)}", spec.rule, NOT_RUN)
    ours, ok, numbers = spec.judge(runs)
    return ClaimRow(spec.key, spec.claim, spec.metric, ours, spec.rule, HOLDS if ok else FAILS, numbers)


def _get(runs: Runs, label: str, key: str) -> Stat:
    s = stat(runs, label, key)
    assert s is not None  # _row checked the label has runs
    return s


def _zero_every_seed(label: str, key: str, also: str | None = None) -> Judge:
    def judge(runs: Runs) -> tuple[str, bool, dict[str, Any]]:
        s = _get(runs, label, key)
        bad = sum(1 for v in s.values if v != 0)
        text = f"{key} {s.text()}; seeds with any: {bad} of {s.n}"
        numbers: dict[str, Any] = {key: s.as_json(), "seeds_violating": bad}
        if also is not None:
            a = _get(runs, label, also)
            text += f"; {also} {a.text()}"
            numbers[also] = a.as_json()
        return text, bad == 0, numbers

    return judge


def _safety_rows(label: str, who: str, tag: str) -> list[_Spec]:
    """S1, S2, G1, G2 of the run label ``label`` (``who`` names it in the claim, ``tag`` ends the key)."""
    return [
        _Spec(f"S1{tag}", f"{who} is safe: no collision (Fig. 3a)", "collisions (robot pairs closer than the "
              "robot diameter + robots inside an obstacle, summed over steps)", "holds if 0 in every seed",
              (label,), _zero_every_seed(label, "collisions")),
        _Spec(f"S2{tag}", f"{who} is safe: the Fig. 3a margin stays positive", "steps_negative_margin, "
              "min_safety_margin [m]", "holds if steps_negative_margin = 0 in every seed", (label,),
              _zero_every_seed(label, "steps_negative_margin", "min_safety_margin")),
        _Spec(f"G1{tag}", f"{who} keeps the swarm globally connected (Fig. 3b)", "disconnected_steps_global "
              "(steps with lambda2 = 0), min_lambda2", "holds if 0 in every seed", (label,),
              _zero_every_seed(label, "disconnected_steps_global", "min_lambda2")),
        _Spec(f"G2{tag}", f"{who} keeps every subgroup connected", "disconnected_steps_subgroup (steps with "
              "some subgroup's lambda2 = 0), min_lambda2_subgroup", "holds if 0 in every seed", (label,),
              _zero_every_seed(label, "disconnected_steps_subgroup", "min_lambda2_subgroup")),
    ]


def _ratio_row(dec: str, central: str, who: str, tag: str) -> _Spec:
    """R1: ``dec``'s mean perturbation over ``central``'s, seed by seed."""

    def ratio(runs: Runs) -> tuple[str, bool, dict[str, Any]]:
        d, c = _get(runs, dec, "mean_perturbation"), _get(runs, central, "mean_perturbation")
        pairs = min(d.n, c.n)  # seed by seed (the lists are in seed order)
        r = Stat(tuple(a / b if b else math.nan for a, b in zip(d.values[:pairs], c.values[:pairs], strict=True)))
        ok = all(abs(v - 1.0) <= RATIO_TOLERANCE for v in r.values)
        text = (f"ratio {r.text()} (min {fmt(min(r.values))}, max {fmt(max(r.values))}); {dec} {d.text()}, "
                f"{central} {c.text()}")
        return text, ok, {"ratio": r.as_json(), dec: d.as_json(), central: c.as_json()}

    return _Spec(f"R1{tag}", f"{who}, decentralised, performs like the centralised solution (Fig. 3c)",
                 f"mean_perturbation ratio {dec} / {central}, seed by seed",
                 f"holds if every seed's ratio is within 1 ± {RATIO_TOLERANCE:g}", (dec, central), ratio)


def _compare(key: str, worse: str, factor: float) -> Judge:
    """``worse``'s mean of ``key`` at least ``factor`` x Dec-LCT's (``factor`` 1: strictly greater)."""

    def judge(runs: Runs) -> tuple[str, bool, dict[str, Any]]:
        d, w = _get(runs, DEC, key), _get(runs, worse, key)
        times = w.mean / d.mean if d.mean else math.inf
        ok = w.mean >= factor * d.mean if factor != 1.0 else w.mean > d.mean
        return (f"{worse} {w.text()}, {DEC} {d.text()} (ratio {fmt(times)})", ok,
                {worse: w.as_json(), DEC: d.as_json(), "times": times})

    return judge


def _mccst(label: str) -> Judge:
    def judge(runs: Runs) -> tuple[str, bool, dict[str, Any]]:
        g, sg = _get(runs, label, "disconnected_steps_global"), _get(runs, label, "disconnected_steps_subgroup")
        either = _get(runs, label, "disconnected_steps")
        hit = sum(1 for v in either.values if v > 0)
        text = f"global {g.text()}, subgroup {sg.text()}; seeds disconnected: {hit} of {either.n}"
        return text, hit > either.n / 2, {"disconnected_steps_global": g.as_json(),
                                          "disconnected_steps_subgroup": sg.as_json(), "seeds_disconnected": hit}

    return judge


def connected(runs: Runs, label: str) -> bool:
    """No step with lambda2 = 0, globally or in a subgroup, in any seed of ``label``."""
    return all(v == 0 for v in _get(runs, label, "disconnected_steps").values)


def _best(key: str, only_connected: bool = False) -> Judge:
    """Dec-LCT's mean of ``key`` <= every baseline's (with ``only_connected``: every baseline that stayed
    connected in every seed; none such: holds vacuously, and the cell says so)."""

    def judge(runs: Runs) -> tuple[str, bool, dict[str, Any]]:
        d = _get(runs, DEC, key)
        labels = [lab for lab in BASELINES if not only_connected or connected(runs, lab)]
        base = {lab: _get(runs, lab, key) for lab in labels}
        ok = all(d.mean <= s.mean for s in base.values())
        numbers = {DEC: d.as_json(), **{lab: s.as_json() for lab, s in base.items()}, "baselines": labels}
        if not base:
            return f"{DEC} {d.text()}; no baseline stayed connected", ok, {**numbers, "best_baseline": None}
        best = min(base, key=lambda lab: base[lab].mean)
        which = f"best connected baseline ({len(base)} of {len(BASELINES)})" if only_connected else "best baseline"
        return f"{DEC} {d.text()}; {which} {best} {base[best].text()}", ok, {**numbers, "best_baseline": best}

    return judge


def _mccst_row(key: str, label: str, rows: str, tag: str = "") -> _Spec:
    """M1 / M2: MCCST run ``label`` (its safety ``rows`` named in the claim) disconnects."""
    return _Spec(f"{key}{tag}", f"MCCST (no uncertainty) disconnects (Fig. 2f), {rows} safety rows"
                 + (f", {tag[1:]}" if tag else ""), "disconnected_steps_global, disconnected_steps_subgroup",
                 "holds if disconnected (either) in more than half the seeds", (label,), _mccst(label))


def _variant_rows(label: str) -> list[_Spec]:
    """The rows of a variant run label (none if ``label`` is no variant of dec-lct, central-lct or an MCCST)."""
    for base in (DEC, CENTRAL, MCCST_CERTAIN, MCCST_UNCERTAIN):
        reading = reading_of(label, base)
        if reading is None:
            continue
        tag = f"/{reading}"
        if base == DEC:
            who = f"Dec-LCT ({reading})"
            return [*_safety_rows(label, who, tag), _ratio_row(label, variant(CENTRAL, reading), who, tag)]
        if base == CENTRAL:
            rows = _safety_rows(label, f"Central LCT ({reading})", tag)
            return [rows[0], rows[2], rows[3]]  # S1, G1, G2
        return [_mccst_row("M1" if base == MCCST_CERTAIN else "M2", label,
                           "certain" if base == MCCST_CERTAIN else "uncertainty-aware", tag)]
    return []


def specs(labels: Sequence[str]) -> list[_Spec]:
    """The claims for a grid of run labels: the paper's, then the rows of every variant label, in the order of
    ``labels`` (see the module's "Variant rows")."""
    out = _safety_rows(DEC, "Dec-LCT", "")
    out += [
        _Spec("F1", "The fixed initial communication graph deadlocks (Fig. 2e)", "final_task_distance [m] "
              "(mean distance to the task after the last step)", f"holds if {FIXED_GRAPH}'s mean is >= "
              f"{DEADLOCK_FACTOR:g} × {DEC}'s", (DEC, FIXED_GRAPH),
              _compare("final_task_distance", FIXED_GRAPH, DEADLOCK_FACTOR)),
        _Spec("F2", "The fixed initial LCT has worse task performance (Fig. 2d)", "final_task_distance [m]",
              f"holds if {FIXED_LCT}'s mean > {DEC}'s", (DEC, FIXED_LCT),
              _compare("final_task_distance", FIXED_LCT, 1.0)),
        _mccst_row("M1", MCCST_CERTAIN, "certain"),
        _mccst_row("M2", MCCST_UNCERTAIN, "uncertainty-aware"),
        _Spec("B1", "Dec-LCT has the best task performance (Fig. 3d)", "final_task_distance [m]",
              f"holds if {DEC}'s mean <= every baseline's ({', '.join(BASELINES)})", (DEC, *BASELINES),
              _best("final_task_distance")),
        _Spec("B2", "Dec-LCT has the least control perturbation (Fig. 3c)", "mean_perturbation [(m/s)²] (Fig. 3c "
              "averaged over steps)", f"holds if {DEC}'s mean <= every baseline's", (DEC, *BASELINES),
              _best("mean_perturbation")),
        _Spec("B1c", "... best task performance while keeping connectivity (§IV: \"while guaranteeing ... "
              "connectivity\")", "final_task_distance [m]; disconnected_steps", f"holds if {DEC}'s mean <= that of "
              "every baseline with disconnected_steps = 0 in every seed", (DEC, *BASELINES),
              _best("final_task_distance", only_connected=True)),
        _Spec("B2c", "... least control perturbation while keeping connectivity", "mean_perturbation; "
              "disconnected_steps", f"holds if {DEC}'s mean <= that of every baseline with disconnected_steps = 0 "
              "in every seed", (DEC, *BASELINES), _best("mean_perturbation", only_connected=True)),
    ]
    out.append(_ratio_row(DEC, CENTRAL, "Dec-LCT", ""))
    for lab in labels:
        out += _variant_rows(lab)
    return out


def notes(labels: Sequence[str]) -> list[str]:
    """Lines for under the claims table: per reading with variant rows, which runs they are of, and, when it has
    a central-lct run but no dec-lct run, that it has no R1 row and why."""
    bases = (DEC, CENTRAL, MCCST_CERTAIN, MCCST_UNCERTAIN)
    readings: dict[str, set[str]] = {}
    for lab in labels:
        for base in bases:
            reading = reading_of(lab, base)
            if reading is not None:
                readings.setdefault(reading, set()).add(base)
    out = []
    for reading, have in readings.items():
        what, why = READINGS.get(reading, (f"[control] {reading}", ""))
        runs = ", ".join(variant(b, reading) for b in bases if b in have)
        line = f"Rows `.../{reading}` are of {runs}: {what}; the rules are those of the rows without the suffix."
        if CENTRAL in have and DEC not in have:
            line += (f" There is no R1/{reading} (decentralised ≈ centralised): no dec-lct run reads the graph so to "
                     f"compare with {variant(CENTRAL, reading)}" + (f"; {why}." if why else "."))
        out.append(line)
    return out


def evaluate(runs: Runs) -> list[ClaimRow]:
    """Every claim row for these runs (labels in ``runs``; see ``specs``)."""
    return [_row(spec, runs) for spec in specs(list(runs))]


CLAIM_COLUMNS = ("key", "paper's claim (§IV)", "metric (summary.json)", "ours", "verdict rule", "verdict")


def _ours_head(seeds: int) -> str:
    return f"ours (mean ± sd over {seeds} seeds)" if seeds > 1 else "ours (1 seed)"


def _verdict_cell(r: ClaimRow) -> str:
    return f"**{r.verdict}**" if r.verdict == HOLDS else r.verdict


def claims_table(rows: Sequence[ClaimRow], seeds: int) -> str:
    """Markdown: one line per claim; the "ours" column is named with the seed count."""
    head = [c if c != "ours" else _ours_head(seeds) for c in CLAIM_COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = " | ".join(_md(x) for x in (r.key, r.claim, r.metric, r.ours, r.rule))
        lines.append(f"| {cells} | {_verdict_cell(r)} |")
    return "\n".join(lines)


def compact_table(rows: Sequence[ClaimRow], seeds: int) -> str:
    """Markdown for the project README: claim, ours and verdict only (``claims_table`` has the metric and
    the rule)."""
    lines = [f"| | paper's claim (§IV) | {_ours_head(seeds)} | verdict |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {_md(r.key)} | {_md(r.claim)} | {_md(r.ours)} | {_verdict_cell(r)} |")
    return "\n".join(lines)


SUMMARY_COLUMNS = ("collisions", "steps_negative_margin", "min_safety_margin", "disconnected_steps_global",
                   "disconnected_steps_subgroup", "min_lambda2", "min_lambda2_subgroup", "final_task_distance",
                   "mean_perturbation", "infeasible_steps", "wall_s")
"""Per-label table: these summary.json keys, mean ± sd over the label's runs."""


def summary_table(runs: Runs) -> str:
    """Markdown: one line per run label, the mean ± sd of each of ``SUMMARY_COLUMNS`` over its runs."""
    lines = ["| run | runs | " + " | ".join(SUMMARY_COLUMNS) + " |", "|" + "---|" * (len(SUMMARY_COLUMNS) + 2)]
    for label, got in runs.items():
        if not got:
            continue
        cells = []
        for key in SUMMARY_COLUMNS:
            s = stat(runs, label, key)
            cells.append("n/a" if s is None else s.text())
        lines.append(f"| {_md(label)} | {len(got)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _md(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")
