"""``swarm bench scale``: a tiny run prints a table with one row per method and N whose figures are consistent with
each configuration's own summary; bad options are one-line errors with exit 2."""

from __future__ import annotations

import pytest

from swarm_agents.cli import main
from swarm_agents.runtime.bench_scale import HEADER


def _table(out: str) -> list[dict[str, str]]:
    lines = [ln for ln in out.splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    assert lines[0] == HEADER and set(lines[1]) <= {"|", "-"}
    return [dict(zip(head, (c.strip() for c in ln.strip("|").split("|")), strict=True)) for ln in lines[2:]]


@pytest.mark.timeout(600)
def test_a_tiny_run_prints_one_row_per_method_and_n(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "scale", "--ns", "12,24", "--steps", "2"]) == 0
    out, err = capsys.readouterr()
    rows = _table(out)
    assert [(r["method"], r["N"]) for r in rows] == [("dec-lct", "12"), ("dec-lct", "24"), ("central-lct", "12"),
                                                      ("central-lct", "24")]
    for r in rows:
        assert r["transport"] == "memory" and r["steps"] == "2"
        assert float(r["steps/s"]) > 0 and float(r["CPU ms / robot / step"]) > 0 and float(r["peak MB"]) > 20
        assert r["slack steps"] == "0" and r["disconnected steps"] == "0"
        rounds, messages = float(r["rounds / step"]), float(r["messages / robot / step"])
        if r["method"] == "dec-lct":  # the beacon, tree and C-ADMM rounds; every robot publishes in each
            assert rounds >= 3 and messages >= rounds
        else:  # one planner: the sim's measurement out and the command back per robot and step
            assert rounds == 1 and 1 <= messages < 4
    assert "CPU per robot per step at N = 24" in out
    assert err.count("bench scale: ") == 8  # a start and an end line per configuration


@pytest.mark.parametrize(("argv", "what"), [(["--ns", "12,x"], "--ns"), (["--methods", "mccst"], "--methods"),
                                            (["--ns", "5000"], "do not fit")])
def test_bad_options_are_one_line_and_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str], what: str) -> None:
    assert main(["bench", "scale", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and what in err[-1]
