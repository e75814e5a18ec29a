"""The transport interface the runtime codes against, and the inbox both implementations share.

What is here:

- ``QoS``: three delivery classes. ``PROTOCOL`` (tree, admm, cmd, obs, beacon): reliable, blocking congestion
  control, high priority: never dropped by the transport. ``CONTROL`` (run control): reliable, blocking, the
  highest priority. ``TELEMETRY``: may be dropped under congestion, low priority.
- ``Sample`` and ``LivelinessEvent``: what subscriptions yield.
- ``Transport``: the ``typing.Protocol`` implemented by ``MemoryTransport``, ``ZenohTransport`` and
  ``FaultyTransport``; ``transport.testing`` is the conformance suite every implementation passes.
- ``Inbox``: an asyncio-side queue with close semantics; a ``Subscription`` is an ``Inbox[Sample]``.

Guarantees (pinned by ``transport.testing``):

- per publisher, key and QoS, samples arrive in publish order (QoS classes are priorities: a CONTROL sample
  may overtake an earlier PROTOCOL one); with ``PROTOCOL`` none is lost while both ends live;
- a transport's own subscriptions receive its own publications (Zenoh 1.x does this for a session's local
  subscribers, and so does the in-memory bus), and its own liveliness tokens;
- ``publish`` needs a concrete key (no wildcards); subscriptions take key expressions (``*``, ``**``);
- after ``Subscription.close()`` nothing more is delivered to it: ``get()`` raises ``SubscriptionClosed``
  (pending samples are discarded) and ``async for`` ends; closing the transport closes its subscriptions and
  undeclares its tokens; ``close()`` is idempotent, and using a closed transport raises ``TransportClosed``.

Kept out: encoding (``codec``), key spelling (``keyexpr``), faults (``fault``), anything about robots.
"""

from __future__ import annotations

import asyncio
import collections
import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, Protocol, Self, TypeAlias, TypeVar

__all__ = [
    "Inbox",
    "LivelinessEvent",
    "LivelinessSubscription",
    "QoS",
    "Sample",
    "Subscription",
    "SubscriptionClosed",
    "Token",
    "Transport",
    "TransportClosed",
    "TransportError",
    "TransportStats",
]


class QoS(enum.Enum):
    """Delivery class of a publication (the Zenoh adapter maps each to congestion control and priority)."""

    PROTOCOL = "protocol"
    """Reliable, blocking congestion control, high priority: algorithm traffic that must not be lost."""
    CONTROL = "control"
    """Reliable, blocking congestion control, highest priority: run control (start, stop, fault plans)."""
    TELEMETRY = "telemetry"
    """Dropped under congestion, low priority: observers' traffic, never on the control path."""


@dataclass(frozen=True, slots=True)
class Sample:
    """One received publication: the concrete key it was published on and its payload."""

    key: str
    payload: bytes


@dataclass(frozen=True, slots=True)
class LivelinessEvent:
    """A liveliness token on ``key`` appeared (``alive=True``) or disappeared (``alive=False``)."""

    key: str
    alive: bool


@dataclass(slots=True)
class TransportStats:
    """Counters of one transport (mutated by the transport on the event-loop thread only).

    ``messages_received`` counts samples handed to this transport's subscriptions (one per subscription that
    matched). The ``*_by_fault`` counters stay 0 except on a ``FaultyTransport``.
    """

    messages_sent: int = 0
    messages_received: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0
    dropped_by_fault: int = 0
    duplicated_by_fault: int = 0
    delayed_by_fault: int = 0


class TransportError(RuntimeError):
    """Base of the errors a transport raises for misuse of its own state (not for peers' bad data)."""


class TransportClosed(TransportError):
    """The transport was closed; it cannot publish, subscribe or declare anything any more."""


class SubscriptionClosed(TransportError):
    """The subscription was closed (by its owner or because its transport closed)."""


T = TypeVar("T")


class Inbox(Generic[T]):
    """An unbounded FIFO consumed from asyncio, fed by a transport on the loop thread.

    ``deliver`` must be called on the event-loop thread (the Zenoh adapter gets there with
    ``loop.call_soon_threadsafe``). ``close`` runs ``on_close(inbox)`` once (undeclare, unregister), discards
    what is pending and wakes every waiting ``get`` with ``SubscriptionClosed``. ``on_deliver(item)`` runs for
    every accepted item (counters).
    """

    def __init__(
        self,
        keyexpr: str,
        on_close: Callable[[Inbox[T]], None] | None = None,
        on_deliver: Callable[[T], None] | None = None,
    ) -> None:
        self._keyexpr = keyexpr
        self._items: collections.deque[T] = collections.deque()
        self._waiters: collections.deque[asyncio.Future[None]] = collections.deque()
        self._closed = False
        self._on_close = on_close
        self._on_deliver = on_deliver

    @property
    def keyexpr(self) -> str:
        """The key expression this inbox was opened for."""
        return self._keyexpr

    @property
    def closed(self) -> bool:
        """True once ``close`` ran."""
        return self._closed

    def __len__(self) -> int:
        return len(self._items)

    def deliver(self, item: T) -> bool:
        """Append ``item`` (loop thread only); False, and nothing happens, if the inbox is closed."""
        if self._closed:
            return False
        self._items.append(item)
        if self._on_deliver is not None:
            self._on_deliver(item)
        self._wake_one()
        return True

    def get_nowait(self) -> T | None:
        """The next item, or None if nothing is pending or the inbox is closed."""
        if self._closed or not self._items:
            return None
        return self._items.popleft()

    async def get(self) -> T:
        """Wait for the next item; raises ``SubscriptionClosed`` once the inbox is closed."""
        while True:
            if self._closed:
                raise SubscriptionClosed(f"subscription on {self._keyexpr!r} is closed")
            if self._items:
                return self._items.popleft()
            waiter: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self._waiters.append(waiter)
            try:
                await waiter
            except asyncio.CancelledError:
                if waiter in self._waiters:
                    self._waiters.remove(waiter)
                # A wake-up meant for us must not be lost: pass it on.
                if waiter.done() and not waiter.cancelled() and self._items:
                    self._wake_one()
                raise

    def _wake_one(self) -> None:
        while self._waiters:
            waiter = self._waiters.popleft()
            if not waiter.done():
                waiter.set_result(None)
                return

    def __aiter__(self) -> Self:
        return self

    async def __anext__(self) -> T:
        try:
            return await self.get()
        except SubscriptionClosed:
            raise StopAsyncIteration from None

    def close(self) -> None:
        """Stop delivery (idempotent): run ``on_close``, discard pending items, wake waiters."""
        if self._closed:
            return
        self._closed = True
        self._items.clear()
        while self._waiters:
            waiter = self._waiters.popleft()
            if not waiter.done():
                waiter.set_result(None)
        on_close, self._on_close = self._on_close, None
        if on_close is not None:
            on_close(self)


Subscription: TypeAlias = Inbox[Sample]
"""A data subscription: ``await sub.get()``, ``sub.get_nowait()``, ``async for sample in sub``, ``sub.close()``."""

LivelinessSubscription: TypeAlias = Inbox[LivelinessEvent]
"""A liveliness subscription yielding ``LivelinessEvent``."""


class Token(Protocol):
    """A declared liveliness token; ``undeclare`` (idempotent) makes it disappear for every subscriber."""

    @property
    def key(self) -> str: ...

    def undeclare(self) -> None: ...


class Transport(Protocol):
    """What the runtime needs from a message transport (see the module docstring for the guarantees)."""

    @property
    def stats(self) -> TransportStats:
        """Live counters of this transport."""
        ...

    @property
    def closed(self) -> bool:
        """True once ``close`` was called."""
        ...

    async def publish(self, key: str, payload: bytes, qos: QoS = QoS.PROTOCOL) -> None:
        """Publish ``payload`` on the concrete ``key``."""
        ...

    async def subscribe(self, keyexpr: str) -> Subscription:
        """Subscribe to every key ``keyexpr`` matches; only later publications are delivered."""
        ...

    async def declare_token(self, key: str) -> Token:
        """Declare a liveliness token on the concrete ``key`` (presence; disappears on undeclare or close)."""
        ...

    async def subscribe_liveliness(self, keyexpr: str, history: bool = True) -> LivelinessSubscription:
        """Subscribe to liveliness changes; with ``history`` existing tokens are reported as alive first."""
        ...

    async def close(self) -> None:
        """Close subscriptions, undeclare tokens, release the session (idempotent)."""
        ...
