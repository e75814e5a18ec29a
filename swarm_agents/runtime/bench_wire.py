"""``swarm bench wire``: encode and decode cost of the hot protocol messages, fast path against full checks.

A paper48 robot sends one ADMM message per round (own value, copies and duals for ~6 partners) and one tree
message per flooding round (up to the whole swarm's records); every process decodes the messages of its
robots' neighbours. Measured in one run, medians of repeated batches: encode (runtime conversion + msgpack)
and decode (msgpack + validation + conversion to the core's types) with the one-pass fast paths, and decode
through the full field checks alone (fast paths switched off), with the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from swarm_agents.core.admm import AdmmPacket
from swarm_agents.core.dmst import NodeRecord, TreeRound
from transport import codec
from transport import messages as wire

from . import benches
from . import wire as conv


def _median_us(fn: Callable[[], object], batch: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(batch):
            fn()
        times.append((time.perf_counter() - t0) / batch * 1e6)
    return statistics.median(times)


def _samples(seed: int = 0) -> dict[str, tuple[Callable[[], bytes], type[wire.Message], Callable[[Any], object]]]:
    rng = np.random.default_rng(seed)
    partners = [1, 2, 4, 7, 9, 11]
    admm = AdmmPacket(sender=3, round=5, iteration=5, phase="exchange", own=rng.normal(size=2),
                      copies={j: rng.normal(size=2) for j in partners}, streak=0, done=False,
                      duals={j: rng.normal(size=2) for j in partners})
    records = tuple(NodeRecord(r, r % 4, tuple(int(j) for j in rng.choice(48, 6, replace=False) if j != r),
                               ()) for r in range(48))
    records = tuple(NodeRecord(r.node, r.group, r.nbrs, tuple(float(w) for w in rng.normal(size=len(r.nbrs))))
                    for r in records)
    tree = TreeRound(sender=3, round=2, records=records, have=tuple(range(48)), complete=False, adopted=((1, 3),))
    return {
        "admm (6 partners)": (lambda: codec.encode(conv.admm_to_wire(10, admm)), wire.AdmmMsg, conv.admm_from_wire),
        "tree (48 records)": (lambda: codec.encode(conv.tree_to_wire(10, tree)), wire.TreeMsg, conv.tree_from_wire),
    }


def bench_wire(batch: int = 400, repeats: int = 7) -> str:
    lines = ["| message | bytes | encode us | decode us (fast path) | decode us (full checks) | full / fast |",
             "|---|---|---|---|---|---|"]
    for name, (encode, cls, to_core) in _samples().items():
        payload = encode()
        enc = _median_us(encode, batch, repeats)
        fast = _median_us(lambda: to_core(codec.decode(payload, cls, key_rid=3)), batch, repeats)  # noqa: B023
        with wire.full_checks_only():
            full = _median_us(lambda: to_core(codec.decode(payload, cls, key_rid=3)), batch, repeats)  # noqa: B023
        lines.append(f"| {name} | {len(payload)} | {enc:.1f} | {fast:.1f} | {full:.1f} | {full / fast:.1f}x |")
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``swarm bench wire [--quick]``."""
    benches.add_quick_bench(sub, "wire", __doc__, lambda quick: bench_wire(batch=100 if quick else 400))
