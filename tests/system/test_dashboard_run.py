"""``swarm run --dashboard``: a real run over Zenoh on loopback serves the live page while it runs (the page,
the JSON state and the event stream, fetched with urllib, show the steps advancing), and nothing of it is left
running afterwards. ``--transport memory`` with ``--dashboard`` is a one-line error, exit 2."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from swarm_agents.runtime.launcher import free_port

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]



def get(url: str, timeout: float = 5.0) -> bytes | None:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            body: bytes = resp.read()
            return body
    except (urllib.error.URLError, ConnectionError, TimeoutError):
        return None


def first_events(url: str, count: int) -> list[tuple[str, dict[str, Any]]]:
    """The first ``count`` Server-Sent Events of ``url`` (event name, JSON data)."""
    out: list[tuple[str, dict[str, Any]]] = []
    with urllib.request.urlopen(url, timeout=10) as resp:
        assert resp.headers["Content-Type"].startswith("text/event-stream")
        name = ""
        for raw in resp:
            line = raw.decode().rstrip("\n")
            if line.startswith("event: "):
                name = line[len("event: "):]
            elif line.startswith("data: "):
                out.append((name, json.loads(line[len("data: "):])))
                if len(out) == count:
                    break
    return out


def processes_mentioning(*needles: str) -> list[str]:
    """Command lines of live processes (not this one) that contain any of ``needles``."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if any(n in cmd for n in needles):
            found.append(f"{pid}: {cmd}")
    return found


def test_run_with_dashboard_serves_the_live_run_and_leaves_nothing_behind(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "run"
    url = f"http://127.0.0.1:{port}/"
    t0 = time.monotonic()
    with open(tmp_path / "run.log", "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "swarm_agents.cli", "run", "--robots", "8", "--steps", "15",
                                 "--dashboard", "--dashboard-port", str(port), "--out", str(out)],
                                stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    steps_seen: list[int] = []
    page = b""
    events: list[tuple[str, dict[str, Any]]] = []
    try:
        while proc.poll() is None and time.monotonic() - t0 < 240:
            body = get(url + "api/state", timeout=2)
            if body is None:
                time.sleep(0.05)
                continue
            doc = json.loads(body)
            if doc["frame"] is not None:
                assert doc["frame"]["n"] == 8 and doc["info"]["status"] in ("running", "finished")
                if not steps_seen or doc["frame"]["step"] != steps_seen[-1]:
                    steps_seen.append(doc["frame"]["step"])
                if not page:
                    page = get(url) or b""
                if not events:
                    events = first_events(url + "api/events", 2)
            time.sleep(0.05)
        code = proc.wait(240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    text = (tmp_path / "run.log").read_text()
    print(text)
    assert code == 0, text
    assert f"dashboard serving {url}" in text
    # the page was served, and the state showed the steps advancing while the run went on
    assert b"Dec-LCT swarm" in page and b"/static/app.js" in page
    assert len(steps_seen) >= 3 and steps_seen == sorted(steps_seen), steps_seen
    assert steps_seen[-1] > steps_seen[0]
    # the event stream: a snapshot of the run so far at once, then an update (or heartbeat) of the same epoch
    assert events[0][0] == "snapshot" and events[0][1]["frame"]["n"] == 8
    assert events[0][1]["scene"]["namespace"] == json.loads((out / "run.json").read_text())["namespace"]
    assert events[1][0] in ("update", "snapshot") and events[1][1]["seq"] >= events[0][1]["seq"]
    # the run finished; the dashboard stopped with it; nothing of the run is left running
    assert json.loads((out / "summary.json").read_text())["steps_completed"] == 15
    assert "dashboard: serving" in (out / "logs" / "dashboard.log").read_text()
    assert get(url + "healthz", timeout=2) is None
    ns = json.loads((out / "run.json").read_text())["namespace"]
    deadline = time.monotonic() + 10
    while (left := processes_mentioning(str(out), ns)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left, left


def test_dashboard_with_the_memory_transport_is_one_line_and_exit_2(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "swarm_agents.cli", "run", "--transport", "memory", "--dashboard",
                          "--steps", "2", "--out", str(tmp_path / "r")], capture_output=True, text=True, timeout=120,
                         cwd=ROOT)
    assert res.returncode == 2, res
    assert res.stderr.count("\n") == 1 and "--transport zenoh" in res.stderr, res.stderr
    assert not (tmp_path / "r").exists()


def test_a_taken_dashboard_port_fails_before_the_run_starts(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        res = subprocess.run([sys.executable, "-m", "swarm_agents.cli", "run", "--robots", "8", "--steps", "2",
                              "--dashboard", "--dashboard-port", str(port), "--out", str(tmp_path / "r")],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 2, res
    assert res.stderr.count("\n") == 1 and "--dashboard-port" in res.stderr, res.stderr
    assert not (tmp_path / "r").exists()
