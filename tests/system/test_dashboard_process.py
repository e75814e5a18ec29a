"""``swarm dashboard`` as a process: a taken web port is one line and exit 2; SIGINT ends it cleanly (130);
``swarm replay`` that nobody listens to gives up after ``--wait-s`` with one line."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from swarm_agents.runtime.launcher import free_port

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]



@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    (tmp_path / "run.json").write_text(json.dumps({"namespace": "swarm/run-cli00002", "endpoints": [],
                                                   "scenario": "small8"}))
    return tmp_path


def swarm(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm_agents.cli", *args]


def test_a_taken_web_port_is_one_line_and_exit_2(run_dir: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        out = subprocess.run(swarm("dashboard", str(run_dir), "--port", str(port), "--connect",
                                   f"tcp/127.0.0.1:{free_port()}"), capture_output=True, text=True, timeout=60,
                             cwd=ROOT)
    assert out.returncode == 2, out
    assert out.stderr.count("\n") == 1 and "--port P" in out.stderr, out.stderr


def test_sigint_ends_the_dashboard_cleanly(run_dir: Path, tmp_path: Path) -> None:
    port = free_port()
    with open(tmp_path / "dash.log", "wb") as log:
        proc = subprocess.Popen(swarm("dashboard", str(run_dir), "--port", str(port), "--connect",
                                      f"tcp/127.0.0.1:{free_port()}"), stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state", timeout=2) as resp:
                    state = json.loads(resp.read())
                break
            except OSError:
                assert time.monotonic() < deadline and proc.poll() is None, (tmp_path / "dash.log").read_text()
                time.sleep(0.1)
        assert state["info"]["status"] == "disconnected"  # nothing listens where it connects
        assert state["scene"]["group_names"] == ["magenta", "blue"]  # from the scenario named in run.json
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert "Traceback" not in (tmp_path / "dash.log").read_text()


def test_replay_with_nobody_listening_gives_up_after_wait_s(tmp_path: Path) -> None:
    from swarm_agents.runtime.run import RunOptions, run_memory

    run_memory(RunOptions(scenario="small8", method="central-lct", steps=3, out=tmp_path, progress=False))
    out = subprocess.run(swarm("replay", str(tmp_path), "--connect", f"tcp/127.0.0.1:{free_port()}", "--wait-s", "1",
                               "--quiet"), capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2, out
    assert out.stderr.count("\n") == 1 and "within 1" in out.stderr, out.stderr


def test_swarm_replay_over_zenoh_reproduces_the_recorded_stream(tmp_path: Path) -> None:
    import asyncio

    from sim_server.recording import read_telemetry
    from swarm_agents.runtime.run import RunOptions, run_memory
    from transport import keyexpr
    from transport.zenoh_transport import ZenohSettings, ZenohTransport, open_router

    run_memory(RunOptions(scenario="small8", method="central-lct", steps=25, out=tmp_path, progress=False))
    recorded = read_telemetry(tmp_path)
    ns = json.loads((tmp_path / "run.json").read_text())["namespace"]
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    async def listen() -> list[bytes]:
        sub_t = await ZenohTransport.open(ZenohSettings(mode="client", connect=(endpoint,), lease_ms=1000))
        try:
            sub = await sub_t.subscribe(keyexpr.telemetry_step(ns))
            proc = await asyncio.create_subprocess_exec(
                *swarm("replay", str(tmp_path), "--connect", endpoint, "--rate", "4", "--quiet"), cwd=ROOT)
            got: list[bytes] = []
            try:
                while len(got) < len(recorded):
                    got.append((await asyncio.wait_for(sub.get(), 30)).payload)
                assert await asyncio.wait_for(proc.wait(), 30) == 0
            finally:
                if proc.returncode is None:
                    proc.kill()
                    await proc.wait()
            return got
        finally:
            await sub_t.close()

    with open_router(ZenohSettings(listen=(endpoint,), lease_ms=1000)):
        got = asyncio.run(listen())
    assert len(recorded) == 25 and got == recorded
