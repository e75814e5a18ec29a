"""The dashboard's web side over the in-memory bus: the page and its assets are served from the package and
reference nothing outside it, the event stream opens with a snapshot of everything so far (late join), then
streams updates, counts malformed telemetry, and starts a new epoch when the run restarts."""

from __future__ import annotations

import asyncio
import json
import re
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest
import pytest_asyncio

from swarm_agents.dashboard.service import Dashboard
from swarm_agents.dashboard.state import StateLimits
from swarm_agents.dashboard.web import STATIC_DIR, WebSettings
from transport import codec, keyexpr
from transport.base import QoS
from transport.memory import MemoryBus, MemoryTransport
from transport.messages import StepTelemetry

NS = "swarm/run-dashweb1"
TIMEOUT_S = 5.0


def telemetry(step: int, n: int = 5) -> bytes:
    rng = np.random.default_rng(step)
    truth = rng.uniform(-1, 1, (n, 2))
    return codec.encode(StepTelemetry(step=step, truth=truth, measured=truth, groups=[0] * n,
                                      edges=[(0, 1)], targets=truth, metrics={"lambda2": 0.5}))


async def http(port: int, request: str) -> tuple[int, dict[str, str], bytes]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(request.encode())
    await writer.drain()
    raw = await asyncio.wait_for(reader.read(), TIMEOUT_S)
    writer.close()
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    headers = {k.lower(): v.strip() for k, _, v in (line.partition(":") for line in lines[1:])}
    return int(lines[0].split()[1]), headers, body


async def get(port: int, path: str) -> tuple[int, dict[str, str], bytes]:
    return await http(port, f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")


class Events:
    """A Server-Sent Events reader on a raw socket."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    @classmethod
    async def open(cls, port: int) -> Events:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.write(b"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: text/event-stream\r\n\r\n")
        await writer.drain()
        head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), TIMEOUT_S)
        assert b"200 OK" in head and b"text/event-stream" in head
        return cls(reader, writer)

    async def next(self) -> tuple[str, dict[str, Any]]:
        block = (await asyncio.wait_for(self.reader.readuntil(b"\n\n"), TIMEOUT_S)).decode()
        fields = dict(line.split(": ", 1) for line in block.strip().split("\n") if ": " in line)
        if "event" not in fields:
            return await self.next()  # the retry hint
        return fields["event"], json.loads(fields["data"])

    async def until(self, ok: Any) -> dict[str, Any]:
        """The next event document for which ``ok(kind, doc)`` holds (bounded by TIMEOUT_S per event)."""
        for _ in range(200):
            kind, doc = await self.next()
            if ok(kind, doc):
                return doc
        raise AssertionError("the expected event never came")

    def close(self) -> None:
        self.writer.close()


@pytest_asyncio.fixture
async def dashboard() -> AsyncIterator[tuple[Dashboard, MemoryTransport]]:
    bus = MemoryBus()
    dash = Dashboard(MemoryTransport(bus, "dashboard"), NS, limits=StateLimits(idle_s=30.0),
                     web=WebSettings(port=0, heartbeat_s=0.2))
    await dash.start()
    sim = MemoryTransport(bus, "sim")
    try:
        yield dash, sim
    finally:
        await dash.close()
        await sim.close()
        await dash.transport.close()


async def received(dash: Dashboard, count: int) -> None:
    for _ in range(500):
        if dash.state.received + dash.state.drops.total >= count:
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"the dashboard took only {dash.state.received} samples")


@pytest.mark.asyncio
async def test_page_and_assets_are_served_and_reference_nothing_outside(
        dashboard: tuple[Dashboard, MemoryTransport]) -> None:
    dash, _ = dashboard
    port = dash.web.port
    status, headers, page = await get(port, "/")
    assert status == 200 and headers["content-type"].startswith("text/html")
    assert "default-src 'self'" in headers["content-security-policy"]
    refs = re.findall(rb'(?:src|href)="([^"]+)"', page)
    assert refs and all(r.startswith(b"/static/") or r.startswith(b"data:") for r in refs)
    for ref in refs:
        if ref.startswith(b"/static/"):
            assert (await get(port, ref.decode()))[0] == 200, ref
    for js in STATIC_DIR.glob("*.js"):
        text = js.read_text()
        for module in re.findall(r'from "\./([^"]+)"', text):
            assert (await get(port, f"/static/{module}"))[0] == 200, module
    for asset in STATIC_DIR.iterdir():
        assert not re.search(r"https?://", asset.read_text()), f"{asset.name} refers to the internet"


@pytest.mark.asyncio
@pytest.mark.parametrize(("request_text", "status"), [
    ("GET /static/../state.py HTTP/1.1\r\n\r\n", 404),
    ("GET /static/%2e%2e/state.py HTTP/1.1\r\n\r\n", 404),
    ("GET /nothing HTTP/1.1\r\n\r\n", 404),
    ("POST /api/state HTTP/1.1\r\nContent-Length: 0\r\n\r\n", 405),
    ("garbage\r\n\r\n", 400),
])
async def test_bad_requests_get_an_error_status(dashboard: tuple[Dashboard, MemoryTransport], request_text: str,
                                                status: int) -> None:
    dash, _ = dashboard
    assert (await http(dash.web.port, request_text))[0] == status


@pytest.mark.asyncio
async def test_a_late_page_is_caught_up_then_streams_updates(dashboard: tuple[Dashboard, MemoryTransport]) -> None:
    dash, sim = dashboard
    key = keyexpr.telemetry_step(NS)
    for k in range(12):
        await sim.publish(key, telemetry(k), QoS.TELEMETRY)
    await received(dash, 12)
    events = await Events.open(dash.web.port)
    try:
        kind, snap = await events.next()
        assert kind == "snapshot"
        assert snap["frame"]["step"] == 11 and [r["step"] for r in snap["rows"]] == list(range(12))
        await sim.publish(key, telemetry(12), QoS.TELEMETRY)
        doc = await events.until(lambda kind, d: kind == "update" and d["frame"] is not None)
        assert doc["frame"]["step"] == 12 and [r["step"] for r in doc["rows"]] == [12]
        await sim.publish(key, b"\x92\x01\x02", QoS.TELEMETRY)
        doc = await events.until(lambda kind, d: d["info"]["dropped"] == 1)
        assert doc["info"]["dropped_by_reason"] == {"not_a_map": 1}
        await sim.publish(key, telemetry(0), QoS.TELEMETRY)  # the run starts over
        doc = await events.until(lambda kind, d: kind == "snapshot")
        assert doc["epoch"] == 1 and doc["info"]["restarts"] == 1 and [r["step"] for r in doc["rows"]] == [0]
    finally:
        events.close()
    status, _, body = await get(dash.web.port, "/api/state")
    state = json.loads(body)
    assert status == 200 and state["frame"]["step"] == 0 and state["info"]["dropped"] == 1


@pytest.mark.asyncio
async def test_liveliness_reaches_the_page(dashboard: tuple[Dashboard, MemoryTransport]) -> None:
    dash, sim = dashboard
    events = await Events.open(dash.web.port)
    try:
        await events.next()
        token = await sim.declare_token(keyexpr.alive(NS, 4))
        doc = await events.until(lambda kind, d: d["info"]["alive"] == [4])
        assert doc["info"]["status"] == "no data"
        token.undeclare()
        await events.until(lambda kind, d: d["info"]["alive"] == [])
    finally:
        events.close()
