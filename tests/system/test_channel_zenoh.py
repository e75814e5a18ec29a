"""The channel over real Zenoh: one AgentHost with four local robots and a fault plan, fed a radio and beacons
by a second Zenoh session (loopback endpoints, multicast scouting off) in this test process.

The host's robots are never started, so it takes radios of steps 0..2 only: the sender's beacon of one step
is published many times, each copy numbered in its payload (``x_hat[0]``); every copy gets its own draw per
receiver. What reached whom is read from what the host handed to its robots (``host._pending``, filled by the
channel's ``deliver``); the host's loop (``run``) is not started: the test routes what the host's
subscription pumps put into its inbox, so nothing but the channel decides. Expected values: per receiver a drop
rate p, and a copy reaching some but not all of the n = 4 in-range robots with probability
1 - p^n - (1 - p)^n (independent draws per receiver), within binomial tolerances; and the same decisions as
an in-memory channel with the same seed (faults do not depend on the transport).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections import defaultdict

import numpy as np
import pytest
from scipy.stats import binom

from swarm_agents.core.agent import BeaconIn
from swarm_agents.runtime.channel import Channel
from swarm_agents.runtime.host import AgentHost
from swarm_agents.runtime.launcher import free_port
from swarm_agents.runtime.run import RunOptions, load, make_cores
from transport import codec, keyexpr
from transport import messages as wire
from transport.base import QoS
from transport.fault import FaultPlan
from transport.zenoh_transport import ZenohSettings, ZenohTransport

pytestmark = pytest.mark.system

P_DROP = 0.3
SEED = 5
LOCAL = (0, 1, 2, 3)
SENDER = 5  # linked to every local robot
STRANGER = 6  # linked to no one: its beacons only open the route
ALIVE = tuple(range(8))
LINKS = tuple((r, SENDER) for r in LOCAL)
STEP = 1  # the host takes radios up to 2 steps ahead of its robots (here: not started, so steps 0..2)
N_BEACONS = 3000  # copies of SENDER's beacon of STEP, numbered in x_hat[0]: one draw per copy and robot
Z = 4.5
TIMEOUT_S = 20.0


def within_binomial(k: int, trials: int, p: float) -> bool:
    return abs(k - float(binom.mean(trials, p))) <= Z * max(float(binom.std(trials, p)), 1.0)


def beacon(rid: int, step: int, number: int = 0) -> bytes:
    return codec.encode(wire.Beacon(rid=rid, step=step, x_hat=np.array([float(number), 0.0]), cov=np.eye(2),
                                    u_nom=np.zeros(2), group=0, tree_edges=()))


def radio(step: int, links: tuple[tuple[int, int], ...] = LINKS) -> bytes:
    return codec.encode(wire.Radio(step=step, alive=ALIVE, links=links))


@pytest.mark.asyncio
async def test_per_receiver_drops_over_zenoh(endpoint: str) -> None:
    ns = keyexpr.fresh_namespace()
    here = await ZenohTransport.open(ZenohSettings(listen=(endpoint,), lease_ms=1000))
    there = await ZenohTransport.open(ZenohSettings(listen=(f"tcp/127.0.0.1:{free_port()}",), connect=(endpoint,),
                                                    lease_ms=1000))
    cores = make_cores(load(RunOptions(scenario="small8", steps=3)), list(LOCAL))
    host = AgentHost(cores, here, ns, watch_liveliness=False, faults=FaultPlan(drop=P_DROP), seed=SEED)
    routed: dict[str, int] = defaultdict(int)

    async def route() -> None:  # what AgentHost.run does with its inbox, minus the cores
        while True:
            kind, sample = await host._inbox.get()
            if kind:
                host._route(kind, sample)
                routed[kind] += 1

    router = None
    try:
        assert await here.wait_for_peers(1, TIMEOUT_S) and await there.wait_for_peers(1, TIMEOUT_S)
        await host.start()
        router = asyncio.create_task(route())
        loop = asyncio.get_running_loop()
        deadline = loop.time() + TIMEOUT_S  # for the whole exchange (it takes about a second)
        # open the routes: the radio of step 0 (repeats are ignored) and beacons nobody is linked to
        while not (host.channel.radio_known(0) and routed["beacon"] > 0):
            assert loop.time() < deadline, "no route from the second session to the host"
            await there.publish(keyexpr.radio(ns), radio(0, ()), QoS.PROTOCOL)
            await there.publish(keyexpr.beacon(ns, STRANGER), beacon(STRANGER, 0), QoS.PROTOCOL)
            await asyncio.sleep(0.05)
        assert host._pending == [] and host.channel.stats.offered == 0
        warmup = routed["beacon"]

        await there.publish(keyexpr.radio(ns), radio(STEP), QoS.PROTOCOL)
        for n in range(N_BEACONS):
            await there.publish(keyexpr.beacon(ns, SENDER), beacon(SENDER, STEP, n), QoS.PROTOCOL)
            if n % 100 == 99:
                await asyncio.sleep(0)  # let the host's pumps run meanwhile
        while routed["beacon"] - warmup < N_BEACONS or not host.channel.radio_known(STEP):
            assert loop.time() < deadline, f"only {routed['beacon'] - warmup} of {N_BEACONS} beacons arrived"
            await asyncio.sleep(0.005)
    finally:
        if router is not None:
            router.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await router
        await host.close()
        await asyncio.gather(here.close(), there.close())

    assert host.drops.total == 0, host.drops.counts()
    reached: dict[int, set[int]] = defaultdict(set)  # copy number -> local robots it reached
    for rid, ev in host._pending:
        assert isinstance(ev, BeaconIn) and ev.sender == SENDER and ev.step == STEP, ev
        n = int(ev.x_hat[0])
        assert rid not in reached[n], f"robot {rid} got copy {n} twice"
        reached[n].add(rid)
    assert set(reached) <= set(range(N_BEACONS))
    stats = host.channel.stats
    assert stats.offered == len(LOCAL) * N_BEACONS, "every copy is offered to each of the 4 robots"
    for r in LOCAL:
        dropped = N_BEACONS - sum(r in reached[n] for n in range(N_BEACONS))
        assert stats.by_receiver_offered[r] == N_BEACONS
        assert stats.by_receiver_dropped[r] == dropped
        assert within_binomial(dropped, N_BEACONS, P_DROP), f"robot {r}: {dropped} of {N_BEACONS} dropped"
    n_in, p = len(LOCAL), P_DROP
    partial = sum(0 < len(reached[n]) < n_in for n in range(N_BEACONS))
    q = 1.0 - p**n_in - (1.0 - p) ** n_in
    assert within_binomial(partial, N_BEACONS, q), f"{partial} of {N_BEACONS} partial, expected ~{q * N_BEACONS:.0f}"

    # the same seed decides the same in memory: the transport does not enter the draws (Zenoh keeps one
    # publisher's order on one key, so copy n over Zenoh is copy n here)
    mem: dict[int, set[int]] = defaultdict(set)

    def deliver(r: int, ev: object) -> None:
        assert isinstance(ev, int)
        mem[ev].add(r)

    ch = Channel(FaultPlan(drop=P_DROP), SEED, deliver, use_radio=True, close_rounds=True, beacon_copies=2)
    ch.on_radio(STEP, ALIVE, LINKS)
    for n in range(N_BEACONS):
        ch.offer("beacon", SENDER, STEP, 0, n, frozenset(LOCAL))
    assert {n: v for n, v in reached.items() if v} == {n: v for n, v in mem.items() if v}
