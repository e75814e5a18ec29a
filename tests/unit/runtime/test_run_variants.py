"""Variants a reproduction table names: the C-BOX split (``conn_split``) and MCCST with or without
uncertainty-aware safety rows, set from ``--control``, a scenario's [control] table or the method name, and
recorded in summary.json. Bad values stop with one line and exit code 2.

Reference: the values asked for, compared with what summary.json and the loaded config say.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from swarm_agents.cli import main
from swarm_agents.runtime.run import RunOptions, load

REPO = Path(__file__).resolve().parents[3]
SMALL = ["run", "--transport", "memory", "--robots", "8", "--steps", "2", "--quiet"]


@pytest.mark.parametrize(("argv", "method", "conn_split"), [
    (["--method", "mccst"], "mccst", "fixed"),
    (["--method", "mccst", "--control", "mccst_uncertain_safety=true"], "mccst-uncertain", "fixed"),
    (["--method", "mccst-uncertain"], "mccst-uncertain", "fixed"),
    (["--method", "central-lct", "--control", 'conn_split="optimal"'], "central-lct", "optimal"),
])
def test_summary_names_the_variant_that_ran(tmp_path: Path, argv: list[str], method: str, conn_split: str) -> None:
    out = tmp_path / "run"
    assert main([*SMALL, *argv, "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == method
    assert summary["conn_split"] == conn_split
    assert summary["steps_completed"] == 2


def test_the_default_run_directory_is_named_after_the_variant() -> None:
    p = load(RunOptions(method="mccst", control_overrides=(("mccst_uncertain_safety", True),)))
    assert p.opts.method == "mccst-uncertain" and "-mccst-uncertain-" in p.out.name


def test_a_scenario_table_sets_conn_split(tmp_path: Path) -> None:
    text = (REPO / "deploy" / "scenarios" / "paper48.toml").read_text()
    assert "\n[control]\n" in text
    path = tmp_path / "opt48.toml"
    path.write_text(text.replace("\n[control]\n", '\n[control]\nconn_split = "optimal"\n'))
    assert load(RunOptions(scenario=str(path))).cfg.conn_split == "optimal"
    assert load(RunOptions()).cfg.conn_split == "fixed"


@pytest.mark.parametrize(("argv", "field"), [
    (["--control", 'conn_split="best"'], "conn_split"),
    (["--control", "conn_split=2"], "conn_split"),
    (["--control", 'conn_split="optimal"', "--control", "eps_split=[0.5, 0.3, 0.2]"], "eps_split"),
    (["--method", "mccst-certain"], "--method"),
])
def test_bad_variant_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  argv: list[str], field: str) -> None:
    assert main([*SMALL, *argv, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and f"error: {field}: " in err, err
    assert not (tmp_path / "run").exists()
