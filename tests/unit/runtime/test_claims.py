"""The claims table of ``swarm reproduce`` on hand-made summaries: numbers are the seeds' mean and sample sd,
verdicts follow the stated rules, missing runs say "not run", variant labels get their own rows (the central
methods' graph=measured reading: S1, G1, G2 of central-lct and M1 of MCCST, no R1, and a note saying why); the
run grid takes a variant only when this build's ControlConfig knows its overrides, and has no dec-lct
graph=measured run (a ConfigError by design); bad input is one line."""

from __future__ import annotations

import dataclasses
import statistics
from pathlib import Path
from typing import Any

import pytest

from swarm_agents.cli import main as swarm_main
from swarm_agents.core.config import ConfigError, ControlConfig
from swarm_agents.runtime import claims
from swarm_agents.runtime.reproduce import VARIANTS, Job, Options, Variant, grid, plan
from swarm_agents.runtime.run import load

GOOD: dict[str, Any] = {"collisions": 0, "steps_negative_margin": 0, "min_safety_margin": 0.01,
                        "disconnected_steps": 0, "disconnected_steps_global": 0, "disconnected_steps_subgroup": 0,
                        "min_lambda2": 0.02, "min_lambda2_subgroup": 0.5, "final_task_distance": 0.2,
                        "mean_perturbation": 0.05}


def runs_of(**changes: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Three seeds of every paper label, all GOOD unless changed (label with spaces/dashes -> underscores)."""
    labels = (claims.DEC, claims.CENTRAL, *claims.BASELINES, claims.NOMINAL)
    out = {lab: [dict(GOOD) for _ in range(3)] for lab in labels}
    for lab in claims.BASELINES:  # baselines: worse task, more perturbation
        for s in out[lab]:
            s.update(final_task_distance=0.3, mean_perturbation=0.07)
    for key, per_seed in changes.items():
        label = next(lab for lab in out if lab.replace(" ", "_").replace("-", "_").replace("(", "").replace(")", "")
                     == key)
        out[label] = [{**out[label][k], **per_seed[k]} for k in range(3)]
    return out


def by_key(rows: list[claims.ClaimRow]) -> dict[str, claims.ClaimRow]:
    return {r.key: r for r in rows}


def test_stat_is_the_mean_and_the_sample_sd() -> None:
    s = claims.Stat((0.1, 0.4, 0.25))
    assert s.mean == pytest.approx(statistics.mean([0.1, 0.4, 0.25]))
    assert s.sd == pytest.approx(statistics.stdev([0.1, 0.4, 0.25]))
    assert s.text() == f"{s.mean:.4g} ± {s.sd:.2g}"
    assert claims.Stat((3.0,)).sd is None and claims.Stat((3.0,)).text() == "3"


def test_paper_claims_hold_on_runs_that_show_them() -> None:
    runs = runs_of(fixed_graph=[{"final_task_distance": 0.5}] * 3,
                   mccst_certain_safety=[{"disconnected_steps": 4, "disconnected_steps_global": 4}] * 3,
                   mccst_uncertain_safety=[{"disconnected_steps": 1, "disconnected_steps_subgroup": 1}, {}, {
                       "disconnected_steps": 2, "disconnected_steps_global": 2}])
    rows = by_key(claims.evaluate(runs))
    assert list(rows) == ["S1", "S2", "G1", "G2", "F1", "F2", "M1", "M2", "B1", "B2", "B1c", "B2c", "R1"]
    assert all(r.verdict == claims.HOLDS for r in rows.values()), {k: r.ours for k, r in rows.items()}
    assert rows["M2"].numbers["seeds_disconnected"] == 2  # 2 of 3 seeds: more than half
    assert rows["F1"].numbers["times"] == pytest.approx(0.5 / 0.2)
    assert rows["B1"].numbers["best_baseline"] == claims.FIXED_LCT  # ties go to the first baseline
    assert rows["B1c"].numbers["baselines"] == [claims.FIXED_LCT, claims.FIXED_GRAPH]  # the MCCSTs disconnect
    assert rows["R1"].numbers["ratio"]["values"] == [1.0, 1.0, 1.0]


def test_verdicts_follow_the_rules_when_claims_fail() -> None:
    runs = runs_of(dec_lct=[{"collisions": 0, "steps_negative_margin": 2, "min_safety_margin": -0.01},
                            {"collisions": 1, "disconnected_steps_subgroup": 3},
                            {"mean_perturbation": 0.2, "disconnected_steps_global": 1}],
                   fixed_graph=[{"final_task_distance": 0.35}] * 3,  # worse but not 2x dec-lct's mean
                   mccst_certain_safety=[{"disconnected_steps": 5}, {}, {}])  # 1 of 3 seeds only
    rows = by_key(claims.evaluate(runs))
    for key in ("S1", "S2", "G1", "G2", "F1", "M1", "M2", "B2", "R1"):
        assert rows[key].verdict == claims.FAILS, key
    assert rows["F2"].verdict == rows["B1"].verdict == rows["B1c"].verdict == claims.HOLDS
    assert rows["B2c"].verdict == claims.FAILS  # 0.1 against the connected baselines' 0.07
    assert rows["B2c"].numbers["baselines"] == [claims.FIXED_LCT, claims.FIXED_GRAPH, claims.MCCST_UNCERTAIN]
    dec = [s["mean_perturbation"] for s in runs[claims.DEC]]
    assert rows["R1"].numbers["ratio"]["values"] == pytest.approx([d / 0.05 for d in dec])
    assert rows["S1"].numbers["seeds_violating"] == 1 and rows["S2"].numbers["seeds_violating"] == 1
    assert rows["S2"].numbers["min_safety_margin"]["mean"] == pytest.approx(statistics.mean([-0.01, 0.01, 0.01]))


def test_a_baseline_that_wins_by_disconnecting_counts_only_in_the_strict_reading() -> None:
    lost = {"disconnected_steps": 7, "final_task_distance": 0.1, "mean_perturbation": 0.01}
    runs = runs_of(mccst_certain_safety=[lost] * 3)
    rows = by_key(claims.evaluate(runs))
    assert rows["B1"].verdict == rows["B2"].verdict == claims.FAILS
    assert rows["B1c"].verdict == rows["B2c"].verdict == claims.HOLDS
    assert "best baseline mccst (certain safety) 0.1 ± 0" in rows["B1"].ours
    every = runs_of(**{lab: [lost] * 3 for lab in ("fixed_lct", "fixed_graph", "mccst_certain_safety",
                                                     "mccst_uncertain_safety")})
    vacuous = by_key(claims.evaluate(every))["B2c"]
    assert vacuous.verdict == claims.HOLDS and "no baseline stayed connected" in vacuous.ours


def test_missing_runs_are_not_run() -> None:
    runs = runs_of()
    del runs[claims.FIXED_GRAPH]
    rows = by_key(claims.evaluate(runs))
    assert rows["F1"].verdict == rows["B1"].verdict == rows["B2"].verdict == rows["B2c"].verdict == claims.NOT_RUN
    assert rows["F1"].ours == "not run: fixed-graph"
    assert rows["F2"].verdict == claims.HOLDS
    assert not [k for k in rows if "/" in k] and claims.notes(list(runs)) == []
    table = claims.claims_table(list(rows.values()), 3)
    assert "ours (mean ± sd over 3 seeds)" in table and table.count("\n") == len(rows) + 1


def test_the_measured_reading_has_central_rows_and_no_r1() -> None:
    assert claims.CENTRAL_MEASURED == "central-lct (graph=measured)"
    assert claims.MCCST_CERTAIN_MEASURED == "mccst (certain safety, graph=measured)"
    runs = runs_of(fixed_graph=[{"final_task_distance": 0.5}] * 3,
                   mccst_certain_safety=[{"disconnected_steps": 4, "disconnected_steps_global": 4}] * 3,
                   mccst_uncertain_safety=[{"disconnected_steps": 2, "disconnected_steps_subgroup": 2}] * 3)
    central = [dict(GOOD) for _ in range(3)]
    central[1].update(collisions=2, steps_negative_margin=5, min_safety_margin=-0.03)  # S2 has no measured row
    central[2].update(disconnected_steps=3, disconnected_steps_subgroup=3, min_lambda2_subgroup=0.0)
    mccst = [{**GOOD, "disconnected_steps": 6, "disconnected_steps_global": 6}, dict(GOOD), dict(GOOD)]
    runs[claims.CENTRAL_MEASURED], runs[claims.MCCST_CERTAIN_MEASURED] = central, mccst
    rows = by_key(claims.evaluate(runs))
    paper = ["S1", "S2", "G1", "G2", "F1", "F2", "M1", "M2", "B1", "B2", "B1c", "B2c", "R1"]
    assert list(rows) == [*paper, "S1/graph=measured", "G1/graph=measured", "G2/graph=measured",
                          "M1/graph=measured"]
    assert all(rows[k].verdict == claims.HOLDS for k in paper), {k: rows[k].ours for k in paper}
    s1, g1, g2, m1 = (rows[f"{k}/graph=measured"] for k in ("S1", "G1", "G2", "M1"))
    assert "Central LCT (graph=measured)" in s1.claim and "graph=measured" in m1.claim
    assert s1.verdict == claims.FAILS and s1.numbers["seeds_violating"] == 1  # seed 1's collisions
    assert s1.numbers["collisions"]["mean"] == pytest.approx(statistics.mean([0, 2, 0]))
    assert s1.numbers["collisions"]["sd"] == pytest.approx(statistics.stdev([0, 2, 0]))
    assert g1.verdict == claims.HOLDS and g1.numbers["min_lambda2"]["values"] == [0.02] * 3
    assert g2.verdict == claims.FAILS and g2.numbers["min_lambda2_subgroup"]["values"] == [0.5, 0.5, 0.0]
    assert m1.verdict == claims.FAILS and m1.numbers["seeds_disconnected"] == 1  # 1 of 3: not more than half
    assert m1.numbers["disconnected_steps_global"]["values"] == [6, 0, 0]
    assert rows["M1"].verdict == claims.HOLDS  # the default reading's MCCST disconnects in every seed
    mccst[1].update(disconnected_steps=1, disconnected_steps_subgroup=1)  # 2 of 3 now
    again = by_key(claims.evaluate(runs))["M1/graph=measured"]
    assert again.verdict == claims.HOLDS and again.numbers["seeds_disconnected"] == 2
    note, = claims.notes(list(runs))
    assert "central-lct (graph=measured), mccst (certain safety, graph=measured)" in note
    assert "There is no R1/graph=measured" in note and "dec-lct refuses graph = \"measured\" by design" in note
    del runs[claims.MCCST_CERTAIN_MEASURED]  # a label not run has no rows
    assert [k for k in by_key(claims.evaluate(runs)) if "/" in k] == ["S1/graph=measured", "G1/graph=measured",
                                                                     "G2/graph=measured"]


def test_other_variants_keep_their_rows() -> None:
    runs = runs_of()
    runs["dec-lct (rho=0.3)"] = [{**GOOD, "mean_perturbation": 0.06} for _ in range(3)]
    runs["mccst (uncertain safety, graph=measured)"] = [{**GOOD, "disconnected_steps": 1}] * 3
    runs["fixed-lct (graph=measured)"] = [dict(GOOD) for _ in range(3)]  # no claim is about it
    rows = by_key(claims.evaluate(runs))
    assert [k for k in rows if "/" in k] == ["S1/rho=0.3", "S2/rho=0.3", "G1/rho=0.3", "G2/rho=0.3", "R1/rho=0.3",
                                             "M2/graph=measured"]
    assert rows["R1/rho=0.3"].verdict == claims.NOT_RUN  # its central run is missing
    assert "not run: central-lct (rho=0.3)" in rows["R1/rho=0.3"].ours
    assert rows["M2/graph=measured"].verdict == claims.HOLDS
    runs["central-lct (rho=0.3)"] = [dict(GOOD) for _ in range(3)]
    r1 = by_key(claims.evaluate(runs))["R1/rho=0.3"]
    assert r1.verdict == claims.FAILS and r1.numbers["ratio"]["values"] == pytest.approx([0.06 / 0.05] * 3)
    notes = claims.notes(list(runs))
    assert len(notes) == 2 and not any("There is no R1/rho=0.3" in n for n in notes)
    assert claims.reading_of("mccst (certain safety)", claims.DEC) is None
    assert claims.reading_of("mccst (certain safety, graph=measured)", claims.MCCST_CERTAIN) == "graph=measured"
    assert claims.reading_of("mccst (certain safety, graph=measured)", claims.MCCST_UNCERTAIN) is None


def test_the_grid_takes_a_variant_only_when_the_config_has_its_fields(tmp_path: Path) -> None:
    fields = frozenset(f.name for f in dataclasses.fields(ControlConfig))
    without, notes = grid(fields=fields - {"graph"})
    assert [v.label for v in without] == [v.label for v in VARIANTS if "graph" not in dict(v.control)]
    assert notes == [f"{lab}: left out, this build's ControlConfig has no field graph"
                     for lab in (claims.CENTRAL_MEASURED, claims.MCCST_CERTAIN_MEASURED)]
    with_graph, notes = grid(fields=fields | {"graph"})
    assert [v.label for v in with_graph] == [v.label for v in VARIANTS] and not notes
    measured = {v.label: (v.method, dict(v.control)) for v in with_graph if "graph" in dict(v.control)}
    assert measured == {claims.CENTRAL_MEASURED: ("central-lct", {"graph": "measured"}),
                        claims.MCCST_CERTAIN_MEASURED: ("mccst", {"mccst_uncertain_safety": False,
                                                                  "graph": "measured"})}
    mccst, _ = grid(methods=("mccst",), fields=fields)
    assert [(v.label, v.control) for v in mccst] == [
        ("mccst (certain safety)", (("mccst_uncertain_safety", False),)),
        ("mccst (uncertain safety)", (("mccst_uncertain_safety", True),)),
        ("mccst (certain safety, graph=measured)", (("mccst_uncertain_safety", False), ("graph", "measured")))]
    extra = (*VARIANTS, Variant("dec-lct (rho=0.3)", "dec-lct", (("admm_rho", 0.3),)))
    assert "dec-lct (rho=0.3)" in [v.label for v in grid(extra, fields=fields)[0]]
    # every default variant is accepted by its method (plan checks them all); dec-lct refuses graph=measured
    assert [v.label for v in plan(Options(scenarios=("paper48",), seeds=1, steps=3, runs=tmp_path))[1]] == \
        [v.label for v in VARIANTS]
    dec = Variant("dec-lct (graph=measured)", "dec-lct", (("graph", "measured"),))
    with pytest.raises(ConfigError, match="graph: \"measured\" is for the central methods"):
        load(Job("paper48", "paper48", dec, 0, 3, tmp_path / "dec").options())


@pytest.mark.parametrize(("args", "message"), [
    (["--seeds", "0"], "--seeds: must be >= 1"),
    (["--steps", "0"], "--steps: must be >= 1"),
    (["--jobs", "0"], "--jobs: must be >= 1"),
    (["--scenarios", "paper99"], "--scenarios:"),
    (["--scenarios", f"paper48,{Path(__file__).parents[3] / 'deploy/scenarios/paper48.toml'}"],
     "scenario 'paper48' a second time"),
    (["--methods", "dec-lct,magic"], "--methods: unknown"),
    (["--steps", "10", "--snapshot-steps", "5,10"], "--snapshot-steps 10: beyond"),
    (["--snapshot-steps", "a"], "--snapshot-steps"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                                          message: str) -> None:
    rc = swarm_main(["reproduce", "--out", str(tmp_path / "out"), "--runs", str(tmp_path / "runs"), *args])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("swarm reproduce: error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "runs").exists()  # nothing ran
