"""A small HTTP/1.1 server on asyncio streams: the page, its static files, a JSON state and an SSE stream.

Routes (GET and HEAD; one request per connection):

=================== ============================================================================
``/``               ``static/index.html``
``/static/<file>``  a file of ``static/`` (the list is fixed at start: no path ever reaches the disk)
``/api/state``      the full snapshot as JSON (``DashboardState.snapshot``): for scripts and curl
``/api/events``     Server-Sent Events: one ``snapshot`` event at once (a late joiner is caught up in one
                    message), then ``update`` events (or a new ``snapshot`` after a restart of the run) at
                    most ``max_rate_hz`` times a second, and at least every ``heartbeat_s``
``/healthz``        ``ok``
=================== ============================================================================

Every response carries a Content-Security-Policy that allows only this origin, so the page cannot fetch
anything from the internet even by mistake. Kept out: the state (:mod:`.state`), Zenoh (:mod:`.service`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import mimetypes
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from .state import DashboardState

__all__ = ["STATIC_DIR", "Notifier", "WebServer", "WebSettings"]

log = logging.getLogger("swarm.dashboard")

STATIC_DIR: Final = Path(__file__).resolve().parent / "static"
_CSP: Final = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
               "connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'")
_MAX_HEAD: Final = 16 * 1024
_TYPES: Final = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8",
                 ".html": "text/html; charset=utf-8", ".svg": "image/svg+xml", ".png": "image/png",
                 ".ico": "image/x-icon", ".json": "application/json"}


class Notifier:
    """Wakes every waiter when the state changed (loop thread only)."""

    def __init__(self) -> None:
        self._event = asyncio.Event()

    def notify(self) -> None:
        """Wake everybody waiting now."""
        self._event.set()
        self._event = asyncio.Event()

    async def wait(self, timeout_s: float) -> bool:
        """Wait for the next ``notify`` or ``timeout_s``; True if notified."""
        event = self._event
        try:
            await asyncio.wait_for(event.wait(), timeout_s)
        except TimeoutError:
            return False
        return True


@dataclass(frozen=True)
class WebSettings:
    """Where to listen and how often to push. ``port=0`` picks a free port (see ``WebServer.port``)."""

    host: str = "127.0.0.1"
    port: int = 8050
    max_rate_hz: float = 20.0
    heartbeat_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port: must be 0..65535, got {self.port}")
        if not (self.max_rate_hz > 0 and self.heartbeat_s > 0):
            raise ValueError("max_rate_hz and heartbeat_s must be > 0")


def _load_static(directory: Path) -> dict[str, tuple[bytes, str]]:
    files: dict[str, tuple[bytes, str]] = {}
    for path in sorted(directory.iterdir()) if directory.is_dir() else []:
        if path.is_file() and not path.name.startswith("."):
            kind = _TYPES.get(path.suffix) or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
            files[path.name] = (path.read_bytes(), kind)
    return files


def _json(doc: Any) -> bytes:
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")


class WebServer:
    """Serves ``state`` (see the module docstring); ``now_s`` is the clock the state's times are on."""

    def __init__(self, state: DashboardState, notifier: Notifier, now_s: Callable[[], float],
                 settings: WebSettings | None = None, static_dir: Path = STATIC_DIR) -> None:
        self.state = state
        self.notifier = notifier
        self.now_s = now_s
        self.settings = settings or WebSettings()
        self._static = _load_static(static_dir)
        if "index.html" not in self._static:
            raise FileNotFoundError(f"{static_dir / 'index.html'}: the dashboard page is missing from the package")
        self._server: asyncio.Server | None = None
        self._clients: set[asyncio.Task[None]] = set()
        self._writers: set[asyncio.StreamWriter] = set()
        self._stopping = asyncio.Event()
        self.sse_clients = 0

    @property
    def port(self) -> int:
        """The port actually bound (after ``start``)."""
        assert self._server is not None, "start() first"
        port: int = self._server.sockets[0].getsockname()[1]
        return port

    @property
    def url(self) -> str:
        """``http://host:port/``."""
        host = self.settings.host
        return f"http://{f'[{host}]' if ':' in host else host}:{self.port}/"

    async def start(self) -> None:
        """Bind and listen; raises ``OSError`` if the port is taken."""
        self._server = await asyncio.start_server(self._handle, self.settings.host, self.settings.port,
                                                  limit=_MAX_HEAD)

    async def close(self) -> None:
        """Stop listening and end every open connection (event streams return, idle reads are aborted)."""
        self._stopping.set()
        if self._server is not None:
            self._server.close()
        self.notifier.notify()
        for writer in list(self._writers):
            writer.transport.abort()
        if self._clients:
            _, late = await asyncio.wait(list(self._clients), timeout=2.0)
            for task in late:  # should not happen: every handler ends on the abort above
                task.cancel()
        if self._server is not None:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)
            self._server = None

    # ------------------------------------------------------------------------------------------ HTTP

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._clients.add(task)
        self._writers.add(writer)
        try:
            if not self._stopping.is_set():
                await self._serve_one(reader, writer)
        except (ConnectionError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError):
            pass  # the browser went away or sent garbage: nothing to do
        finally:
            self._clients.discard(task)
            self._writers.discard(writer)
            writer.close()
            with contextlib.suppress(ConnectionError, asyncio.CancelledError):
                await writer.wait_closed()

    async def _serve_one(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 10.0)
        request_line = head.split(b"\r\n", 1)[0].decode("latin-1")
        parts = request_line.split(" ")
        if len(parts) != 3 or not parts[2].startswith("HTTP/1."):
            await self._respond(writer, 400, b"bad request\n", "text/plain; charset=utf-8")
            return
        method, target, _ = parts
        path = target.split("?", 1)[0]
        if method not in ("GET", "HEAD"):
            await self._respond(writer, 405, b"only GET and HEAD\n", "text/plain; charset=utf-8",
                                extra={"Allow": "GET, HEAD"})
            return
        body_ok = method == "GET"
        if path in ("/", "/index.html"):
            data, kind = self._static["index.html"]
            await self._respond(writer, 200, data, kind, send_body=body_ok)
        elif path.startswith("/static/") and path[len("/static/"):] in self._static:
            data, kind = self._static[path[len("/static/"):]]
            await self._respond(writer, 200, data, kind, send_body=body_ok)
        elif path == "/api/state":
            await self._respond(writer, 200, _json(self.state.snapshot(self.now_s())), "application/json",
                                send_body=body_ok)
        elif path == "/api/events" and body_ok:
            await self._events(writer)
        elif path == "/healthz":
            await self._respond(writer, 200, b"ok\n", "text/plain; charset=utf-8", send_body=body_ok)
        else:
            await self._respond(writer, 404, b"not found\n", "text/plain; charset=utf-8", send_body=body_ok)

    @staticmethod
    def _head(status: int, kind: str, length: int | None, extra: dict[str, str] | None = None) -> bytes:
        reason = {200: "OK", 400: "Bad Request", 404: "Not Found", 405: "Method Not Allowed"}.get(status, "")
        lines = [f"HTTP/1.1 {status} {reason}", f"Content-Type: {kind}", "Cache-Control: no-cache",
                 f"Content-Security-Policy: {_CSP}", "X-Content-Type-Options: nosniff", "Connection: close"]
        if length is not None:
            lines.append(f"Content-Length: {length}")
        lines += [f"{k}: {v}" for k, v in (extra or {}).items()]
        return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1")

    async def _respond(self, writer: asyncio.StreamWriter, status: int, body: bytes, kind: str,
                       send_body: bool = True, extra: dict[str, str] | None = None) -> None:
        writer.write(self._head(status, kind, len(body), extra) + (body if send_body else b""))
        await writer.drain()

    # ------------------------------------------------------------------------------------------ SSE

    async def _events(self, writer: asyncio.StreamWriter) -> None:
        writer.write(self._head(200, "text/event-stream; charset=utf-8", None, {"X-Accel-Buffering": "no"}))
        state, s = self.state, self.settings
        doc = state.snapshot(self.now_s())
        writer.write(b"retry: 1000\n" + self._event(doc))
        await writer.drain()
        epoch, seq, info = doc["epoch"], doc["seq"], doc["info"]
        loop = asyncio.get_running_loop()
        last_sent = loop.time()
        self.sse_clients += 1
        try:
            while not self._stopping.is_set():
                notified = await self.notifier.wait(s.heartbeat_s)
                if self._stopping.is_set():
                    break
                if notified:
                    await asyncio.sleep(1.0 / s.max_rate_hz)  # coalesce a burst of steps into one event
                doc = state.update_since(seq, epoch, self.now_s())
                changed = (doc["kind"] == "snapshot" or doc["frame"] is not None or doc["rows"]
                           or doc["info"]["status"] != info["status"] or doc["info"]["dropped"] != info["dropped"])
                if changed or loop.time() - last_sent >= s.heartbeat_s:
                    writer.write(self._event(doc))
                    await writer.drain()
                    epoch, seq, info, last_sent = doc["epoch"], doc["seq"], doc["info"], loop.time()
        finally:
            self.sse_clients -= 1

    @staticmethod
    def _event(doc: dict[str, Any]) -> bytes:
        return b"event: " + str(doc["kind"]).encode() + b"\ndata: " + _json(doc) + b"\n\n"
