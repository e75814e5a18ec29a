"""``swarm reproduce`` end to end on a short paper48 (every method, one seed): valid PNGs, every claim row, and
the table's numbers and verdicts equal to those recomputed here from the run directories' summary.json files
(the graph=measured reading: S1, G1, G2 of central-lct and M1 of MCCST with certain safety; no dec-lct run and
no R1 for it, which the text says); a rerun reuses every run and regenerates the outputs whole."""

from __future__ import annotations

import dataclasses
import json
import re
import statistics
from pathlib import Path
from typing import Any

import pytest
from matplotlib import image as mpimg

from swarm_agents.cli import main as swarm_main
from swarm_agents.core.config import ControlConfig

STEPS = 3
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PAPER_KEYS = ["S1", "S2", "G1", "G2", "F1", "F2", "M1", "M2", "B1", "B2", "B1c", "B2c", "R1"]
BASELINES = ("fixed-lct", "fixed-graph", "mccst (certain safety)", "mccst (uncertain safety)")
CENTRAL_MEASURED, MCCST_MEASURED = "central-lct (graph=measured)", "mccst (certain safety, graph=measured)"
NUMBER = re.compile(r"(?<![\w.])[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def png_ok(path: Path) -> None:
    assert path.is_file() and path.read_bytes()[:8] == PNG_MAGIC, path
    assert 2000 < path.stat().st_size < 300_000, (path, path.stat().st_size)
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] >= 300 and img.shape[1] >= 400, img.shape
    assert img[..., :3].std() > 0.05  # not a blank page


def tables(md: str, scenario: str) -> tuple[dict[str, list[str]], dict[str, list[str]]]:
    """The claims table (key -> cells) and the per-label table (label -> cells) of one scenario's section."""
    section = md.split(f"## {scenario} (")[1].split("\n## ")[0]
    claims: dict[str, list[str]] = {}
    labels: dict[str, list[str]] = {}
    for line in section.splitlines():
        if not line.startswith("| ") or line.startswith(("| key ", "| run ")):
            continue
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
        if len(cells) == 6:
            claims[cells[0]] = cells
        else:
            labels[cells[0]] = cells
    return claims, labels


def numbers(cell: str) -> list[float]:
    return [float(x) for x in NUMBER.findall(cell)]


def stat(vals: list[float]) -> list[tuple[float, float]]:
    """A value as the table prints it, with its tolerance: the mean, and the sample sd for several seeds."""
    mean = (statistics.fmean(vals), 5e-4)
    return [mean, (statistics.stdev(vals), 5e-2)] if len(vals) > 1 else [mean]


def close(got: list[float], want: list[tuple[float, float]], what: str) -> None:
    assert len(got) == len(want), (what, got, want)
    for g, (w, rel) in zip(got, want, strict=True):
        assert g == pytest.approx(w, rel=rel, abs=1e-12), (what, got, want)


Want = dict[str, tuple[list[tuple[float, float]], bool]]


def expected(s: dict[str, list[dict[str, Any]]]) -> Want:
    """The numbers (in the order the cell prints them) and the verdict of every claim, from the summaries."""

    def v(label: str, key: str) -> list[float]:
        return [float(x[key]) for x in s[label]]

    def zero(label: str, key: str, also: str | None = None) -> tuple[list[tuple[float, float]], bool]:
        vals = v(label, key)
        bad = sum(1 for x in vals if x != 0)
        nums = stat(vals) + [(bad, 0.0), (len(vals), 0.0)] + (stat(v(label, also)) if also else [])
        return nums, bad == 0

    def disconnects(label: str) -> tuple[list[tuple[float, float]], bool]:
        hit = sum(1 for x in v(label, "disconnected_steps") if x > 0)
        return (stat(v(label, "disconnected_steps_global")) + stat(v(label, "disconnected_steps_subgroup"))
                + [(hit, 0.0), (len(s[label]), 0.0)], hit > len(s[label]) / 2)

    dec, central = "dec-lct", "central-lct"
    out = {"S1": zero(dec, "collisions"), "S2": zero(dec, "steps_negative_margin", "min_safety_margin"),
           "G1": zero(dec, "disconnected_steps_global", "min_lambda2"),
           "G2": zero(dec, "disconnected_steps_subgroup", "min_lambda2_subgroup")}
    ratios = [a / b for a, b in zip(v(dec, "mean_perturbation"), v(central, "mean_perturbation"), strict=True)]
    spread = [(min(ratios), 5e-4), (max(ratios), 5e-4)]
    out["R1"] = ([*stat(ratios), *spread, *stat(v(dec, "mean_perturbation")), *stat(v(central, "mean_perturbation"))],
                 all(abs(r - 1) <= 0.05 for r in ratios))
    task = {lab: statistics.fmean(v(lab, "final_task_distance")) for lab in s}
    for key, worse, factor in (("F1", "fixed-graph", 2.0), ("F2", "fixed-lct", 1.0)):
        ok = task[worse] >= factor * task[dec] if factor != 1.0 else task[worse] > task[dec]
        out[key] = (stat(v(worse, "final_task_distance")) + stat(v(dec, "final_task_distance"))
                    + [(task[worse] / task[dec], 5e-4)], ok)
    out["M1"], out["M2"] = disconnects("mccst (certain safety)"), disconnects("mccst (uncertain safety)")
    kept = [lab for lab in BASELINES if all(x == 0 for x in v(lab, "disconnected_steps"))]
    for key, metric, labels in (("B1", "final_task_distance", BASELINES), ("B2", "mean_perturbation", BASELINES),
                                ("B1c", "final_task_distance", kept), ("B2c", "mean_perturbation", kept)):
        means = {lab: statistics.fmean(v(lab, metric)) for lab in labels}
        best = [min(labels, key=lambda lab: means[lab])] if labels else []
        counts = [(len(labels), 0.0), (len(BASELINES), 0.0)] if key.endswith("c") and labels else []
        out[key] = (stat(v(dec, metric)) + counts + [x for b in best for x in stat(v(b, metric))],
                    all(statistics.fmean(v(dec, metric)) <= m for m in means.values()))
    if CENTRAL_MEASURED in s:
        out["S1/graph=measured"] = zero(CENTRAL_MEASURED, "collisions")
        out["G1/graph=measured"] = zero(CENTRAL_MEASURED, "disconnected_steps_global", "min_lambda2")
        out["G2/graph=measured"] = zero(CENTRAL_MEASURED, "disconnected_steps_subgroup", "min_lambda2_subgroup")
    if MCCST_MEASURED in s:
        out["M1/graph=measured"] = disconnects(MCCST_MEASURED)
    return out


def test_reproduce_short_paper48(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, runs = tmp_path / "results", tmp_path / "runs"
    argv = ["reproduce", "--scenarios", "paper48", "--seeds", "1", "--steps", str(STEPS), "--out", str(out),
            "--runs", str(runs), "--snapshot-steps", f"0,{STEPS - 1}", "--jobs", "2"]
    assert swarm_main(argv) == 0
    err = capsys.readouterr().err
    marks = {json.loads(p.read_text())["label"]: p.parent for p in (runs / "paper48").glob("*/reproduce.json")}
    graph = "graph" in {f.name for f in dataclasses.fields(ControlConfig)}
    assert (CENTRAL_MEASURED in marks) == (MCCST_MEASURED in marks) == graph and len(marks) == (9 if graph else 7)
    assert not [lab for lab in marks if lab.startswith("dec-lct (")]  # dec-lct refuses graph=measured
    if graph:
        control = json.loads((marks[MCCST_MEASURED] / "reproduce.json").read_text())["control"]
        assert control == [["mccst_uncertain_safety", False], ["graph", "measured"]]
    assert len(re.findall(r"^\[reproduce\] \d+/\d+ paper48 .* ETA ", err, re.M)) == len(marks)  # one per run
    summaries = {lab: [json.loads((d / "summary.json").read_text())] for lab, d in marks.items()}
    assert all(s[0]["steps_completed"] == STEPS and s[0]["seed"] == 0 for s in summaries.values())

    for name in ("fig3_paper48.png", "fig2_paper48_step0000.png", f"fig2_paper48_step{STEPS - 1:04d}.png"):
        png_ok(out / name)
    md = (out / "README.md").read_text()
    claims, labels = tables(md, "paper48")
    want = expected(summaries)
    section = md.split("## paper48 (")[1]
    if graph:
        assert [k for k in claims if "/" in k] == ["S1/graph=measured", "G1/graph=measured", "G2/graph=measured",
                                                   "M1/graph=measured"]
        assert "There is no R1/graph=measured" in section and "dec-lct refuses graph = \"measured\"" in section
    else:
        for lab in (CENTRAL_MEASURED, MCCST_MEASURED):
            assert f"{lab}: left out, this build's ControlConfig has no field graph" in md
        assert "graph=measured" not in section
    assert sorted(claims) == sorted(want) and [k for k in claims if "/" not in k] == PAPER_KEYS
    for key, (nums, ok) in want.items():
        close(numbers(claims[key][3]), nums, key)
        assert claims[key][5] == ("**holds**" if ok else "does not hold"), (key, claims[key])
    columns = ("collisions", "steps_negative_margin", "min_safety_margin", "disconnected_steps_global",
               "disconnected_steps_subgroup", "min_lambda2", "min_lambda2_subgroup", "final_task_distance",
               "mean_perturbation", "infeasible_steps", "wall_s")
    assert sorted(labels) == sorted(marks)
    for lab, cells in labels.items():
        assert cells[1] == "1"
        for key, cell in zip(columns, cells[2:], strict=True):
            close(numbers(cell), stat([float(summaries[lab][0][key])]), f"{lab} {key}")
    results = json.loads((out / "results.json").read_text())
    assert [r["key"] for r in results["scenarios"]["paper48"]["claims"]] == list(claims)
    assert all(n in section for n in results["scenarios"]["paper48"]["claims_notes"])
    assert len(results["scenarios"]["paper48"]["claims_notes"]) == (1 if graph else 0)

    # a rerun reuses every run and rewrites the outputs whole (a snapshot step left out is gone)
    assert swarm_main([*argv[:-4], "--snapshot-steps", str(STEPS - 1)]) == 0
    err = capsys.readouterr().err
    assert f"{len(marks)} runs: {len(marks)} reused, nothing to run" in err and "ETA" not in err
    assert not (out / "fig2_paper48_step0000.png").exists()
    png_ok(out / f"fig2_paper48_step{STEPS - 1:04d}.png")
    assert tables((out / "README.md").read_text(), "paper48") == (claims, labels)

    # the project README's block: one current version between the markers, the same claims and verdicts
    from swarm_agents.runtime import reproduce as rp

    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nabove\n\n{rp.BEGIN}\nstale\n{rp.END}\n\nbelow\n", encoding="utf-8")
    opts = rp.Options(scenarios=("paper48",), seeds=1, steps=STEPS, out=out, runs=runs,
                      snapshot_steps=(STEPS - 1,), progress=False, readme=readme)
    capsys.readouterr()
    for _ in range(2):  # regenerated, not appended (the CLI's --readme is this option)
        assert swarm_main([*argv[:-4], "--snapshot-steps", str(STEPS - 1), "--readme", str(readme), "--quiet"]) == 0
        doc = readme.read_text(encoding="utf-8")
        assert doc.startswith("# title\n\nabove\n\n") and doc.endswith(f"{rp.END}\n\nbelow\n")
        assert doc.count(rp.BEGIN) == doc.count(rp.END) == 1 and "stale" not in doc
        inner = doc.split(rp.BEGIN)[1].split(rp.END)[0]
        rows = {c[0]: c for c in ([x.strip() for x in re.split(r"(?<!\\)\|", ln.strip())[1:-1]]
                                  for ln in inner.splitlines() if ln.startswith("| ") and not ln.startswith("| |"))}
        assert list(rows) == list(claims)
        for key, cells in rows.items():
            assert cells[1] == claims[key][1] and cells[2] == claims[key][3] and cells[3] == claims[key][5]
    readme.write_text("no markers\n", encoding="utf-8")
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    with pytest.raises(rp.ReproduceError, match="needs the lines"):
        rp.reproduce(opts)
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before  # refused before anything ran
