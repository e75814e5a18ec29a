"""Run-time fault control over ``<ns>/ctl/faults`` (docs/wire.md, "Run control").

Agents follow the topic: every valid ``Control(kind="faults")`` replaces the plan of their fault layer
(the agent host's channel, :mod:`swarm_agents.runtime.channel`) for the copies they receive from then on;
an invalid one is counted, logged once per reason and ignored. ``swarm faults`` publishes a plan into a
running swarm (the plan replaces the one in force; ``--clear`` switches faults off). Zenoh gives no
acknowledgement, so the plan is sent a few times (it is idempotent) once the session is connected.

Kept out: the fault decisions themselves (``transport.fault``); process faults (the launcher).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from typing import Protocol

from transport import codec, keyexpr
from transport import messages as wire
from transport.base import QoS, Subscription, SubscriptionClosed, Transport
from transport.droplog import DropLog
from transport.fault import FaultPlan

from .node import NetOptions, open_zenoh

log = logging.getLogger("swarm.ctl")
FAULTS = "faults"
"""``<ns>/ctl/faults``: the fault plan of the agents' fault layer."""


class _PlanTarget(Protocol):
    def set_plan(self, plan: FaultPlan) -> None: ...


async def follow_faults(sub: Subscription, target: _PlanTarget, drops: DropLog) -> None:
    """Apply every valid fault plan published on ``sub`` to ``target`` until the subscription closes."""
    with contextlib.suppress(SubscriptionClosed):
        async for sample in sub:
            try:
                msg = codec.decode(sample.payload, wire.Control)
            except codec.DecodeError as exc:
                drops.drop(sample.key, exc.reason, str(exc))
                continue
            if msg.kind != FAULTS:
                drops.drop(sample.key, "unexpected_type", f"control kind {msg.kind!r} on the faults topic")
                continue
            try:
                plan = FaultPlan.from_body(msg.body)
            except ValueError as exc:
                drops.drop(sample.key, "bad_fault_plan", str(exc))
                continue
            target.set_plan(plan)
            log.warning("fault plan changed at run time: %s", _describe(plan))


def _describe(plan: FaultPlan) -> str:
    if plan.is_noop:
        return "no faults"
    body = plan.to_body()
    return ", ".join(f"{k}={v}" for k, v in body.items() if v not in (0.0, ()) and k != "reorder_ms")


async def send_faults(t: Transport, ns: str, plan: FaultPlan, repeats: int = 3, interval_s: float = 0.3) -> None:
    """Publish ``plan`` on ``<ns>/ctl/faults`` ``repeats`` times, ``interval_s`` apart."""
    payload = codec.encode(wire.Control(kind=FAULTS, body=plan.to_body()))
    for k in range(repeats):
        if k:
            await asyncio.sleep(interval_s)
        await t.publish(keyexpr.ctl(ns, FAULTS), payload, QoS.CONTROL)


async def run_faults_command(net: NetOptions, ns: str, plan: FaultPlan) -> int:
    """``swarm faults``: send ``plan`` into the swarm in namespace ``ns``."""
    zt = await open_zenoh(net)
    try:
        await asyncio.sleep(0.5)  # let the subscriptions' interest reach this session
        await send_faults(zt, ns, plan)
        print(f"swarm faults: sent to {ns}: {_describe(plan)}", file=sys.stderr, flush=True)
        return 0
    finally:
        await zt.close()
