"""The robot-side processes: ``swarm agent`` (one or more AgentCores in an AgentHost) and ``swarm planner``
(the central planner for the centralised methods), each on its own Zenoh session.

Start-up order matters: every subscription (the host's data and liveliness subscriptions, and
``<ns>/ctl/stop``) is declared before the robots' liveliness tokens, so when the sim has seen a robot's token
it has also seen that robot's subscriptions (Zenoh sends declarations in order on a link) and its step-0
observation cannot be lost. The process serves until the sim publishes ``ctl/stop`` at the end of the run
(so that the last messages of the last step are flushed before the session closes), or until
``linger_s`` after its robots finished the run's steps if that message never comes.

Kept out: the step logic (:class:`AgentHost`, :class:`PlannerNode`, the pure core).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from collections.abc import Callable, Coroutine
from typing import Any

from sim_server.scenario import targets as scenario_targets
from swarm_agents.core.agent import AgentCore, AgentTiming
from transport import codec, keyexpr
from transport import messages as wire
from transport.base import Subscription, Token
from transport.bundle import BundlingTransport
from transport.tasks import task_scope

from .ctl import FAULTS, follow_faults
from .host import AgentHost, RobotIO
from .node import NetOptions, format_ids, open_zenoh
from .planner_node import PlannerNode
from .run import RunError, RunOptions, budget_ns, load, lockstep, make_cores

log = logging.getLogger("swarm_agents.agent_node")
STOP = "stop"


async def wait_for_stop(sub: Subscription) -> None:
    """Return when a valid ``ctl/stop`` Control message arrives (anything else on the key is ignored)."""
    while True:
        sample = await sub.get()
        with contextlib.suppress(codec.DecodeError):
            if codec.decode(sample.payload, wire.Control).kind == STOP:
                return


async def run_agent_node(opts: RunOptions, ids: tuple[int, ...], net: NetOptions, ns: str,
                         linger_s: float = 30.0, bundle: bool = True) -> int:
    """Serve robots ``ids`` of the run described by ``opts`` (``dec-lct``) until the sim stops the run.

    With ``bundle`` and more than one robot, the process's peer messages of one loop turn go out as one
    bundle (:mod:`transport.bundle`); bundles from other processes are unpacked either way."""
    p = load(opts)
    if not p.spec.decentralized:
        raise RunError(f"--method {opts.method} is centralised: run `swarm planner` instead of agents")
    n = len(p.groups)
    bad = [i for i in ids if i >= n]
    if not ids or bad:
        raise RunError(f"--ids: robots {bad or 'none'} do not exist (the scenario has robots 0-{n - 1})")
    zt = await open_zenoh(net)
    bundler = BundlingTransport(zt, ns, ids, send=bundle and len(ids) > 1)
    host: AgentHost | None = None
    try:
        stop_sub = await zt.subscribe(keyexpr.ctl(ns, STOP))
        faults_sub = await zt.subscribe(keyexpr.ctl(ns, FAULTS))
        # the channel applies the radio and the fault plan per receiver (one seed for the run: the same draws
        # as in memory, whichever process a robot is in); <ns>/ctl/faults changes its plan
        host = AgentHost(make_cores(p, list(ids)), bundler, ns, faults=p.faults, seed=opts.seed,
                         close_rounds=lockstep(p))
        bundler.drops = host.drops  # bad bundles count with the host's other bad input
        async with task_scope() as scope:  # the plan follower serves as long as the robots do
            scope.start(follow_faults(faults_sub, host.channel, host.drops), name="agent: fault plans")
            await host.start()  # subscriptions first, liveliness tokens last
            print(f"swarm agent: robots {format_ids(ids)} up in {ns} ({opts.scenario}, seed {opts.seed})",
                  file=sys.stderr, flush=True)
            await _serve_until_stop(host.run(), stop_sub, lambda: _all_done(host, p.steps), linger_s, host.stop)
        return 0
    finally:
        if host is not None:
            host.stop()
            await host.close()
        await bundler.close()  # what is still pending goes out, then the session closes
        b = bundler.bundle_stats
        print(f"swarm agent: robots {format_ids(ids)}: sent {b.messages_bundled} messages in {b.bundles_sent} bundles"
              f"{'' if bundler.sending else ' (bundling off)'}, unpacked {b.messages_unbundled} from "
              f"{b.bundles_received} bundles", file=sys.stderr, flush=True)


async def run_robot_node(opts: RunOptions, ids: tuple[int, ...], net: NetOptions, ns: str, pose_key: str,
                         cmd_key: str, slot_ms: float, steps: int | None = None) -> int:
    """Robots without the sim (docs/architecture.md, "Robots without the sim"): each robot's measurement comes
    from its own localization on ``pose_key`` (a ``pose`` message: step, x_hat, cov) and its command goes to
    its driver on ``cmd_key`` (keys may hold ``{id}``). Rounds close on a slot clock of ``slot_ms`` (or early,
    once every robot heard in the previous step answered); neighbours come from the beacons heard and the
    liveliness tokens seen; obstacles and task targets come from the scenario file. No radio model, no links,
    no telemetry. Serves until Ctrl-C / SIGTERM, ``<ns>/ctl/stop``, or ``steps`` steps done."""
    p = load(opts)
    if not p.spec.decentralized:
        raise RunError(f"--method {opts.method}: robots without the sim run dec-lct (the decentralised method)")
    if not slot_ms > 0:
        raise RunError(f"--slot-ms must be > 0, got {slot_ms}")
    n = len(p.groups)
    bad = [i for i in ids if i >= n]
    if not ids or bad:
        raise RunError(f"--ids: robots {bad or 'none'} do not exist (the scenario has robots 0-{n - 1})")
    if len(ids) > 1 and ("{id}" not in pose_key or "{id}" not in cmd_key):
        raise RunError("several robots in one process: put {id} in --pose-key and --cmd-key (e.g. robot/{id}/pose)")
    scenario = p.scenario

    def target(rid: int, step: int) -> Any:
        return scenario_targets(scenario, step)[rid]

    try:
        io = RobotIO(pose_key, cmd_key, target)
        for r in ids:
            io.pose_key(r), io.cmd_key(r)
    except ValueError as exc:
        raise RunError(f"--pose-key/--cmd-key: {exc}") from None
    timing = AgentTiming(round_timeout_ns=int(slot_ms * 1e6), early_close=True, step_budget_ns=budget_ns(opts))
    cores = [AgentCore(r, p.groups[r], n, p.cfg, p.opts.method, timing) for r in ids]
    zt = await open_zenoh(net)
    host: AgentHost | None = None
    try:
        stop_sub = await zt.subscribe(keyexpr.ctl(ns, STOP))
        host = AgentHost(cores, zt, ns, radio=False, close_rounds=False, faults=p.faults, seed=opts.seed,
                         robot_io=io)
        await host.start()
        print(f"swarm agent: robots {format_ids(ids)} up in {ns} without the sim (poses on "
              f"{io.pose_key(ids[0])}, commands on {io.cmd_key(ids[0])}, slot {slot_ms:g} ms)", file=sys.stderr,
              flush=True)
        await _serve_until_stop(host.run(steps), stop_sub, lambda: steps is not None and _all_done(host, steps),
                                0.0, host.stop)
        return 0
    finally:
        if host is not None:
            host.stop()
            await host.close()
        await zt.close()


def _all_done(host: AgentHost, steps: int) -> bool:
    return all(host.stats.steps_done.get(r, -1) >= steps - 1 for r in host.cores)


async def _serve_until_stop(work: Coroutine[Any, Any, None], stop_sub: Subscription, done: Callable[[], bool],
                            linger_s: float, stop_worker: Callable[[], None] | None = None) -> None:
    """Run ``work`` (the host's or planner's loop) until ``ctl/stop``; once ``done()`` (or the work returned),
    at most ``linger_s`` more. The work and the stop listener are one task scope: a failure of the work ends the
    serving with its exception.

    On the way out (also when cancelled) the work is asked to stop (``stop_worker``) before the scope cancels
    it: on Python 3.11 ``asyncio.wait_for`` can swallow a cancellation that races a result, and a host loop
    that swallowed it still returns, at its next turn, once told to stop.
    """
    async with task_scope() as scope:
        worker = scope.start(work, name="serve: worker")
        stopper = scope.start(wait_for_stop(stop_sub), name="serve: ctl/stop")
        try:
            while True:
                finished, _ = await asyncio.wait({worker, stopper}, timeout=0.5,
                                                 return_when=asyncio.FIRST_COMPLETED)
                if stopper in finished:
                    return
                if worker in finished or done():  # a failed worker has cancelled this block: its scope raises it
                    break
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.shield(stopper), linger_s)
            if not stopper.done():
                log.warning("no stop from the sim within %.0f s of the last step; exiting", linger_s)
        finally:
            if stop_worker is not None:
                stop_worker()


async def run_planner_node(opts: RunOptions, net: NetOptions, ns: str, linger_s: float = 30.0) -> int:
    """The central planner for a centralised method: every observation in, every command out."""
    p = load(opts)
    if p.spec.decentralized:
        raise RunError("--method dec-lct is decentralised: run `swarm agent` processes instead of the planner")
    zt = await open_zenoh(net)
    tokens: list[Token] = []
    try:
        stop_sub = await zt.subscribe(keyexpr.ctl(ns, STOP))
        planner = PlannerNode(p.cfg, opts.method, p.groups, zt, ns)
        await planner.start()
        tokens = [await zt.declare_token(keyexpr.alive(ns, r)) for r in range(len(p.groups))]
        print(f"swarm planner: {opts.method} for robots 0-{len(p.groups) - 1} up in {ns}", file=sys.stderr,
              flush=True)
        await _serve_until_stop(planner.run(p.steps), stop_sub, lambda: False, linger_s)
        return 0
    finally:
        for tok in tokens:
            tok.undeclare()
        await zt.close()
