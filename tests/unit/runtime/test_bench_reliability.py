"""``swarm bench reliability`` on a tiny config: the rows are the plans, the numbers are the summaries'."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from swarm_agents.cli import main as swarm_main
from swarm_agents.runtime.bench_reliability import (
    COLUMNS,
    PLAN_FACTORIES,
    PLANS,
    fault_window,
    make_plan,
    parse_plans,
)
from transport.fault import FaultPlan

ROBOTS, STEPS = 12, 15


def rows_of(md: str) -> dict[str, dict[str, str]]:
    lines = [ln for ln in md.strip().splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    assert tuple(head) == COLUMNS and set(lines[1]) <= {"|", "-"}
    out: dict[str, dict[str, str]] = {}
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        assert len(cells) == len(COLUMNS), ln
        out[cells[0]] = dict(zip(COLUMNS, cells, strict=True))
    return out


def test_plans_scale_to_short_runs_and_the_partition_splits_by_subgroup() -> None:
    assert fault_window(250) == (100, 30) and fault_window(1000) == (100, 30) and fault_window(15) == (6, 3)
    plan = make_plan("partition", "paper48", None, 250)
    (part,) = plan.faults.partitions
    sides, window = part.spec().split("@")
    a, b = ({int(r) for r in side.split(",")} for side in sides.split("|"))
    assert window == "100-130" and not a & b and a | b == set(range(48)) and len(a) == len(b) == 24
    assert not plan.kills and make_plan("kill", "paper48", None, 250).kills == ((24, 100),)
    assert make_plan("kill", "paper48", None, 250).faults.is_noop
    assert make_plan("delay50j20", "paper48", None, 250).faults == FaultPlan(delay_ms=30.0, jitter_ms=40.0)
    assert make_plan("drop10", "paper48", None, 250).description == "10 % drops"
    assert PLANS == tuple(PLAN_FACTORIES) == ("none", "drop10", "drop30", "delay20", "delay50j20", "kill", "partition")
    assert all(make_plan(name, "small8", None, 20).name == name for name in PLANS)
    with pytest.raises(ValueError, match="unknown plan"):
        make_plan("flood", "paper48", None, 250)
    assert parse_plans("all") == PLANS and parse_plans("none, kill") == ("none", "kill")
    with pytest.raises(ValueError, match="unknown"):
        parse_plans("none,flood")


def test_bench_reliability_tiny_table_comes_from_the_summaries(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                                ) -> None:
    plans = ("none", "drop30", "kill", "partition")
    rc = swarm_main(["bench", "reliability", "--robots", str(ROBOTS), "--steps", str(STEPS), "--seeds", "1",
                     "--plans", ",".join(plans), "--out", str(tmp_path)])
    assert rc == 0
    captured = capsys.readouterr()
    assert captured.err.count("[bench reliability]") == len(plans)  # one progress line per run
    rows = rows_of(captured.out)
    assert list(rows) == list(plans)
    summaries: dict[str, dict[str, Any]] = {
        p: json.loads((tmp_path / f"{p}-s0" / "summary.json").read_text()) for p in plans}
    for plan, row in rows.items():
        s = summaries[plan]
        assert row["runs"] == "1" and row["steps recorded / run"] == f"{s['steps_completed']}/{STEPS}"
        assert int(row["collisions"]) == s["collisions"]
        assert int(row["lambda2=0 steps (global)"]) == s["disconnected_steps_global"]
        assert int(row["lambda2=0 steps (subgroup)"]) == s["disconnected_steps_subgroup"]
        assert int(row["deadline steps"]) == s["fallback_steps"]["timeouts"]
        assert int(row["tree-fallback steps"]) == s["fallback_steps"]["tree_fallback"]
        assert int(row["slack steps"]) == s["infeasible_steps"]
        assert int(row["missing commands"]) == s["missing_commands"]
        assert int(row["dropped by fault layer"]) == s["messages_dropped_by_fault"]
        assert int(row["dropped by validation"]) == s["bad_messages_dropped"] == 0
        assert s["bad_messages_by_reason"] == {}
    assert rows["none"]["dropped by fault layer"] == "0" and rows["none"]["deadline steps"] == "0"
    assert int(rows["drop30"]["dropped by fault layer"]) > 0 and summaries["drop30"]["faults"]["drop"] == 0.3
    assert int(rows["partition"]["dropped by fault layer"]) > 0 and summaries["partition"]["agent_hosts"] == 1
    assert rows["kill"]["robots killed"] == "1" and rows["kill"]["peer losses seen"] == "1"
    assert summaries["kill"]["killed_robots"] == [ROBOTS // 2] and summaries["kill"]["kills"] == [[ROBOTS // 2, 6]]
    assert rows["none"]["robots killed"] == "0"


def test_bench_reliability_runs_the_scenario_it_is_given(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = swarm_main(["bench", "reliability", "--scenario", "small8", "--steps", "3", "--seeds", "1", "--plans",
                     "none", "--out", str(tmp_path)])
    assert rc == 0 and rows_of(capsys.readouterr().out)["none"]["steps recorded / run"] == "3/3"
    summary = json.loads((tmp_path / "none-s0" / "summary.json").read_text())
    assert summary["scenario"] == "small8" and summary["n_robots"] == 8


@pytest.mark.parametrize("args", [["--scenario", "no-such-scenario"], ["--robots", "0"]])
def test_bench_reliability_refuses_a_bad_scenario_before_running(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                 args: list[str]) -> None:
    rc = swarm_main(["bench", "reliability", *args, "--steps", "3", "--seeds", "1", "--plans", "none",
                     "--out", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("swarm bench reliability: error: ") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()
