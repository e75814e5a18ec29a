"""Key expressions of the wire contract (docs/wire.md, "Keys") and a pure matcher.

This is the only module that spells keys. Every key lives under a run namespace ``<ns>`` (for example
``swarm/run-1a2b3c4d``), so two runs on one machine never hear each other::

    <ns>/sim/obs/<rid>            <ns>/sim/radio  (simulation: the radio model, read by hosts' delivery layer)
    <ns>/agent/<rid>/beacon       <ns>/agent/<rid>/tree       <ns>/agent/<rid>/admm     <ns>/agent/<rid>/cmd
    <ns>/telemetry/step           <ns>/telemetry/agent/<rid>
    <ns>/alive/<rid>              <ns>/ctl/<what>
    <ns>/bundle/<ids>             (several agents' beacon/tree/admm messages in one publication: transport.bundle)

``matches(keyexpr, key)`` implements Zenoh's key-expression semantics for the two wildcards this project uses:
``*`` is exactly one chunk and ``**`` is zero or more chunks (chunks are the ``/``-separated parts). Sub-chunk
wildcards (``$*``) and verbatim chunks (``@``) are deliberately not supported: ``validate_keyexpr`` rejects them,
so the in-memory bus and Zenoh can never disagree on a key this project builds.
"""

from __future__ import annotations

import functools
import random
import re
import secrets
from collections.abc import Iterable
from typing import Final, Literal

__all__ = [
    "AGENT_KINDS",
    "SIM_KINDS",
    "Kind",
    "admm",
    "alive",
    "all_admm",
    "all_agent_telemetry",
    "all_agents",
    "all_alive",
    "all_beacons",
    "all_bundles",
    "all_cmds",
    "all_ctl",
    "all_obs",
    "all_telemetry",
    "all_trees",
    "beacon",
    "bundle",
    "bundle_ids",
    "cmd",
    "ctl",
    "everything",
    "fresh_namespace",
    "is_agent_to_agent",
    "is_concrete",
    "matches",
    "obs",
    "parse_rid",
    "radio",
    "sender_rid",
    "telemetry_agent",
    "telemetry_step",
    "tree",
    "validate_key",
    "validate_keyexpr",
    "validate_namespace",
]

Kind = Literal["obs", "beacon", "tree", "admm", "cmd", "telemetry_agent", "alive"]

AGENT_KINDS: Final = ("beacon", "tree", "admm", "cmd")
"""Kinds published by an agent on ``<ns>/agent/<rid>/<kind>``."""
SIM_KINDS: Final = ("obs",)
"""Kinds published by the sim on ``<ns>/sim/<kind>/<rid>``."""
_PEER_KINDS: Final = frozenset({"beacon", "tree", "admm"})
_AGENT_KIND_OF: Final[dict[str, Kind]] = {"beacon": "beacon", "tree": "tree", "admm": "admm", "cmd": "cmd"}

_CHUNK_RE: Final = re.compile(r"[A-Za-z0-9_.\-]+")
_NS_CHUNK_RE: Final = re.compile(r"[A-Za-z0-9_\-]+")
_RID_RE: Final = re.compile(r"0|[1-9][0-9]{0,18}")
_MAX_KEY_LEN: Final = 1024


# ---------------------------------------------------------------------------------------------- validation


def validate_namespace(ns: str) -> str:
    """Return ``ns`` if it is a valid run namespace, else raise ``ValueError``.

    A namespace is one or more ``/``-separated segments of ``[A-Za-z0-9_-]`` (no wildcards, no empty segment,
    no leading or trailing ``/``).
    """
    if not isinstance(ns, str) or not ns:
        raise ValueError("namespace must be a non-empty string")
    for chunk in ns.split("/"):
        if not _NS_CHUNK_RE.fullmatch(chunk):
            raise ValueError(f"invalid namespace {ns!r}: segments must be non-empty [A-Za-z0-9_-]")
    return ns


def validate_keyexpr(keyexpr: str) -> str:
    """Return ``keyexpr`` if it is a key expression this project supports, else raise ``ValueError``.

    Chunks are ``*``, ``**`` or non-empty ``[A-Za-z0-9_.-]`` strings; ``**/**`` is rejected (Zenoh does too).
    """
    if not isinstance(keyexpr, str) or not keyexpr:
        raise ValueError("key expression must be a non-empty string")
    if len(keyexpr) > _MAX_KEY_LEN:
        raise ValueError(f"key expression longer than {_MAX_KEY_LEN} characters")
    previous = ""
    for chunk in keyexpr.split("/"):
        if chunk not in ("*", "**") and not _CHUNK_RE.fullmatch(chunk):
            raise ValueError(f"invalid key expression {keyexpr!r}: bad chunk {chunk!r}")
        if chunk == "**" and previous == "**":
            raise ValueError(f"invalid key expression {keyexpr!r}: '**/**' is not canonical")
        previous = chunk
    return keyexpr


def is_concrete(keyexpr: str) -> bool:
    """True if ``keyexpr`` (assumed valid) names exactly one key: it has no wildcard chunk."""
    return all(chunk not in ("*", "**") for chunk in keyexpr.split("/"))


def validate_key(key: str) -> str:
    """Return ``key`` if it is a valid concrete key (no wildcards), else raise ``ValueError``."""
    validate_keyexpr(key)
    if not is_concrete(key):
        raise ValueError(f"{key!r} is a key expression with wildcards, a concrete key is needed here")
    return key


def _rid(rid: int) -> str:
    if isinstance(rid, bool) or not isinstance(rid, int) or rid < 0:
        raise ValueError(f"robot id must be an int >= 0, got {rid!r}")
    return str(rid)


# ---------------------------------------------------------------------------------------------- builders


def obs(ns: str, rid: int) -> str:
    """``<ns>/sim/obs/<rid>``: sim -> agent observation for step k."""
    return f"{validate_namespace(ns)}/sim/obs/{_rid(rid)}"


def radio(ns: str) -> str:
    """``<ns>/sim/radio``: sim -> the agent hosts' delivery layer, the radio model of step k (simulation only;
    it never reaches a robot's core)."""
    return f"{validate_namespace(ns)}/sim/radio"


def beacon(ns: str, rid: int) -> str:
    """``<ns>/agent/<rid>/beacon``: agent -> neighbours beacon."""
    return f"{validate_namespace(ns)}/agent/{_rid(rid)}/beacon"


def tree(ns: str, rid: int) -> str:
    """``<ns>/agent/<rid>/tree``: agent -> neighbours Dec-LCT records."""
    return f"{validate_namespace(ns)}/agent/{_rid(rid)}/tree"


def admm(ns: str, rid: int) -> str:
    """``<ns>/agent/<rid>/admm``: agent -> neighbours C-ADMM values."""
    return f"{validate_namespace(ns)}/agent/{_rid(rid)}/admm"


def cmd(ns: str, rid: int) -> str:
    """``<ns>/agent/<rid>/cmd``: agent -> sim command."""
    return f"{validate_namespace(ns)}/agent/{_rid(rid)}/cmd"


def telemetry_step(ns: str) -> str:
    """``<ns>/telemetry/step``: sim -> anyone, per-step truth and metrics."""
    return f"{validate_namespace(ns)}/telemetry/step"


def telemetry_agent(ns: str, rid: int) -> str:
    """``<ns>/telemetry/agent/<rid>``: agent -> anyone, diagnostics."""
    return f"{validate_namespace(ns)}/telemetry/agent/{_rid(rid)}"


def alive(ns: str, rid: int) -> str:
    """``<ns>/alive/<rid>``: the liveliness token of agent ``rid``."""
    return f"{validate_namespace(ns)}/alive/{_rid(rid)}"


def ctl(ns: str, what: str) -> str:
    """``<ns>/ctl/<what>``: run control (``start``, ``stop``, ``faults``); ``what`` may hold ``/``."""
    key = f"{validate_namespace(ns)}/ctl/{what}"
    validate_key(key)
    return key


def bundle(ns: str, ids: Iterable[int]) -> str:
    """``<ns>/bundle/<ids>``: the bundles of the process hosting robots ``ids`` (:mod:`transport.bundle`).

    ``<ids>`` is the sorted ids as ``.``-separated runs, a run of consecutive ids written ``first-last``:
    robots 0..11 give ``0-11``, robots 0, 1, 2, 3 and 8 give ``0-3.8``."""
    rids = sorted({int(_rid(r)) for r in ids})
    if not rids:
        raise ValueError("a bundle key needs at least one robot id")
    runs: list[str] = []
    start = prev = rids[0]
    for r in [*rids[1:], None]:
        if r is not None and r == prev + 1:
            prev = r
            continue
        runs.append(str(start) if start == prev else f"{start}-{prev}")
        if r is not None:
            start = prev = r
    return f"{validate_namespace(ns)}/bundle/{'.'.join(runs)}"


_MAX_BUNDLE_IDS: Final = 100_000


def bundle_ids(key: str, ns: str) -> frozenset[int] | None:
    """The robot ids a bundle key of namespace ``ns`` names, or None if ``key`` is not one (or names more than
    100000 robots)."""
    prefix = f"{ns}/bundle/"
    if not key.startswith(prefix):
        return None
    out: set[int] = set()
    for run in key[len(prefix):].split("."):
        first, sep, last = run.partition("-")
        if not _RID_RE.fullmatch(first) or (sep and not _RID_RE.fullmatch(last)):
            return None
        lo, hi = int(first), int(last) if sep else int(first)
        if hi < lo or len(out) + hi - lo + 1 > _MAX_BUNDLE_IDS:
            return None
        out.update(range(lo, hi + 1))
    return frozenset(out)


# ---------------------------------------------------------------------------------------------- wildcards


def all_obs(ns: str) -> str:
    """``<ns>/sim/obs/*``."""
    return f"{validate_namespace(ns)}/sim/obs/*"


def all_beacons(ns: str) -> str:
    """``<ns>/agent/*/beacon``."""
    return f"{validate_namespace(ns)}/agent/*/beacon"


def all_trees(ns: str) -> str:
    """``<ns>/agent/*/tree``."""
    return f"{validate_namespace(ns)}/agent/*/tree"


def all_admm(ns: str) -> str:
    """``<ns>/agent/*/admm``."""
    return f"{validate_namespace(ns)}/agent/*/admm"


def all_bundles(ns: str) -> str:
    """``<ns>/bundle/*``."""
    return f"{validate_namespace(ns)}/bundle/*"


def all_agents(ns: str) -> str:
    """``<ns>/agent/**``: everything every agent publishes."""
    return f"{validate_namespace(ns)}/agent/**"


def all_cmds(ns: str) -> str:
    """``<ns>/agent/*/cmd``."""
    return f"{validate_namespace(ns)}/agent/*/cmd"


def all_agent_telemetry(ns: str) -> str:
    """``<ns>/telemetry/agent/*``."""
    return f"{validate_namespace(ns)}/telemetry/agent/*"


def all_telemetry(ns: str) -> str:
    """``<ns>/telemetry/**``: step and agent telemetry (what a dashboard subscribes to)."""
    return f"{validate_namespace(ns)}/telemetry/**"


def all_alive(ns: str) -> str:
    """``<ns>/alive/*``: every agent's liveliness token."""
    return f"{validate_namespace(ns)}/alive/*"


def all_ctl(ns: str) -> str:
    """``<ns>/ctl/**``: every run-control key."""
    return f"{validate_namespace(ns)}/ctl/**"


def everything(ns: str) -> str:
    """``<ns>/**``: every key of the run."""
    return f"{validate_namespace(ns)}/**"


# ---------------------------------------------------------------------------------------------- parsing


def parse_rid(key: str, kind: Kind) -> int | None:
    """The robot id that ``key`` names as a ``kind`` key, or None if ``key`` is not such a key.

    ``parse_rid("swarm/run-1/agent/7/admm", "admm") == 7``; the namespace in front is not checked (any valid
    namespace is accepted). Ids are canonical decimals (no sign, no leading zero).
    """
    chunks = key.split("/")
    if len(chunks) < 4:
        return None
    if kind in AGENT_KINDS:
        tail, text = chunks[-3:], chunks[-2]
        shape_ok = tail[0] == "agent" and tail[2] == kind
    elif kind in SIM_KINDS:
        tail, text = chunks[-3:], chunks[-1]
        shape_ok = tail[0] == "sim" and tail[1] == kind
    elif kind == "telemetry_agent":
        tail, text = chunks[-3:], chunks[-1]
        shape_ok = tail[0] == "telemetry" and tail[1] == "agent"
    elif kind == "alive":
        tail, text = chunks[-2:], chunks[-1]
        shape_ok = tail[0] == "alive"
    else:
        raise ValueError(f"unknown key kind {kind!r}")
    ns_chunks = chunks[: len(chunks) - len(tail)]
    if not shape_ok or not ns_chunks or not _RID_RE.fullmatch(text):
        return None
    if not all(_NS_CHUNK_RE.fullmatch(c) for c in ns_chunks):
        return None
    return int(text)


def sender_rid(key: str) -> int | None:
    """The robot id of the agent that publishes on ``key`` (``<ns>/agent/<rid>/<kind>`` or
    ``<ns>/telemetry/agent/<rid>``), or None for keys no agent publishes on."""
    kind = _AGENT_KIND_OF.get(key.rsplit("/", 1)[-1])
    if kind is not None:
        return parse_rid(key, kind)
    return parse_rid(key, "telemetry_agent")


def is_agent_to_agent(key: str) -> bool:
    """True for peer-to-peer protocol traffic (beacon, tree, admm): what the fault layer perturbs."""
    kind = _AGENT_KIND_OF.get(key.rsplit("/", 1)[-1])
    return kind in _PEER_KINDS and kind is not None and parse_rid(key, kind) is not None


# ---------------------------------------------------------------------------------------------- matching


@functools.lru_cache(maxsize=65536)
def matches(keyexpr: str, key: str) -> bool:
    """True if the concrete ``key`` belongs to the set ``keyexpr`` denotes (Zenoh semantics).

    ``*`` matches exactly one chunk and ``**`` zero or more chunks; other chunks match themselves. Dynamic
    programming over (pattern chunk, key chunk), O(len(pattern) * len(key)).
    """
    pattern = keyexpr.split("/")
    chunks = key.split("/")
    n = len(chunks)
    # reach[j]: the first i pattern chunks can match the first j key chunks.
    reach = [True] + [False] * n
    for p in pattern:
        if p == "**":
            nxt = reach[:]
            for j in range(1, n + 1):
                nxt[j] = nxt[j] or nxt[j - 1]
        elif p == "*":
            nxt = [False, *reach[:-1]]
        else:
            nxt = [False, *(reach[j - 1] and chunks[j - 1] == p for j in range(1, n + 1))]
        reach = nxt
        if not any(reach):
            return False
    return reach[n]


# ---------------------------------------------------------------------------------------------- namespaces


def fresh_namespace(rng: random.Random | None = None, prefix: str = "swarm") -> str:
    """A new run namespace ``<prefix>/run-<8 hex digits>``.

    With ``rng`` the name is reproducible; without, it comes from ``secrets`` (fresh per call).
    """
    validate_namespace(prefix)
    bits = rng.getrandbits(32) if rng is not None else int.from_bytes(secrets.token_bytes(4), "big")
    return f"{prefix}/run-{bits:08x}"
