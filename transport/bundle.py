"""Bundles: the peer messages one process publishes in one turn of its event loop, sent as one publication.

Why. With several robots in one process (``swarm run --agents-per-process P``) every message round makes the
process publish P messages and receive every other process's. Each Zenoh ``put`` and each received sample
costs a hand-off of the GIL between the loop thread and Zenoh's threads; with four busy processes on two
cores a ``put`` took ~300 us of wall time (cProfile of an agent process, ``SWARM_PROFILE_DIR``). A bundle makes
that one hand-off per process and loop turn instead of one per message.

Wire. ``<ns>/bundle/<ids>`` (:func:`keyexpr.bundle`) carries a msgpack array of ``[key, payload]`` pairs in
publish order. ``<ids>`` names the robots the publishing process hosts. A receiver accepts a pair only if its
key is the ``beacon``, ``tree`` or ``admm`` key of one of those robots in the same namespace, so a Zenoh ACL
that lets a process publish on ``<ns>/bundle/<its ids>`` alone still keeps it from speaking for other robots.
Each accepted pair is delivered to the local subscriptions whose key expression matches its key, exactly as
if it had been published on that key: the layers above (fault injection, decoding, validation, routing) see
individual messages and cannot tell the difference. A bundle that is not a msgpack array of pairs, a pair
that is not ``[str, bytes]`` and a pair on a foreign key are counted in :attr:`drops` and logged once; the rest
of the bundle is still delivered.

Sending. Only ``QoS.PROTOCOL`` publications on the process's own peer keys are bundled (commands, telemetry
and everything else go straight through), and only with ``send=True``: the runtime turns it on for processes
that host more than one robot. A bundle goes out from a task that runs once the publishing code yields to the
loop, so a burst of publications becomes one bundle; ``close`` sends what is pending first. Receiving is
always on, so packed and single-robot processes interoperate. A plain Zenoh session subscribed to
``<ns>/agent/*/admm`` does not see bundled traffic: subscribe to ``<ns>/bundle/*`` too and unpack it, or run the
agents with ``--no-bundle``.

Kept out: the message format of the pairs (:mod:`codec`), faults (:mod:`fault`, which wraps this layer).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Final

import msgpack

from transport import keyexpr as kx
from transport.base import LivelinessSubscription, QoS, Sample, Subscription, Token, Transport, TransportStats
from transport.codec import DEFAULT_MAX_BYTES
from transport.droplog import DropLog

__all__ = ["MAX_BUNDLE_BYTES", "BundleStats", "BundlingTransport"]

MAX_BUNDLE_BYTES: Final = 4 * DEFAULT_MAX_BYTES
"""A received bundle above this size is dropped whole (``bundle_too_large``); a sender splits before it."""
_MAX_PAIRS: Final = 65_536
_CACHE_CAP: Final = 4096  # distinct keys remembered by the key caches (bounded against a key-spraying peer)


@dataclass
class BundleStats:
    """Counters of one bundling layer (loop thread only)."""

    bundles_sent: int = 0
    messages_bundled: int = 0
    bundles_received: int = 0
    messages_unbundled: int = 0


class BundlingTransport:
    """A ``Transport`` that bundles this process's peer publications and unpacks received bundles.

    ``ids``: the robots this process hosts (they name its bundle key and are the only senders it bundles
    for). ``drops``: where bad bundles are counted (settable later, e.g. to the host's ``DropLog``). The
    layer owns ``inner``: ``close`` closes it.
    """

    def __init__(self, inner: Transport, ns: str, ids: Iterable[int], *, send: bool = True,
                 drops: DropLog | None = None) -> None:
        self._inner = inner
        self._ns = kx.validate_namespace(ns)
        self._ids = frozenset(int(r) for r in ids)
        self._key = kx.bundle(ns, self._ids)
        self._send = send
        self.drops = drops if drops is not None else DropLog(f"bundles{sorted(self._ids)[:3]}")
        self.bundle_stats = BundleStats()
        self._out: list[tuple[str, bytes]] = []
        self._out_bytes = 0
        self._flusher: asyncio.Task[None] | None = None
        self._subs: list[Subscription] = []
        self._routes: dict[str, tuple[Subscription, ...]] = {}
        self._peer_rid: dict[str, int | None] = {}
        self._bundle_ids: dict[str, frozenset[int] | None] = {}
        self._bundle_sub: Subscription | None = None
        self._pump: asyncio.Task[None] | None = None

    @property
    def inner(self) -> Transport:
        """The wrapped transport."""
        return self._inner

    @property
    def key(self) -> str:
        """This process's bundle key."""
        return self._key

    @property
    def sending(self) -> bool:
        """Whether this layer bundles its publications (receiving is always on)."""
        return self._send

    @property
    def stats(self) -> TransportStats:
        """The inner transport's counters (one bundle is one message there)."""
        return self._inner.stats

    @property
    def closed(self) -> bool:
        return self._inner.closed

    # ------------------------------------------------------------------------------------------ sending
    def _bundles(self, key: str, qos: QoS) -> bool:
        if not self._send or qos is not QoS.PROTOCOL:
            return False
        rid = self._rid_of(key)
        return rid is not None and rid in self._ids

    async def publish(self, key: str, payload: bytes, qos: QoS = QoS.PROTOCOL) -> None:
        """Queue an own peer message for this loop turn's bundle; publish anything else at once."""
        if not self._bundles(key, qos):
            await self._inner.publish(key, payload, qos)
            return
        kx.validate_key(key)
        if self._out_bytes + len(payload) > MAX_BUNDLE_BYTES - 1024:
            await self.flush()
        self._out.append((key, bytes(payload)))
        self._out_bytes += len(payload) + len(key) + 8
        if self._flusher is None:  # bare: a one-shot send at the end of this loop turn; close() cancels it
            self._flusher = asyncio.get_running_loop().create_task(self._flush_soon())

    async def _flush_soon(self) -> None:
        self._flusher = None
        await self.flush()

    async def flush(self) -> None:
        """Publish the pending bundle now (nothing if none is pending)."""
        if not self._out:
            return
        out, self._out, self._out_bytes = self._out, [], 0
        payload = msgpack.packb(out, use_bin_type=True)
        self.bundle_stats.bundles_sent += 1
        self.bundle_stats.messages_bundled += len(out)
        await self._inner.publish(self._key, payload, QoS.PROTOCOL)

    # ---------------------------------------------------------------------------------------- receiving
    async def subscribe(self, keyexpr: str) -> Subscription:
        """The inner subscription, which also gets the bundled messages whose keys it matches."""
        sub = await self._inner.subscribe(keyexpr)
        self._subs.append(sub)
        self._routes.clear()
        if self._bundle_sub is None:
            self._bundle_sub = await self._inner.subscribe(kx.all_bundles(self._ns))
            # bare: the unbundling pump lives as long as the transport (close() cancels and awaits it)
            self._pump = asyncio.create_task(self._unbundle_all(self._bundle_sub), name=f"bundles:{self._ns}")
        return sub

    async def _unbundle_all(self, sub: Subscription) -> None:
        with contextlib.suppress(Exception):
            async for sample in sub:
                self.unbundle(sample)

    def unbundle(self, sample: Sample) -> None:
        """Deliver the accepted pairs of one received bundle to the matching subscriptions (loop thread)."""
        ids = self._ids_of(sample.key)
        if ids is None:
            self.drops.drop(sample.key, "bad_key", "not a bundle key of this namespace")
            return
        if len(sample.payload) > MAX_BUNDLE_BYTES:
            self.drops.drop(sample.key, "bundle_too_large", f"{len(sample.payload)} bytes")
            return
        try:
            pairs = msgpack.unpackb(sample.payload, raw=False, strict_map_key=True, max_array_len=_MAX_PAIRS,
                                    max_map_len=0, max_ext_len=0, max_str_len=4096,
                                    max_bin_len=DEFAULT_MAX_BYTES)
        except Exception as exc:  # msgpack raises many types on garbage: every one is a bad bundle
            self.drops.drop(sample.key, "bad_bundle", f"not msgpack: {type(exc).__name__}")
            return
        if not isinstance(pairs, list):
            self.drops.drop(sample.key, "bad_bundle", f"not an array: {type(pairs).__name__}")
            return
        self.bundle_stats.bundles_received += 1
        for pair in pairs:
            if not (isinstance(pair, list) and len(pair) == 2 and isinstance(pair[0], str)
                    and isinstance(pair[1], bytes)):
                self.drops.drop(sample.key, "bad_bundle", "an entry is not [key, payload]")
                continue
            key, payload = pair
            rid = self._rid_of(key)
            if rid is None or rid not in ids:
                self.drops.drop(sample.key, "foreign_key", f"{key[:120]!r} is not a peer key of robots it names")
                continue
            self.bundle_stats.messages_unbundled += 1
            for inbox in self._routes_of(key):
                inbox.deliver(Sample(key, payload))

    def _rid_of(self, key: str) -> int | None:
        """The sender of a beacon/tree/admm key of this namespace, else None (cached)."""
        if key in self._peer_rid:
            return self._peer_rid[key]
        rid = kx.sender_rid(key) if key.startswith(self._ns + "/agent/") and kx.is_agent_to_agent(key) else None
        if rid is not None and key != f"{self._ns}/agent/{rid}/{key.rsplit('/', 1)[-1]}":
            rid = None  # a longer namespace in front
        if len(self._peer_rid) < _CACHE_CAP:
            self._peer_rid[key] = rid
        return rid

    def _ids_of(self, key: str) -> frozenset[int] | None:
        if key in self._bundle_ids:
            return self._bundle_ids[key]
        ids = kx.bundle_ids(key, self._ns)
        if len(self._bundle_ids) < _CACHE_CAP:
            self._bundle_ids[key] = ids
        return ids

    def _routes_of(self, key: str) -> tuple[Subscription, ...]:
        routes = self._routes.get(key)
        if routes is None or any(s.closed for s in routes):
            self._subs = [s for s in self._subs if not s.closed]
            routes = tuple(s for s in self._subs if kx.matches(s.keyexpr, key))
            if len(self._routes) >= _CACHE_CAP:
                self._routes.clear()
            self._routes[key] = routes
        return routes

    # --------------------------------------------------------------------------------------- the rest
    async def declare_token(self, key: str) -> Token:
        return await self._inner.declare_token(key)

    async def subscribe_liveliness(self, keyexpr: str, history: bool = True) -> LivelinessSubscription:
        return await self._inner.subscribe_liveliness(keyexpr, history)

    async def close(self) -> None:
        """Send the pending bundle, stop unpacking, close the inner transport (idempotent)."""
        if self._inner.closed:
            return
        if self._flusher is not None:
            self._flusher.cancel()
            self._flusher = None
        with contextlib.suppress(Exception):
            await self.flush()
        if self._bundle_sub is not None:
            self._bundle_sub.close()
        if self._pump is not None:
            self._pump.cancel()
            await asyncio.gather(self._pump, return_exceptions=True)
        await self._inner.close()
