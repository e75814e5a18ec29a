"""Every pointer into docs/ from the code, tests, scenarios and docs (``docs/<file>.md, "<Section title>"``) names a
file that exists and a heading it has, and nothing points at the design documents outside the repository.
Reference: the headings read from the markdown files themselves."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_REF = re.compile(r'docs/([a-z_-]+\.md)(?:[,;:]?\s*(?:section\s+)?)"([^"\n]+)"')
_FILE = re.compile(r"docs/([a-z_-]+\.md)")
_OUTSIDE = re.compile(r"\b(ARCHITECTURE|ALGORITHMS|STYLE|ZENOH_NOTES)\.md|\.\./shared\b")
_SUFFIXES = (".py", ".toml", ".md", ".js", ".html", ".json5", ".service", "Makefile")


def _files() -> list[Path]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [ROOT / f for f in out.split() if f.endswith(_SUFFIXES) and not f.startswith("docs/results/")]


def _headings(doc: Path) -> set[str]:
    return {ln.lstrip("#").strip() for ln in doc.read_text(encoding="utf-8").splitlines() if ln.startswith("#")}


def test_every_docs_reference_resolves() -> None:
    heads = {p.name: _headings(p) for p in (ROOT / "docs").glob("*.md")}
    refs, bad = 0, []
    for path in _files():
        text = path.read_text(encoding="utf-8")
        for m in _FILE.finditer(text):
            if m.group(1) not in heads:
                bad.append(f"{path.relative_to(ROOT)}: docs/{m.group(1)} does not exist")
        for m in _REF.finditer(text):
            refs += 1
            if m.group(2) not in heads.get(m.group(1), set()):
                bad.append(f'{path.relative_to(ROOT)}: docs/{m.group(1)} has no section "{m.group(2)}"')
    assert not bad, "\n".join(bad)
    assert refs > 100  # the pattern still finds the references (a format change would make this test vacuous)


def test_nothing_points_outside_the_repository() -> None:
    bad = [f"{p.relative_to(ROOT)}:{i}" for p in _files() if p.name != Path(__file__).name
           for i, ln in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if _OUTSIDE.search(ln)]
    assert not bad, bad
