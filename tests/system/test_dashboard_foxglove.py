"""``swarm dashboard --foxglove``: a Foxglove WebSocket client (the protocol spoken here on a raw socket) sees the
``/scene`` and ``/metrics`` channels advertised, subscribes, and receives, for a step published on the bus, the
very SceneUpdate the bridge builds for it. Skipped if foxglove-sdk is not installed."""

from __future__ import annotations

import asyncio
import base64
import hashlib
import json
import os
import socket
import struct
from typing import Any

import numpy as np
import pytest

from swarm_agents.dashboard.foxglove_bridge import FoxgloveBridge, FoxgloveUnavailable
from swarm_agents.dashboard.scene import SceneInfo, scene_from_scenario
from swarm_agents.dashboard.service import Dashboard
from swarm_agents.dashboard.web import WebSettings
from swarm_agents.runtime.launcher import free_port
from transport import codec, keyexpr
from transport.base import QoS
from transport.memory import MemoryBus, MemoryTransport
from transport.messages import StepTelemetry

pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install foxglove-sdk)")

pytestmark = pytest.mark.system
NS = "swarm/run-foxglove1"
GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"



class WsClient:
    """Just enough RFC 6455 for the Foxglove protocol: handshake, masked client frames, unfragmented reads."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        key = base64.b64encode(os.urandom(16))
        self.sock.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                          b"Sec-WebSocket-Key: " + key + b"\r\nSec-WebSocket-Version: 13\r\n"
                          b"Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n")
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert head.startswith(b"HTTP/1.1 101"), head
        accept = base64.b64encode(hashlib.sha1(key + GUID).digest())
        assert b"sec-websocket-accept: " + accept.lower() in head.lower()
        assert b"foxglove." in head.lower()

    def _read(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self.sock.recv(n - len(out))
            if not chunk:
                raise ConnectionError("the Foxglove server closed the connection")
            out += chunk
        return out

    def recv(self) -> tuple[int, bytes]:
        b0, b1 = self._read(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._read(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._read(8))[0]
        mask = self._read(4) if b1 & 0x80 else b""
        data = self._read(n)
        if mask:
            data = bytes(c ^ mask[i % 4] for i, c in enumerate(data))
        return b0 & 0x0F, data

    def send_json(self, doc: dict[str, Any]) -> None:
        data = json.dumps(doc).encode()
        mask = os.urandom(4)
        head = bytes([0x81]) + (bytes([0x80 | len(data)]) if len(data) < 126 else
                                bytes([0x80 | 126]) + struct.pack(">H", len(data)))
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    def until_text(self, op: str) -> dict[str, Any]:
        for _ in range(50):
            opcode, data = self.recv()
            if opcode == 1 and (doc := json.loads(data)).get("op") == op:
                return doc  # type: ignore[no-any-return]
        raise AssertionError(f"no {op!r} message")

    def until_binary(self) -> tuple[int, bytes]:
        """(subscription id, payload) of the next messageData frame (op 1: id u32, log time u64, payload)."""
        for _ in range(50):
            opcode, data = self.recv()
            if opcode == 2 and data[0] == 1:
                return struct.unpack("<I", data[1:5])[0], data[13:]
        raise AssertionError("no message data")

    def close(self) -> None:
        self.sock.close()


def telemetry(step: int) -> bytes:
    rng = np.random.default_rng(step)
    truth = rng.uniform(-1, 1, (8, 2))
    return codec.encode(StepTelemetry(step=step, truth=truth, measured=truth + 0.01, groups=[0] * 4 + [1] * 4,
                                      edges=[(i, i + 1) for i in range(7)], targets=truth,
                                      metrics={"safety_margin": 0.05, "lambda2": 0.4}))


@pytest.mark.asyncio
async def test_foxglove_client_receives_the_scene_of_each_step() -> None:
    scene = scene_from_scenario(SceneInfo(namespace=NS), "small8")
    bridge = FoxgloveBridge(scene, port=free_port())
    bus = MemoryBus()
    dash = Dashboard(MemoryTransport(bus, "dashboard"), NS, scene, web=WebSettings(port=0), foxglove=bridge)
    sim = MemoryTransport(bus, "sim")
    await dash.start()
    client = await asyncio.to_thread(WsClient, bridge.port)
    try:
        advertised = await asyncio.to_thread(client.until_text, "advertise")
        channels = {c["topic"]: c for c in advertised["channels"]}
        assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
        assert "/metrics" in channels
        client.send_json({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels["/scene"]["id"]},
                                                               {"id": 2, "channelId": channels["/metrics"]["id"]}]})
        for _ in range(500):
            if bridge.has_subscribers():
                break
            await asyncio.sleep(0.01)
        payload = telemetry(3)
        await sim.publish(keyexpr.telemetry_step(NS), payload, QoS.TELEMETRY)
        got: dict[int, bytes] = {}
        while len(got) < 2:
            sub, data = await asyncio.to_thread(client.until_binary)
            got[sub] = data
        assert got[1] == bridge.scene_update(codec.decode(payload, StepTelemetry)).encode()
        for entity in (b"robots", b"measured", b"uncertainty", b"targets", b"obstacles", b"tree", b"world"):
            assert entity in got[1]
        metrics = json.loads(got[2])
        assert metrics["step"] == 3 and metrics["safety_margin"] == pytest.approx(0.05)
        assert metrics["status"] == "running" and metrics["dropped_bad"] == 0
        assert bridge.published == 1
    finally:
        client.close()
        await dash.close()
        await sim.close()
        await dash.transport.close()


def test_a_taken_foxglove_port_is_a_one_line_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        with pytest.raises(FoxgloveUnavailable, match="--foxglove-port"):
            FoxgloveBridge(SceneInfo(), port=sock.getsockname()[1])
