"""examples/telemetry_subscriber.py, an outside client in plain zenoh + msgpack, against a live Zenoh run.

A user's run, ``swarm run --transport zenoh`` (small8, STEPS lockstep steps, a router on a loopback port,
multicast scouting off as in every runtime session, the 8 robots in one agent process), and, started at the
same time, the example as a subprocess given nothing but the run directory: it waits for run.json, takes the
namespace and the endpoint from it, prints one line per step and exits on the run's ctl/stop.

Reference: the run's own files. Every printed line equals that step's row of metrics.csv (lambda2, subgroup
lambda2, safety margin, task distance, bit for bit) and the collisions of its /sim/metrics record in
recording.mcap; the steps printed are consecutive and end with the last one (a client that joins late misses
the first steps, nothing else). The example imports nothing but the standard library, zenoh and msgpack. And
the run's summary.json and run.json keys are all in docs/outputs.md, the Zenoh-only ones included.
"""

from __future__ import annotations

import ast
import csv
import json
import math
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from sim_server.recording import read_steps

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "telemetry_subscriber.py"
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
STEPS = 20
CSV_METRICS = ("lambda2", "lambda2_min_subgroup", "safety_margin", "task_distance")


def doc_section(text: str, level: str, title: str) -> str:
    """The text under the heading ``level title`` up to the next heading of that level or above."""
    body = text.split(f"\n{level} {title}\n", 1)[1]
    return re.split(rf"\n#{{1,{len(level)}}} ", body, maxsplit=1)[0]


def test_the_example_prints_the_runs_own_metrics(tmp_path: Path, endpoint: str,
                                                 leftovers: Callable[[str, float], dict[int, str]]) -> None:
    imported = {(n.module or "") if isinstance(n, ast.ImportFrom) else a.name
                for n in ast.walk(ast.parse(EXAMPLE.read_text())) if isinstance(n, ast.Import | ast.ImportFrom)
                for a in n.names}
    assert {m.split(".")[0] for m in imported} - set(sys.stdlib_module_names) <= {"zenoh", "msgpack"}, imported
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "swarm_agents.cli", "run", "--transport", "zenoh", "--scenario",
                            "small8", "--steps", str(STEPS), "--agents-per-process", "8", "--listen", endpoint,
                            "--out", str(out), "--quiet"], cwd=ROOT, env=ENV, text=True, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE)
    sub = subprocess.Popen([sys.executable, str(EXAMPLE), str(out)], cwd=tmp_path, env=ENV, text=True,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _, run_err = run.communicate(timeout=240)
        printed, sub_err = sub.communicate(timeout=30)
    finally:
        for proc in (run, sub):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert run.returncode == 0, run_err
    assert sub.returncode == 0, sub_err
    assert not leftovers(endpoint, 15.0)
    assert "0 bad messages" in sub_err, sub_err

    lines = [dict(kv.split("=", 1) for kv in line.split()) for line in printed.splitlines()]
    steps = [int(line["step"]) for line in lines]
    assert len(steps) >= STEPS // 2 and steps == list(range(steps[0], STEPS)), steps
    with open(out / "metrics.csv", newline="") as fh:
        rows = {int(r["step"]): r for r in csv.DictReader(fh)}
    collisions = {s["step"]: s["metrics"]["collisions"] for s in read_steps(out)}
    for step, line in zip(steps, lines, strict=True):
        for name in CSV_METRICS:  # telemetry sends a non-finite metric as -1.0
            want = float(rows[step][name]) if math.isfinite(float(rows[step][name])) else -1.0
            assert float(line[name]) == want, (step, name, line[name], rows[step][name])
        assert float(line["collisions"]) == collisions[step], (step, line)

    doc = (ROOT / "docs" / "outputs.md").read_text(encoding="utf-8")
    for name in ("summary.json", "run.json"):
        written = json.loads((out / name).read_text())
        section = doc_section(doc, "##", name)
        assert not [k for k in written if f"`{k}`" not in section], f"{name}: not all in docs/outputs.md"
        zenoh_only = re.findall(r"^\| `([^`]+)` \|", doc_section(section, "###", "Zenoh runs"), flags=re.M)
        assert zenoh_only and set(zenoh_only) <= set(written), f"{name}: {set(zenoh_only) - set(written)}"
