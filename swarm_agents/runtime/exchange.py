"""The raw Zenoh exchange round, the yardstick of ``swarm bench runtime``.

N nodes with a fixed neighbour graph (the scenario's radio graph at step 0) are spread over P processes,
like the agents. Round r: every node publishes one message of ``payload_bytes`` on its beacon key (QoS
PROTOCOL, as the runtime), then waits until it has every neighbour's round-r message; then round r + 1.
Each process uses :class:`ZenohTransport` and an asyncio inbox like :class:`AgentHost`, and subscribes either
with one wildcard to every node (what the runtime does; the default of the bench) or to its nodes'
neighbours only (``selective``). What is left out is exactly the runtime's own work: decoding, the
algorithm, encoding.

Run as ``python -m swarm_agents.runtime.exchange ...`` (the bench starts the processes); each process prints
one JSON line: its node ids, the mean round time after ``warmup`` rounds, and its peak RSS.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import resource
import struct
import sys
import time
from collections import defaultdict

from transport import keyexpr
from transport.base import QoS, Sample, Subscription
from transport.tasks import task_scope

from .node import NetOptions, open_zenoh, parse_ids, run_main


async def run_exchange_node(ids: tuple[int, ...], graph: dict[int, list[int]], rounds: int, warmup: int,
                            ns: str, net: NetOptions, selective: bool, payload_bytes: int = 200) -> int:
    zt = await open_zenoh(net)
    inbox: asyncio.Queue[Sample] = asyncio.Queue()

    async def pump(sub: Subscription) -> None:
        with contextlib.suppress(Exception):
            while True:
                inbox.put_nowait(await sub.get())

    try:
        async with task_scope() as scope:  # the pumps serve until the node is killed
            senders = sorted({j for i in ids for j in graph[i]}) if selective else []
            keys = [keyexpr.beacon(ns, j) for j in senders] if selective else [keyexpr.all_beacons(ns)]
            for key in keys:
                scope.start(pump(await zt.subscribe(key)), name=f"exchange: {key}")
            alive = await zt.subscribe_liveliness(keyexpr.all_alive(ns), history=True)
            tokens = [await zt.declare_token(keyexpr.alive(ns, i)) for i in ids]
            up: set[int] = set()
            while len(up) < len(graph):
                ev = await alive.get()
                rid = keyexpr.parse_rid(ev.key, "alive")
                if rid is not None and ev.alive:
                    up.add(rid)
            got: dict[int, set[int]] = defaultdict(set)  # round -> senders heard
            pad = b"x" * max(0, payload_bytes - 8)
            t_start = 0.0
            received = 0
            for r in range(rounds):
                if r == warmup:
                    t_start = time.perf_counter()
                for i in ids:
                    await zt.publish(keyexpr.beacon(ns, i), struct.pack("<q", r) + pad, QoS.PROTOCOL)
                    got[r].add(i)  # own nodes count as heard
                while not all(j in got[r] for i in ids for j in graph[i]):
                    sample = await inbox.get()
                    received += 1
                    sender = keyexpr.parse_rid(sample.key, "beacon")
                    if sender is not None:
                        got[struct.unpack_from("<q", sample.payload)[0]].add(sender)
                got.pop(r - 1, None)
            elapsed = time.perf_counter() - t_start
            result = {"ids": list(ids), "rounds": rounds - warmup, "round_s": elapsed / max(1, rounds - warmup),
                      "received": received,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
            print(json.dumps(result), flush=True)
            await asyncio.Event().wait()  # keep serving (neighbours may still need our last message) until killed
            for tok in tokens:
                tok.undeclare()
            return 0
    finally:
        await zt.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m swarm_agents.runtime.exchange")
    ap.add_argument("--ids", required=True)
    ap.add_argument("--graph", required=True, help="JSON {node: [neighbours]}")
    ap.add_argument("--rounds", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--namespace", required=True)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--mode", choices=("peer", "client"), default="client")
    ap.add_argument("--selective", action="store_true")
    ap.add_argument("--payload-bytes", type=int, default=200)
    args = ap.parse_args(argv)
    graph = {int(k): [int(x) for x in v] for k, v in json.loads(args.graph).items()}
    net = NetOptions(mode=args.mode, listen=tuple(args.listen), connect=tuple(args.connect))
    return run_main(run_exchange_node(parse_ids(args.ids), graph, args.rounds, args.warmup, args.namespace, net,
                                      args.selective, args.payload_bytes), "exchange")


if __name__ == "__main__":
    sys.exit(main())
