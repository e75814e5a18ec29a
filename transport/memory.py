"""In-memory transport: every role of a run as asyncio tasks of one process, with Zenoh's semantics.

``MemoryBus`` is the shared medium of one run (one per event loop); ``MemoryTransport(bus, name)`` is one
participant. A publication is delivered synchronously, inside ``publish``, to every open subscription of every
transport on the bus whose key expression matches (``keyexpr.matches``), the publisher's own included (as a
Zenoh 1.x session does), so delivery is FIFO across the whole bus and a run is deterministic.

Liveliness: tokens are reference-counted per key across the bus, like one Zenoh key seen from afar: a key
becomes alive (event ``alive=True``) when its first token is declared and dead when its last token is
undeclared or its transport closes. ``history=True`` replays the alive keys, in sorted order, on subscribe.

Kept out: faults (wrap with ``fault.FaultyTransport``), threads, any notion of robots.
"""

from __future__ import annotations

from transport import keyexpr as kx
from transport.base import (
    Inbox,
    LivelinessEvent,
    LivelinessSubscription,
    QoS,
    Sample,
    Subscription,
    TransportClosed,
    TransportStats,
)

__all__ = ["MemoryBus", "MemoryToken", "MemoryTransport"]


class MemoryBus:
    """The shared medium of one in-memory run; use it from a single event loop."""

    def __init__(self) -> None:
        self._transports: list[MemoryTransport] = []
        self._token_counts: dict[str, int] = {}

    @property
    def transports(self) -> tuple[MemoryTransport, ...]:
        """The open transports attached to this bus."""
        return tuple(self._transports)

    def alive_keys(self) -> tuple[str, ...]:
        """The keys that currently hold at least one liveliness token, sorted."""
        return tuple(sorted(self._token_counts))

    def _attach(self, transport: MemoryTransport) -> None:
        self._transports.append(transport)

    def _detach(self, transport: MemoryTransport) -> None:
        if transport in self._transports:
            self._transports.remove(transport)

    def _publish(self, sample: Sample) -> None:
        for transport in tuple(self._transports):
            transport._deliver(sample)

    def _token_up(self, key: str) -> None:
        count = self._token_counts.get(key, 0)
        self._token_counts[key] = count + 1
        if count == 0:
            self._liveliness(LivelinessEvent(key, True))

    def _token_down(self, key: str) -> None:
        count = self._token_counts.get(key, 0)
        if count <= 1:
            self._token_counts.pop(key, None)
            self._liveliness(LivelinessEvent(key, False))
        else:
            self._token_counts[key] = count - 1

    def _liveliness(self, event: LivelinessEvent) -> None:
        for transport in tuple(self._transports):
            transport._deliver_liveliness(event)


class MemoryToken:
    """A liveliness token on a ``MemoryBus``; ``undeclare`` is idempotent."""

    def __init__(self, transport: MemoryTransport, key: str) -> None:
        self._transport = transport
        self._key = key
        self._declared = True

    @property
    def key(self) -> str:
        """The token's key."""
        return self._key

    def undeclare(self) -> None:
        """Withdraw the token (subscribers see ``alive=False`` if it was the key's last token)."""
        if self._declared:
            self._declared = False
            self._transport._drop_token(self)


class MemoryTransport:
    """One participant of a ``MemoryBus`` implementing ``transport.base.Transport``."""

    def __init__(self, bus: MemoryBus, name: str = "memory") -> None:
        self._bus = bus
        self._name = name
        self._stats = TransportStats()
        self._subscriptions: list[Subscription] = []
        self._liveliness_subscriptions: list[LivelinessSubscription] = []
        self._tokens: list[MemoryToken] = []
        self._closed = False
        bus._attach(self)

    def __repr__(self) -> str:
        return f"MemoryTransport({self._name!r}{', closed' if self._closed else ''})"

    @property
    def name(self) -> str:
        """A label for logs."""
        return self._name

    @property
    def stats(self) -> TransportStats:
        """Live counters."""
        return self._stats

    @property
    def closed(self) -> bool:
        """True once ``close`` was called."""
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise TransportClosed(f"{self!r} is closed")

    async def publish(self, key: str, payload: bytes, qos: QoS = QoS.PROTOCOL) -> None:
        """Deliver ``payload`` now to every matching subscription on the bus (QoS has no effect in memory)."""
        self._check_open()
        kx.validate_key(key)
        data = bytes(payload)
        self._stats.messages_sent += 1
        self._stats.bytes_sent += len(data)
        self._bus._publish(Sample(key, data))

    async def subscribe(self, keyexpr: str) -> Subscription:
        """A subscription to every key ``keyexpr`` matches."""
        self._check_open()
        kx.validate_keyexpr(keyexpr)
        inbox: Subscription = Inbox(keyexpr, on_close=self._forget, on_deliver=self._count_received)
        self._subscriptions.append(inbox)
        return inbox

    async def declare_token(self, key: str) -> MemoryToken:
        """Declare a liveliness token on ``key``."""
        self._check_open()
        kx.validate_key(key)
        token = MemoryToken(self, key)
        self._tokens.append(token)
        self._bus._token_up(key)
        return token

    async def subscribe_liveliness(self, keyexpr: str, history: bool = True) -> LivelinessSubscription:
        """Liveliness changes of keys ``keyexpr`` matches; with ``history`` the alive keys come first."""
        self._check_open()
        kx.validate_keyexpr(keyexpr)
        inbox: LivelinessSubscription = Inbox(keyexpr, on_close=self._forget_liveliness)
        if history:
            for key in self._bus.alive_keys():
                if kx.matches(keyexpr, key):
                    inbox.deliver(LivelinessEvent(key, True))
        self._liveliness_subscriptions.append(inbox)
        return inbox

    async def close(self) -> None:
        """Close subscriptions, undeclare tokens, leave the bus (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for sub in tuple(self._subscriptions):
            sub.close()
        for lsub in tuple(self._liveliness_subscriptions):
            lsub.close()
        for token in tuple(self._tokens):
            token.undeclare()
        self._bus._detach(self)

    # -------------------------------------------------------------------------------------- bus side

    def _count_received(self, sample: Sample) -> None:
        self._stats.messages_received += 1
        self._stats.bytes_received += len(sample.payload)

    def _deliver(self, sample: Sample) -> None:
        for sub in tuple(self._subscriptions):
            if kx.matches(sub.keyexpr, sample.key):
                sub.deliver(sample)

    def _deliver_liveliness(self, event: LivelinessEvent) -> None:
        for sub in tuple(self._liveliness_subscriptions):
            if kx.matches(sub.keyexpr, event.key):
                sub.deliver(event)

    def _forget(self, inbox: Subscription) -> None:
        if inbox in self._subscriptions:
            self._subscriptions.remove(inbox)

    def _forget_liveliness(self, inbox: LivelinessSubscription) -> None:
        if inbox in self._liveliness_subscriptions:
            self._liveliness_subscriptions.remove(inbox)

    def _drop_token(self, token: MemoryToken) -> None:
        if token in self._tokens:
            self._tokens.remove(token)
            self._bus._token_down(token.key)
