"""The Zenoh adapter: ``ZenohTransport`` implements ``transport.base.Transport`` over one Zenoh 1.x session.

This is the only module of the project that imports ``zenoh``.

Theory of operation. Zenoh's Python API is synchronous; each subscriber's callback runs on a Zenoh-owned
thread. A callback here only copies the key and payload out of the Zenoh sample into a deque and, unless a
drain is already pending, wakes the event loop with ``loop.call_soon_threadsafe`` (a closed loop is ignored);
the drain hands the samples to the inbox in order. It never blocks and never calls Zenoh. Everything else
(publishing, declaring, undeclaring) happens on the loop thread: ``put`` is synchronous and microseconds long
(it releases the GIL while it waits for room in a full queue). Publishers are declared once per (key, QoS) and
cached (``declare_publisher`` declares one ahead of its first ``put``):

======== ===================== ================== =========================================
QoS      congestion control    priority           use
======== ===================== ================== =========================================
PROTOCOL BLOCK                 INTERACTIVE_HIGH   tree, admm, cmd, obs, beacon: never dropped
CONTROL  BLOCK                 REAL_TIME          run control
TELEMETRY DROP                 DATA_LOW           dashboards
======== ===================== ================== =========================================

Reliability is Zenoh's default (RELIABLE). A session's own subscribers receive its own publications and its
own liveliness tokens (Zenoh 1.x behaviour, pinned by ``transport.testing``). ``close`` undeclares every
subscriber, token and publisher first, then closes the session in a daemon thread bounded by
``ZenohSettings.close_timeout_s`` (``session.close`` has been seen to block for seconds under loss).

``open_router`` runs a Python session in ``mode: "router"`` for ``swarm router``.

Why one module past 400 lines: it is the only module that imports zenoh (the boundary the import-linter contracts
keep), so every Zenoh call and its thread hand-off live here.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import json
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final, Literal, TypeVar

import zenoh

from transport import keyexpr as kx
from transport.base import (
    Inbox,
    LivelinessEvent,
    LivelinessSubscription,
    QoS,
    Sample,
    Subscription,
    TransportClosed,
    TransportError,
    TransportStats,
)

__all__ = ["ZenohRouter", "ZenohSettings", "ZenohToken", "ZenohTransport", "open_router"]

Mode = Literal["peer", "client", "router"]
_ENDPOINT_RE: Final = re.compile(r"^[a-z0-9-]+/\S+$")
_QOS: Final[dict[QoS, tuple[zenoh.CongestionControl, zenoh.Priority]]] = {
    QoS.PROTOCOL: (zenoh.CongestionControl.BLOCK, zenoh.Priority.INTERACTIVE_HIGH),
    QoS.CONTROL: (zenoh.CongestionControl.BLOCK, zenoh.Priority.REAL_TIME),
    QoS.TELEMETRY: (zenoh.CongestionControl.DROP, zenoh.Priority.DATA_LOW),
}
_QUEUE_PRIORITIES: Final = ("real_time", "interactive_high", "data_low")
"""Zenoh priorities the QoS classes map to (their transmit queues are sized by ``queue_batches``)."""
R = TypeVar("R")


@dataclass(frozen=True)
class ZenohSettings:
    """How to open a Zenoh session (validated at construction).

    ``listen`` / ``connect``: endpoints such as ``tcp/127.0.0.1:7447`` (empty ``listen``: Zenoh's default for
    the mode). ``lease_ms``: failure-detection time of a hung peer (Zenoh's default 10000). ``connect_timeout_ms``
    ``-1`` makes ``open`` wait until a connect endpoint answers. ``namespace``: Zenoh's own key prefix (optional:
    the runtime already puts its run namespace into every key). ``config_file``: a JSON5 file loaded first; the
    other settings are inserted over it (``mode`` and ``multicast_scouting`` always, the rest when set).
    ``queue_batches``: transmit queue length (batches, 1-16; Zenoh's default 2) of the priorities the ``QoS``
    classes use. ``block_timeout_ms``: how long a blocking publication may wait for room in a queue before Zenoh
    *closes the link* (Zenoh's default 5000; a burst fanned out to many slow Python subscribers can exceed it,
    and a closed link loses what was queued). ``shared_memory``: Zenoh's shared-memory transport between
    processes of one host (on by default for payloads over 3 KB). Its liveness watchdog misses its period on
    an overloaded machine, and messages were then lost (48 processes on 2 cores): the runtime turns it off.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    lease_ms: int | None = None
    connect_timeout_ms: int | None = None
    namespace: str | None = None
    config_file: str | None = None
    timestamping: bool = False
    queue_batches: int | None = None
    block_timeout_ms: int | None = None
    shared_memory: bool | None = None
    open_timeout_s: float = 30.0
    close_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"mode must be peer, client or router, got {self.mode!r}")
        for name in ("listen", "connect"):
            endpoints = tuple(getattr(self, name))
            object.__setattr__(self, name, endpoints)
            for endpoint in endpoints:
                if not isinstance(endpoint, str) or not _ENDPOINT_RE.match(endpoint):
                    raise ValueError(f"bad {name} endpoint {endpoint!r}: expected like 'tcp/127.0.0.1:7447'")
        if self.lease_ms is not None and self.lease_ms <= 0:
            raise ValueError(f"lease_ms must be > 0, got {self.lease_ms}")
        if self.connect_timeout_ms is not None and self.connect_timeout_ms < -1:
            raise ValueError(f"connect_timeout_ms must be >= -1, got {self.connect_timeout_ms}")
        if self.queue_batches is not None and not 1 <= self.queue_batches <= 16:
            raise ValueError(f"queue_batches must be in 1..16, got {self.queue_batches}")
        if self.block_timeout_ms is not None and self.block_timeout_ms <= 0:
            raise ValueError(f"block_timeout_ms must be > 0, got {self.block_timeout_ms}")
        if self.namespace is not None:
            kx.validate_namespace(self.namespace)
        if not self.open_timeout_s > 0 or not self.close_timeout_s > 0:
            raise ValueError("open_timeout_s and close_timeout_s must be > 0")

    def to_config(self) -> zenoh.Config:
        """The ``zenoh.Config`` these settings describe; raises ``ValueError`` on a bad file or value."""
        try:
            config = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
            for key, value in self.config_entries().items():
                config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ValueError(f"invalid Zenoh configuration: {exc}") from None
        return config

    def config_entries(self) -> dict[str, Any]:
        """The Zenoh configuration keys these settings set, with their JSON values."""
        entries: dict[str, Any] = {"mode": self.mode, "scouting/multicast/enabled": self.multicast_scouting}
        if self.listen:
            entries["listen/endpoints"] = list(self.listen)
        if self.connect:
            entries["connect/endpoints"] = list(self.connect)
        if self.lease_ms is not None:
            entries["transport/link/tx/lease"] = self.lease_ms
        if self.connect_timeout_ms is not None:
            entries["connect/timeout_ms"] = self.connect_timeout_ms
        if self.namespace is not None:
            entries["namespace"] = self.namespace
        if self.timestamping:
            entries["timestamping/enabled"] = True
        if self.queue_batches is not None:
            for priority in _QUEUE_PRIORITIES:
                entries[f"transport/link/tx/queue/size/{priority}"] = self.queue_batches
        if self.block_timeout_ms is not None:
            entries["transport/link/tx/queue/congestion_control/block/wait_before_close"] = self.block_timeout_ms * 1000
        if self.shared_memory is not None:
            entries["transport/shared_memory/enabled"] = self.shared_memory
        return entries


async def _in_daemon_thread(fn: Callable[[], R], timeout_s: float, what: str) -> R:
    """Run a blocking Zenoh call in a daemon thread (a hung call must not hold the interpreter at exit)."""
    loop = asyncio.get_running_loop()
    future: asyncio.Future[R] = loop.create_future()

    def settle(result: R | None, error: BaseException | None) -> None:
        if future.done():
            return
        if error is not None:
            future.set_exception(error)
        else:
            future.set_result(result)  # type: ignore[arg-type]

    def run() -> None:
        try:
            result, error = fn(), None
        except BaseException as exc:
            result, error = None, exc
        with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
            loop.call_soon_threadsafe(settle, result, error)

    threading.Thread(target=run, name=f"zenoh-{what}", daemon=True).start()
    try:
        return await asyncio.wait_for(future, timeout_s)
    except TimeoutError:
        raise TransportError(f"zenoh {what} did not finish within {timeout_s} s") from None


class _Bridge:
    """Zenoh callback (Zenoh thread) -> ``inbox.deliver`` (loop thread), in bursts.

    The callback appends to a deque and wakes the loop only if no drain is already scheduled, so a burst of
    samples costs one wake-up of the loop instead of one per sample. Order is kept (one deque, FIFO). The
    flag is cleared before the drain empties the deque and set after an append, so a sample appended while a
    drain runs is either taken by that drain or schedules the next one: none is left behind.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, inbox: Inbox[Any], liveliness: bool) -> None:
        self._loop = loop
        self._inbox = inbox
        self._liveliness = liveliness
        self._queue: collections.deque[Sample | LivelinessEvent] = collections.deque()
        self._scheduled = False

    def __call__(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        item: Sample | LivelinessEvent
        if self._liveliness:
            item = LivelinessEvent(key, sample.kind == zenoh.SampleKind.PUT)
        else:
            item = Sample(key, sample.payload.to_bytes())
        self._queue.append(item)
        if not self._scheduled:
            self._scheduled = True
            with contextlib.suppress(RuntimeError):  # the loop is closed: the process is shutting down
                self._loop.call_soon_threadsafe(self._drain)

    def _drain(self) -> None:
        self._scheduled = False
        queue, deliver = self._queue, self._inbox.deliver
        while queue:
            deliver(queue.popleft())


class ZenohToken:
    """A declared Zenoh liveliness token; ``undeclare`` is idempotent."""

    def __init__(self, key: str, token: zenoh.LivelinessToken, owner: ZenohTransport) -> None:
        self._key = key
        self._token: zenoh.LivelinessToken | None = token
        self._owner = owner

    @property
    def key(self) -> str:
        """The token's key."""
        return self._key

    def undeclare(self) -> None:
        """Withdraw the token."""
        token, self._token = self._token, None
        if token is not None:
            self._owner._tokens.discard(self)
            _quietly(token.undeclare)


class ZenohTransport:
    """``transport.base.Transport`` over one Zenoh session; create it with ``await ZenohTransport.open(...)``."""

    def __init__(self, session: zenoh.Session, settings: ZenohSettings, loop: asyncio.AbstractEventLoop) -> None:
        self._session = session
        self._settings = settings
        self._loop = loop
        self._stats = TransportStats()
        self._publishers: dict[tuple[str, QoS], zenoh.Publisher] = {}
        self._subscribers: dict[Inbox[Any], zenoh.Subscriber[None]] = {}
        self._tokens: set[ZenohToken] = set()
        self._closed = False

    @classmethod
    async def open(cls, settings: ZenohSettings) -> ZenohTransport:
        """Open a session on the running loop; raises ``TransportError`` with Zenoh's reason on failure."""
        config = settings.to_config()
        loop = asyncio.get_running_loop()
        try:
            session = await _in_daemon_thread(lambda: zenoh.open(config), settings.open_timeout_s, "open")
        except zenoh.ZError as exc:
            raise TransportError(f"could not open a Zenoh session ({settings.mode}): {exc}") from None
        return cls(session, settings, loop)

    def __repr__(self) -> str:
        return f"ZenohTransport({self._settings.mode}, {self.zid}{', closed' if self._closed else ''})"

    @property
    def stats(self) -> TransportStats:
        """Live counters."""
        return self._stats

    @property
    def closed(self) -> bool:
        """True once ``close`` was called."""
        return self._closed

    @property
    def settings(self) -> ZenohSettings:
        """The settings this session was opened with."""
        return self._settings

    @property
    def zid(self) -> str:
        """This session's Zenoh id."""
        return str(self._session.zid())

    def peer_ids(self) -> tuple[str, ...]:
        """Zenoh ids of the nodes (peers, routers) this session has an open transport to."""
        if self._closed:
            return ()
        return _connected_ids(self._session)

    async def wait_for_peers(self, count: int, timeout_s: float) -> bool:
        """Wait until at least ``count`` peers or routers are connected; False on timeout."""
        deadline = self._loop.time() + timeout_s
        while len(self.peer_ids()) < count:
            if self._loop.time() >= deadline:
                return False
            await asyncio.sleep(0.005)
        return True

    def _check_open(self) -> None:
        if self._closed:
            raise TransportClosed(f"{self!r} is closed")

    async def publish(self, key: str, payload: bytes, qos: QoS = QoS.PROTOCOL) -> None:
        """``put`` on the cached publisher of ``(key, qos)``."""
        self._check_open()
        publisher = self._publishers.get((key, qos)) or self._publisher(key, qos)
        try:
            publisher.put(bytes(payload))
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh put on {key!r} failed: {exc}") from None
        self._stats.messages_sent += 1
        self._stats.bytes_sent += len(payload)

    async def declare_publisher(self, key: str, qos: QoS = QoS.PROTOCOL) -> None:
        """Declare the publisher of ``(key, qos)`` now rather than at the first ``publish`` (Zenoh-only: lets a
        process announce its publications before it says it is ready)."""
        self._check_open()
        if (key, qos) not in self._publishers:
            self._publisher(key, qos)

    def _publisher(self, key: str, qos: QoS) -> zenoh.Publisher:
        kx.validate_key(key)
        congestion, priority = _QOS[qos]
        try:
            publisher = self._session.declare_publisher(key, congestion_control=congestion, priority=priority)
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh publisher on {key!r} failed: {exc}") from None
        self._publishers[(key, qos)] = publisher
        return publisher

    async def subscribe(self, keyexpr: str) -> Subscription:
        """A subscriber whose callback feeds the returned inbox on the loop thread."""
        self._check_open()
        kx.validate_keyexpr(keyexpr)
        inbox: Subscription = Inbox(keyexpr, on_close=self._undeclare, on_deliver=self._count_received)
        try:
            self._subscribers[inbox] = self._session.declare_subscriber(keyexpr, _Bridge(self._loop, inbox, False))
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh subscribe on {keyexpr!r} failed: {exc}") from None
        return inbox

    async def declare_token(self, key: str) -> ZenohToken:
        """A liveliness token on ``key``."""
        self._check_open()
        kx.validate_key(key)
        try:
            token = ZenohToken(key, self._session.liveliness().declare_token(key), self)
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh liveliness token on {key!r} failed: {exc}") from None
        self._tokens.add(token)
        return token

    async def subscribe_liveliness(self, keyexpr: str, history: bool = True) -> LivelinessSubscription:
        """A liveliness subscriber (``history``: existing tokens are reported first)."""
        self._check_open()
        kx.validate_keyexpr(keyexpr)
        inbox: LivelinessSubscription = Inbox(keyexpr, on_close=self._undeclare)
        try:
            self._subscribers[inbox] = self._session.liveliness().declare_subscriber(
                keyexpr, _Bridge(self._loop, inbox, True), history=history
            )
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh liveliness subscribe on {keyexpr!r} failed: {exc}") from None
        return inbox

    async def close(self) -> None:
        """Undeclare everything, then close the session within ``close_timeout_s`` (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for inbox in list(self._subscribers):
            inbox.close()
        for token in list(self._tokens):
            token.undeclare()
        for publisher in self._publishers.values():
            _quietly(publisher.undeclare)
        self._publishers.clear()
        await _in_daemon_thread(self._session.close, self._settings.close_timeout_s, "close")

    def _count_received(self, sample: Sample) -> None:
        self._stats.messages_received += 1
        self._stats.bytes_received += len(sample.payload)

    def _undeclare(self, inbox: Inbox[Any]) -> None:
        subscriber = self._subscribers.pop(inbox, None)
        if subscriber is not None:
            _quietly(subscriber.undeclare)


def _quietly(call: Callable[[], object]) -> None:
    """Undeclare or close, ignoring the error Zenoh raises when the entity or session is already gone."""
    with contextlib.suppress(zenoh.ZError):
        call()


def _connected_ids(session: zenoh.Session) -> tuple[str, ...]:
    """Zenoh ids of the remote nodes with an open transport to ``session``, sorted."""
    if session.is_closed():
        return ()
    return tuple(sorted({str(t.zid) for t in session.info.transports()}))


class ZenohRouter:
    """A Python Zenoh session in router mode (``swarm router``); ``close`` is idempotent."""

    def __init__(self, session: zenoh.Session, settings: ZenohSettings) -> None:
        self._session = session
        self._settings = settings

    @property
    def zid(self) -> str:
        """The router's Zenoh id."""
        return str(self._session.zid())

    @property
    def settings(self) -> ZenohSettings:
        """The settings the router was opened with (mode ``router``)."""
        return self._settings

    def connected_ids(self) -> tuple[str, ...]:
        """Zenoh ids of the sessions (clients, peers, routers) connected to this router."""
        return _connected_ids(self._session)

    def close(self) -> None:
        """Close the router session."""
        if not self._session.is_closed():
            _quietly(self._session.close)

    def __enter__(self) -> ZenohRouter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_router(settings: ZenohSettings) -> ZenohRouter:
    """Open a router session (``settings.mode`` is forced to ``router``); raises ``TransportError``."""
    settings = dataclasses.replace(settings, mode="router")
    try:
        return ZenohRouter(zenoh.open(settings.to_config()), settings)
    except zenoh.ZError as exc:
        raise TransportError(f"could not open a Zenoh router: {exc}") from None
