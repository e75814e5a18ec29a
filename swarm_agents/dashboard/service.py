"""The dashboard shell: subscriptions on a transport -> ``DashboardState`` -> the web page (and Foxglove).

``Dashboard(transport, ns, scene)`` subscribes to ``<ns>/telemetry/**`` (step and agent telemetry) and to the
agents' liveliness tokens ``<ns>/alive/*``, feeds every sample into the state on the event-loop thread, wakes
the page's event streams and, with ``--foxglove``, logs each step to Foxglove. On a Zenoh transport it also
polls how many nodes the session is linked to (``disconnected`` status). Works on any ``Transport``: the
in-memory bus in tests, Zenoh for ``swarm dashboard``.

``run_dashboard(options)`` is ``swarm dashboard``: it opens the Zenoh session, starts the web server, prints
the URL and serves until cancelled. Kept out: parsing telemetry (:mod:`.state`), HTTP (:mod:`.web`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from transport import keyexpr
from transport.base import LivelinessSubscription, Subscription, Transport, TransportError
from transport.zenoh_transport import ZenohSettings, ZenohTransport

from .foxglove_bridge import FoxgloveBridge
from .scene import SceneInfo
from .state import DashboardState, StateLimits
from .web import Notifier, WebServer, WebSettings

__all__ = ["Dashboard", "DashboardOptions", "run_dashboard"]

log = logging.getLogger("swarm.dashboard")


class Dashboard:
    """See the module docstring. ``now_s``: the state's clock (monotonic seconds)."""

    def __init__(self, transport: Transport, ns: str, scene: SceneInfo | None = None,
                 limits: StateLimits | None = None, web: WebSettings | None = None,
                 foxglove: FoxgloveBridge | None = None, now_s: Callable[[], float] = time.monotonic) -> None:
        self.transport = transport
        self.ns = ns
        self.now_s = now_s
        self.state = DashboardState(ns, scene, limits)
        self.notifier = Notifier()
        self.web = WebServer(self.state, self.notifier, now_s, web)
        self.foxglove = foxglove
        self._subs: list[Subscription | LivelinessSubscription] = []
        self._tasks: list[asyncio.Task[None]] = []

    @property
    def url(self) -> str:
        """The page's address (after ``start``)."""
        return self.web.url

    async def start(self) -> None:
        """Subscribe, bind the web server (``OSError`` if its port is taken) and start the pumps."""
        await self.web.start()
        telemetry = await self.transport.subscribe(keyexpr.all_telemetry(self.ns))
        alive = await self.transport.subscribe_liveliness(keyexpr.all_alive(self.ns), history=True)
        self._subs = [telemetry, alive]
        # bare tasks: they live from start() to close() (the dashboard's lifetime, not one block's); close()
        # cancels and awaits them, and an exception one of them raised comes out of close()
        self._tasks = [asyncio.create_task(self._pump(telemetry), name="dashboard-telemetry"),
                       asyncio.create_task(self._pump_alive(alive), name="dashboard-alive")]
        if hasattr(self.transport, "peer_ids"):
            self._tasks.append(asyncio.create_task(self._poll_links(), name="dashboard-links"))

    async def _pump(self, sub: Subscription) -> None:
        state = self.state
        async for sample in sub:
            kind = state.on_sample(sample.key, sample.payload, self.now_s())
            if kind == "step" and self.foxglove is not None and state.last_message is not None:
                self.foxglove.publish(state.last_message, state.last_row(), state.status(self.now_s()),
                                      state.drops.total)
            self.notifier.notify()

    async def _pump_alive(self, sub: LivelinessSubscription) -> None:
        async for event in sub:
            self.state.on_liveliness(event.key, event.alive)
            self.notifier.notify()

    async def _poll_links(self) -> None:
        peer_ids: Callable[[], tuple[str, ...]] = self.transport.peer_ids  # type: ignore[attr-defined]
        while True:
            links = len(peer_ids())
            if links != self.state.links:
                self.state.set_links(links)
                self.notifier.notify()
            await asyncio.sleep(0.25)

    async def close(self) -> None:
        """Stop the pumps, the web server and Foxglove; the transport stays open (its owner closes it)."""
        for sub in self._subs:
            sub.close()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        await self.web.close()
        if self.foxglove is not None:
            self.foxglove.close()


@dataclass(frozen=True)
class DashboardOptions:
    """What ``swarm dashboard`` was asked for (validated by the CLI)."""

    namespace: str
    scene: SceneInfo
    zenoh: ZenohSettings
    web: WebSettings = field(default_factory=WebSettings)
    limits: StateLimits = field(default_factory=StateLimits)
    foxglove_port: int | None = None


async def run_dashboard(options: DashboardOptions, ready: Callable[[Dashboard], None] | None = None) -> None:
    """``swarm dashboard``: serve until cancelled. Raises ``TransportError``, ``OSError`` (port taken) or
    ``FoxgloveUnavailable`` for the CLI to report in one line."""
    bridge = FoxgloveBridge(options.scene, options.web.host, options.foxglove_port) \
        if options.foxglove_port is not None else None
    try:
        transport = await ZenohTransport.open(options.zenoh)
    except BaseException:
        if bridge is not None:
            bridge.close()
        raise
    dash = Dashboard(transport, options.namespace, options.scene, options.limits, options.web, bridge)
    dash.state.endpoints = options.zenoh.connect
    try:
        try:
            await dash.start()
        except BaseException:
            if bridge is not None:
                bridge.close()
            raise
        links = ", ".join(options.zenoh.connect) or "no endpoint"
        print(f"dashboard: serving {dash.url} for namespace {options.namespace} (zenoh {options.zenoh.mode}, "
              f"connect {links})", flush=True)
        if bridge is not None:
            print(f"dashboard: Foxglove WebSocket on ws://{options.web.host}:{bridge.port}", flush=True)
        if ready is not None:
            ready(dash)
        await asyncio.Event().wait()  # serve until cancelled (Ctrl-C)
    finally:
        await dash.close()
        with contextlib.suppress(TransportError):
            await transport.close()
