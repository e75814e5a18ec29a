"""The dashboard in real headless Chromium, against real processes on loopback: a Python Zenoh router, the
``swarm dashboard`` process and ``swarm replay`` of a recorded small8 run.

Chromium is driven through Debian's chromedriver with the W3C WebDriver protocol (JSON over HTTP, spoken here
with ``urllib``: no Python dependency). The page exposes ``window.__dashboard`` (step, status, robots drawn,
epoch, counters); the tests also count robot-coloured pixels on the arena canvas, so "drew the robots" is
checked on the picture itself. Screenshots go to the test's tmp dir and to ``runs/``.

Skipped, with the reason, only if ``chromium`` or ``chromedriver`` is not installed
(``apt-get install -y chromium chromium-driver``).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from swarm_agents.runtime.launcher import free_port
from swarm_agents.runtime.run import RunOptions, run_memory
from transport import keyexpr
from transport.base import QoS
from transport.zenoh_transport import ZenohRouter, ZenohSettings, ZenohTransport, open_router

pytestmark = pytest.mark.system

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
STEPS = 40
SMALL8_COLORS = {"magenta": (214, 42, 208), "blue": (47, 111, 237)}  # colors.js, by group name

needs_chromium = pytest.mark.skipif(
    CHROMIUM is None or CHROMEDRIVER is None,
    reason="needs Debian's chromium and chromium-driver (apt-get install -y chromium chromium-driver)")



def wait_for(what: str, check: Callable[[], Any], timeout_s: float = 30.0, every_s: float = 0.1) -> Any:
    """Poll ``check`` until it returns something truthy (bounded); AssertionError naming ``what`` otherwise."""
    deadline = time.monotonic() + timeout_s
    last: Any = None
    while time.monotonic() < deadline:
        last = check()
        if last:
            return last
        time.sleep(every_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what} (last: {last!r})")


# ---------------------------------------------------------------------------------------------- WebDriver


class Browser:
    """Headless Chromium through chromedriver (W3C WebDriver over HTTP)."""

    def __init__(self, tmp: Path) -> None:
        assert CHROMIUM is not None and CHROMEDRIVER is not None
        self.port = free_port()
        self._log = open(tmp / "chromedriver.log", "wb")  # noqa: SIM115 (closed in close())
        self._driver = subprocess.Popen([CHROMEDRIVER, f"--port={self.port}"], stdout=self._log,
                                        stderr=subprocess.STDOUT)
        self.base = f"http://127.0.0.1:{self.port}"
        self._profile = tempfile.mkdtemp(prefix="chromium-", dir=tmp)
        self.session = ""
        try:
            wait_for("chromedriver", self._ready, timeout_s=20)
            args = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    "--disable-dev-shm-usage", f"--user-data-dir={self._profile}", "--window-size=1600,1000",
                    "--hide-scrollbars"]
            caps = {"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
                "binary": CHROMIUM, "args": args}}}}
            self.session = self._call("POST", "/session", caps)["sessionId"]
        except BaseException:
            self.close()
            raise

    def _ready(self) -> bool:
        try:
            return bool(self._call("GET", "/status").get("ready"))
        except (urllib.error.URLError, ConnectionError):
            return False

    def _call(self, method: str, path: str, body: object = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=60) as resp:
            return json.loads(resp.read())["value"]

    def open(self, url: str) -> None:
        self._call("POST", f"/session/{self.session}/url", {"url": url})

    def js(self, script: str) -> Any:
        return self._call("POST", f"/session/{self.session}/execute/sync", {"script": script, "args": []})

    def debug(self) -> dict[str, Any]:
        return self.js("return window.__dashboard || {}") or {}

    def screenshot(self, *paths: Path) -> bytes:
        png = base64.b64decode(self._call("GET", f"/session/{self.session}/screenshot"))
        for path in paths:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(png)
        return png

    def close(self) -> None:
        if self.session:
            with contextlib.suppress(urllib.error.URLError, ConnectionError):
                self._call("DELETE", f"/session/{self.session}")
            self.session = ""
        self._driver.terminate()
        try:
            self._driver.wait(10)
        except subprocess.TimeoutExpired:
            self._driver.kill()
            self._driver.wait(10)
        self._log.close()


COUNT_COLORS = """
const c = document.getElementById('arena'), g = c.getContext('2d');
const d = g.getImageData(0, 0, c.width, c.height).data, want = %s, out = {};
for (const k in want) out[k] = 0;
for (let i = 0; i < d.length; i += 4) for (const k in want) {
  const [r, gg, b] = want[k];
  if (Math.abs(d[i] - r) < 12 && Math.abs(d[i + 1] - gg) < 12 && Math.abs(d[i + 2] - b) < 12) out[k]++;
}
return out;
"""


# ---------------------------------------------------------------------------------------------- processes


@dataclass
class Stack:
    run_dir: Path
    router: ZenohRouter
    endpoint: str
    dashboard: subprocess.Popen[bytes]
    url: str
    tmp: Path

    def replay(self, rate: float) -> subprocess.Popen[bytes]:
        log = open(self.tmp / f"replay-{time.monotonic_ns()}.log", "wb")  # noqa: SIM115 (the child owns a dup)
        try:
            return subprocess.Popen([sys.executable, "-m", "swarm_agents.cli", "replay", str(self.run_dir),
                                     "--connect", self.endpoint, "--rate", str(rate), "--wait-s", "30"],
                                    stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        finally:
            log.close()

    def state(self) -> dict[str, Any]:
        with urllib.request.urlopen(self.url + "api/state", timeout=10) as resp:
            doc: dict[str, Any] = json.loads(resp.read())
            return doc

    def alive(self) -> bool:
        try:
            with urllib.request.urlopen(self.url + "healthz", timeout=5) as resp:
                return resp.read() == b"ok\n"
        except (urllib.error.URLError, ConnectionError):
            return False


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("small8-run")
    summary = run_memory(RunOptions(scenario="small8", method="central-lct", steps=STEPS, out=out, progress=False))
    assert summary["steps_completed"] == STEPS
    return out


@pytest.fixture
def stack(recorded_run: Path, tmp_path: Path) -> Iterator[Stack]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(ZenohSettings(listen=(endpoint,), lease_ms=1000))
    port = free_port()
    log = open(tmp_path / "dashboard.log", "wb")  # noqa: SIM115 (closed below)
    dashboard = subprocess.Popen(
        [sys.executable, "-m", "swarm_agents.cli", "dashboard", str(recorded_run), "--connect", endpoint,
         "--port", str(port), "--idle-s", "1.5"], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    s = Stack(recorded_run, router, endpoint, dashboard, f"http://127.0.0.1:{port}/", tmp_path)
    try:
        wait_for("the dashboard to serve", lambda: s.alive() or dashboard.poll() is not None, timeout_s=30)
        assert dashboard.poll() is None, (tmp_path / "dashboard.log").read_text()
        wait_for("the dashboard to link to the router", lambda: s.state()["info"]["links"] == 1, timeout_s=30)
        yield s
    finally:
        dashboard.terminate()
        try:
            code = dashboard.wait(15)
        except subprocess.TimeoutExpired:
            dashboard.kill()
            code = dashboard.wait(10)
        log.close()
        router.close()
        print((tmp_path / "dashboard.log").read_text())
    assert code in (0, 143), f"the dashboard exited with {code}"


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Browser]:
    b = Browser(tmp_path)
    try:
        yield b
    finally:
        b.close()


async def _publish(endpoint: str, ns: str, payloads: list[bytes]) -> None:
    t = await ZenohTransport.open(ZenohSettings(mode="client", connect=(endpoint,), lease_ms=1000))
    try:
        assert await t.wait_for_peers(1, 10.0)
        await asyncio.sleep(0.3)  # subscriptions reach a new client shortly after its link
        for payload in payloads:
            await t.publish(keyexpr.telemetry_step(ns), payload, QoS.TELEMETRY)
        await asyncio.sleep(0.3)
    finally:
        await t.close()


# ---------------------------------------------------------------------------------------------- tests


@needs_chromium
def test_page_draws_a_replayed_run_and_its_step_counter_advances(stack: Stack, browser: Browser,
                                                                 tmp_path: Path) -> None:
    browser.open(stack.url)
    first = wait_for("the page to load", lambda: browser.debug().get("renders"), timeout_s=20)
    assert first >= 1
    assert browser.debug()["status"] in ("no data", "disconnected")
    replay = stack.replay(rate=0.25)  # 40 steps of 33 ms at a quarter speed: about 5 s
    try:
        d1 = wait_for("robots on the page", lambda: (d := browser.debug()).get("robotsDrawn") == 8 and d)
        s1 = d1["step"]
        d2 = wait_for("the step counter to advance", lambda: (d := browser.debug())["step"] > s1 + 2 and d)
        assert d2["status"] == "running"
        assert int(browser.js("return document.getElementById('step').textContent")) > s1 + 2
        d2 = wait_for("the run to be half way", lambda: (d := browser.debug())["step"] >= STEPS // 2 and d)
        assert d2["status"] == "running" and d2["rows"] == d2["step"] + 1
        pixels = browser.js(COUNT_COLORS % json.dumps(SMALL8_COLORS))
        assert pixels["magenta"] > 50 and pixels["blue"] > 50, pixels
        assert d2["edges"] >= 1 and d2["ellipses"] and d2["obstacles"] == 1
        # the robots' own estimates (raw estimator: the measurement) with one ellipse each, and a legend saying so
        assert d2["estimates"] and d2["ellipsesDrawn"] == 8
        assert "estimate = measurement, 90% (σ_s) ellipse" in browser.js(
            "return document.getElementById('legend').textContent")
        png = browser.screenshot(tmp_path / "dashboard-running.png", ROOT / "runs" / "dashboard-screenshot.png")
        assert png.startswith(b"\x89PNG") and len(png) > 20_000
        assert replay.wait(60) == 0
        done = wait_for("the status to say finished", lambda: (d := browser.debug())["status"] == "finished" and d)
        assert done["step"] == STEPS - 1 and done["rows"] == STEPS
        assert browser.js("return document.getElementById('step').textContent") == str(STEPS - 1)
        browser.screenshot(tmp_path / "dashboard-finished.png")
    finally:
        if replay.poll() is None:
            replay.kill()
            replay.wait(10)


@needs_chromium
def test_dashboard_survives_run_end_malformed_telemetry_and_restart(stack: Stack, browser: Browser,
                                                                    tmp_path: Path) -> None:
    ns = stack.state()["scene"]["namespace"]
    replay = stack.replay(rate=2.0)
    assert replay.wait(60) == 0
    wait_for("the first run to be seen finished", lambda: stack.state()["info"]["status"] == "finished")
    # a page opened after the run ended is caught up at once from the snapshot (no new telemetry comes)
    t0 = time.monotonic()
    browser.open(stack.url)
    late = wait_for("the late page to show the last step", lambda: (d := browser.debug()).get("step") == STEPS - 1
                    and d.get("robotsDrawn") == 8 and d, timeout_s=10, every_s=0.02)
    print(f"late join: the latest state was on the page {time.monotonic() - t0:.2f} s after opening it")
    assert late["status"] == "finished" and late["rows"] == STEPS
    # malformed telemetry on the telemetry key: counted, shown, survived
    asyncio.run(_publish(stack.endpoint, ns, [b"\xc1garbage", b"\x93\x01\x02\x03", b"{}", b""]))
    bad = wait_for("the malformed telemetry to be counted", lambda: (d := browser.debug())["dropped"] >= 4 and d)
    assert bad["step"] == STEPS - 1 and stack.alive()
    assert browser.js("return document.querySelector('#kpi-bad .v').textContent") == str(bad["dropped"])
    # the run restarts: replay again from step 0
    epoch = bad["epoch"]
    replay = stack.replay(rate=0.5)
    try:
        again = wait_for("the restart to reach the page", lambda: (d := browser.debug())["epoch"] > epoch and d)
        assert again["restarts"] == 1 and again["step"] < STEPS - 1 and again["rows"] <= again["step"] + 1
        assert replay.wait(60) == 0
    finally:
        if replay.poll() is None:
            replay.kill()
            replay.wait(10)
    end = wait_for("the second run to finish", lambda: (d := browser.debug())["status"] == "finished" and d)
    assert end["step"] == STEPS - 1 and end["rows"] == STEPS and end["dropped"] == bad["dropped"]
    browser.screenshot(tmp_path / "dashboard-after-restart.png")
    assert stack.dashboard.poll() is None and stack.alive()
