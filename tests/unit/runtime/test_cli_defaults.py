"""``swarm run``'s default per-round deadline follows the message faults asked for.

Reference: the rule as stated in the help text, evaluated by hand for each case; and a memory run with 10 %
drops and no explicit deadline, which must not lose a single step's commands to the 60 s step deadline (the
old 2 s default made 40 lossy ADMM rounds outlast it).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from swarm_agents.cli import build_parser, default_round_timeout_ms, main


@pytest.mark.parametrize(("argv", "expected"), [
    (["--transport", "memory"], 2000.0),
    ([], 30000.0),
    (["--transport", "memory", "--drop", "0.1"], 50.0),
    (["--transport", "memory", "--delay-ms", "50", "--jitter-ms", "20"], 140.0),
    (["--drop", "0.3"], 500.0),
    (["--delay-ms", "200", "--jitter-ms", "100"], 900.0),
    (["--partition", "0,1|2,3@5-10"], 500.0),
    (["--realtime", "10", "--drop", "0.2"], 25.0),
])
def test_default_round_timeout(argv: list[str], expected: float) -> None:
    assert default_round_timeout_ms(build_parser().parse_args(["run", *argv])) == pytest.approx(expected)


def test_a_lossy_memory_run_with_the_default_deadline_misses_no_command(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["run", "--transport", "memory", "--robots", "12", "--steps", "12", "--drop", "0.1", "--seed", "2",
                 "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["messages_dropped_by_fault"] > 0
    assert summary["missing_commands"] == 0


def test_graph_reading_from_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--control graph=measured reaches the config (summary.json says so); with dec-lct it is a one-line error and
    exit code 2 before anything runs; a bad value names the field."""
    out = tmp_path / "central"
    assert main(["run", "--transport", "memory", "--method", "central-lct", "--robots", "8", "--steps", "2",
                 "--control", "graph=measured", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["graph"] == "measured" and summary["radio_los"] is False
    capsys.readouterr()
    for argv, field in ((["--method", "dec-lct", "--control", "graph=measured"], "graph"),
                        (["--method", "central-lct", "--control", "graph=heard"], "graph"),
                        (["--method", "central-lct", "--control", "los_radius_m=-1"], "los_radius_m")):
        dec = tmp_path / "bad"
        assert main(["run", "--transport", "memory", "--steps", "2", *argv, "--out", str(dec), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"swarm run: error: {field}:") and err.count("\n") == 1, err
        assert not dec.exists()
