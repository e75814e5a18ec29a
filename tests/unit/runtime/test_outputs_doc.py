"""docs/outputs.md lists exactly what a run writes: every key of run.json and summary.json, every column of
metrics.csv, every channel of recording.mcap.

Reference: two tiny in-memory runs through ``swarm run`` (small8, 3 steps; the second with message faults, a
partition and a kill) and the files they wrote. A key the run writes that the page does not list fails the
test, and so does a key the page lists under "Every run" or "In-memory runs" that the run does not write. Keys
only some runs write (Zenoh runs, process faults) are the page's own subsections; the Zenoh ones are checked
against a live run by tests/system/test_example_subscriber.py. This test fails when someone adds an output
without documenting it: that is the point.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest
from mcap.reader import make_reader

from swarm_agents.cli import main

DOC = Path(__file__).resolve().parents[3] / "docs" / "outputs.md"
ALWAYS = {"run.json": ("Every run",), "summary.json": ("Every run", "In-memory runs")}
"""The subsections of keys every in-memory run writes; the other subsections are keys of other kinds of run."""
NESTED = ("fallback_steps", "answers", "rounds_per_step", "channel", "faults")
"""summary.json maps with fixed keys: each of those keys must be named in the summary.json section too."""


def sections(level: str, text: str) -> dict[str, str]:
    """Heading title -> the text under it, for the headings of one level (``##`` or ``###``)."""
    parts = re.split(rf"^{level} (.+)$", text, flags=re.M)
    return {title.strip(): body for title, body in zip(parts[1::2], parts[2::2], strict=True)}


def table_keys(text: str) -> list[str]:
    """The first cells of the table rows of ``text`` that start with a backticked name, in order."""
    return re.findall(r"^\| `([^`]+)` \|", text, flags=re.M)


def documented(section: str) -> dict[str, list[str]]:
    """The keys of one ``##`` section of the page, per ``###`` subsection ("" for a section without any)."""
    body = sections("##", DOC.read_text(encoding="utf-8"))[section]
    subs = sections("###", body)
    return {title: table_keys(text) for title, text in subs.items()} if subs else {"": table_keys(body)}


def check_keys(section: str, produced: set[str]) -> None:
    per_sub = documented(section)
    listed = [k for keys in per_sub.values() for k in keys]
    assert len(listed) == len(set(listed)), f"{section}: a key is listed twice"
    always = {k for sub in ALWAYS[section] for k in per_sub[sub]}
    assert not produced - set(listed), f"docs/outputs.md, {section!r}, does not list {sorted(produced - set(listed))}"
    assert not always - produced, f"docs/outputs.md, {section!r}, lists {sorted(always - produced)}, not written"
    sometimes = set(listed) - always
    assert not produced & sometimes, f"{section}: {sorted(produced & sometimes)} are written by every run"


def tiny_run(out: Path, *extra: str) -> Path:
    assert main(["run", "--transport", "memory", "--scenario", "small8", "--steps", "3", "--out", str(out),
                 "--quiet", *extra]) == 0
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    base = tmp_path_factory.mktemp("outputs")
    return [tiny_run(base / "plain"),
            tiny_run(base / "faults", "--drop", "0.05", "--duplicate", "0.1", "--partition", "0,1|2,3@1-2",
                     "--kill", "7@2")]


def test_every_summary_key_is_documented_and_every_documented_one_written(runs: list[Path]) -> None:
    summary_doc = sections("##", DOC.read_text(encoding="utf-8"))["summary.json"]
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        check_keys("summary.json", set(summary))
        for name in NESTED:
            if isinstance(summary[name], dict):
                missing = [k for k in summary[name] if f"`{k}`" not in summary_doc]
                assert not missing, f"summary.json {name}: {missing} not in docs/outputs.md"
    faults = json.loads((runs[1] / "summary.json").read_text())
    assert isinstance(faults["faults"], dict) and faults["kills"] == [[7, 2]]  # the options took


def test_every_run_json_key_is_documented(runs: list[Path]) -> None:
    for run in runs:
        check_keys("run.json", set(json.loads((run / "run.json").read_text())))


def test_metrics_csv_columns_are_the_documented_ones_in_order(runs: list[Path]) -> None:
    with open(runs[0] / "metrics.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert header == documented("metrics.csv")[""]


def test_recording_channels_and_metrics_fields_are_documented(runs: list[Path]) -> None:
    with open(runs[0] / "recording.mcap", "rb") as fh:
        messages = [(c.topic, m.data) for _, c, m in make_reader(fh).iter_messages()]
    topics = {topic for topic, _ in messages}
    fields = set(json.loads(next(data for topic, data in messages if topic == "/sim/metrics")))
    assert topics == set(documented("recording.mcap")[""])
    text = sections("##", DOC.read_text(encoding="utf-8"))
    named = text["recording.mcap"] + text["metrics.csv"]
    assert not [f for f in fields if f"`{f}`" not in named], "a /sim/metrics field is not in docs/outputs.md"
