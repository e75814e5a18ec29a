"""``swarm dashboard`` and ``swarm replay`` refuse bad input with one line and exit code 2, before opening any
session or socket."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from swarm_agents.cli import main


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    (tmp_path / "run.json").write_text(json.dumps({"namespace": "swarm/run-cli00001", "endpoints": []}))
    (tmp_path / "recording.mcap").write_bytes(b"")
    return tmp_path


@pytest.mark.parametrize(("argv", "message"), [
    (["dashboard"], "pass a run directory"),
    (["dashboard", "{missing}"], "not a directory"),
    (["dashboard", "{empty}"], "run.json: missing"),
    (["dashboard", "--namespace", "a//b", "--connect", "tcp/127.0.0.1:7447"], "--namespace"),
    (["dashboard", "--namespace", "swarm/x"], "needs --connect"),
    (["dashboard", "{run}", "--connect", "localhost:7447"], "--connect 'localhost:7447'"),
    (["dashboard", "{run}", "--port", "70000"], "--port"),
    (["dashboard", "{run}", "--idle-s", "0"], "--idle-s"),
    (["dashboard", "{empty}", "--wait-run-s", "0"], "--wait-run-s"),
    (["dashboard", "--namespace", "swarm/x", "--connect", "tcp/127.0.0.1:7447", "--wait-run-s", "5"], "needs RUN_DIR"),
    (["dashboard", "{empty}", "--wait-run-s", "0.3"], "not written within --wait-run-s 0.3"),
    (["replay", "{missing}"], "no recording"),
    (["replay", "{run}", "--rate", "-1"], "--rate"),
    (["replay", "{run}", "--rate", "nan"], "--rate"),
    (["replay", "{run}", "--wait-s", "0"], "--wait-s"),
    (["replay", "{run}", "--namespace", "bad ns"], "--namespace"),
    (["replay", "{run}", "--listen", "nowhere"], "--listen 'nowhere'"),
])
def test_bad_input_is_one_line_and_exit_2(argv: list[str], message: str, run_dir: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    paths = {"{run}": str(run_dir), "{missing}": str(tmp_path / "missing"), "{empty}": str(empty)}
    assert main([paths.get(a, a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"swarm {argv[0]}: error: ") and message in err, err


def test_replay_without_run_json_asks_for_a_namespace(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "recording.mcap").write_bytes(b"")
    assert main(["replay", str(tmp_path)]) == 2
    assert "--namespace NS" in capsys.readouterr().err
