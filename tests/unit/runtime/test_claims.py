"""The claims table of ``swarm reproduce`` on hand-made summaries: numbers are the seeds' mean and sample sd,
verdicts follow the stated rules, missing runs say "not run", extra Dec-LCT variants get their own rows; the
run grid takes a variant only when this build's ControlConfig knows its overrides; bad input is one line."""

from __future__ import annotations

import dataclasses
import statistics
from pathlib import Path
from typing import Any

import pytest

from swarm_agents.cli import main as swarm_main
from swarm_agents.core.config import ControlConfig
from swarm_agents.runtime import claims
from swarm_agents.runtime.reproduce import VARIANTS, Variant, grid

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


def test_missing_runs_are_not_run_and_extra_dec_variants_get_rows() -> None:
    runs = runs_of()
    del runs[claims.FIXED_GRAPH]
    runs["dec-lct (graph=measured)"] = [dict(GOOD) for _ in range(3)]
    rows = by_key(claims.evaluate(runs))
    assert rows["F1"].verdict == rows["B1"].verdict == rows["B2"].verdict == rows["B2c"].verdict == claims.NOT_RUN
    assert rows["F2"].verdict == claims.HOLDS
    extra = [k for k in rows if k.endswith("/graph=measured")]
    assert extra == ["S1/graph=measured", "S2/graph=measured", "G1/graph=measured", "G2/graph=measured",
                     "R1/graph=measured"]
    assert rows["R1/graph=measured"].verdict == claims.NOT_RUN  # its central run is missing
    assert "not run: central-lct (graph=measured)" in rows["R1/graph=measured"].ours
    table = claims.claims_table(list(rows.values()), 3)
    assert "ours (mean ± sd over 3 seeds)" in table and table.count("\n") == len(rows) + 1


def test_the_grid_takes_a_variant_only_when_the_config_has_its_fields() -> None:
    fields = frozenset(f.name for f in dataclasses.fields(ControlConfig))
    without, notes = grid(fields=fields - {"graph"})
    assert [v.label for v in without] == [v.label for v in VARIANTS if "graph" not in dict(v.control)]
    assert len(notes) == 2 and all("no field graph" in n for n in notes)
    with_graph, notes = grid(fields=fields | {"graph"})
    assert [v.label for v in with_graph] == [v.label for v in VARIANTS] and not notes
    assert "dec-lct (graph=measured)" in [v.label for v in with_graph]
    mccst, _ = grid(methods=("mccst",), fields=fields)
    assert [(v.label, v.control) for v in mccst] == [
        ("mccst (certain safety)", (("mccst_uncertain_safety", False),)),
        ("mccst (uncertain safety)", (("mccst_uncertain_safety", True),))]
    extra = (*VARIANTS, Variant("dec-lct (rho=0.3)", "dec-lct", (("admm_rho", 0.3),)))
    assert "dec-lct (rho=0.3)" in [v.label for v in grid(extra, fields=fields)[0]]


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
