"""``swarm bench safety``: parallel workers give the same table as one process; complete runs are reused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from swarm_agents.runtime.bench_safety import bench_safety


def test_workers_and_resume_give_the_same_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    serial = bench_safety(seeds=2, methods=("mccst",), steps=3, out=tmp_path / "a", progress=False)
    parallel = bench_safety(seeds=2, methods=("mccst",), steps=3, out=tmp_path / "b", progress=False, workers=2)
    assert serial == parallel
    rows = [r for r in serial.splitlines() if r.startswith("| raw") or r.startswith("| kalman")]
    assert [r.split(" | ")[3] for r in rows] == ["2", "2"]  # seeds per configuration
    # a complete run dir is reused, an incomplete one (steps_completed short) is run again
    broken = tmp_path / "a" / "paper48-kf-mccst-s1" / "summary.json"
    summary = json.loads(broken.read_text())
    broken.write_text(json.dumps({**summary, "steps_completed": 1}))
    again = bench_safety(seeds=2, methods=("mccst",), steps=3, out=tmp_path / "a", progress=True)
    assert "reusing 3 complete runs" in capsys.readouterr().err
    assert again == serial
    assert json.loads(broken.read_text())["steps_completed"] == 3
