"""The sim process (``swarm sim``): the sim server on a Zenoh session, writing the whole run directory.

It waits until every robot's liveliness token is up (``<ns>/alive/<rid>``; a timeout names the missing
ids), writes ``run.json`` (what an outside session needs to join: namespace, endpoints, robot ids, ...),
runs :class:`sim_server.server.SimServer` (lockstep, or ``--realtime HZ``), records every step into
``metrics.csv`` and ``recording.mcap`` as it goes, publishes ``<ns>/ctl/stop`` at the end so the agents
exit, and writes ``summary.json`` with :func:`run.finish` (this is the process that holds the step
records). The liveliness subscription that waited for the robots stays open for the whole run: the server
freezes a robot whose token goes away and unfreezes it when the token comes back (a restarted
``swarm agent``); ``summary.json`` lists those events under ``robot_events``. The launcher's ``--kill``
reaches the sim as ``scheduled_deaths`` in ``--run-info``: the sim holds that step until the robot's token
is gone (:meth:`SimServer.kill_at`), so the kill lands between two steps. Agents report their message
counters in their commands' diagnostics (see :mod:`host`), so the
summary accounts for a swarm spread over processes and machines.

Kept out: starting the other processes (:mod:`launcher`); the step itself (``SimServer``).
"""

from __future__ import annotations

import asyncio
import os
import sys
import time
from collections.abc import Iterable
from typing import Any

from sim_server.recording import McapRecorder, scenario_meta
from sim_server.rundir import RunDirWriter
from sim_server.server import SimServer, StepRecord
from transport import codec, keyexpr
from transport import messages as wire
from transport.base import LivelinessSubscription, QoS, Transport

from .agent_node import STOP
from .host import DROP_DIAG_PREFIX
from .node import NetOptions, format_ids, open_zenoh
from .progress import Progress
from .run import Prepared, RunError, RunOptions, finish, prepare, sim_settings


async def wait_for_agents(t: Transport, ns: str, ids: Iterable[int], timeout_s: float, quiet: bool = False,
                          sub: LivelinessSubscription | None = None, alive: set[int] | None = None) -> float:
    """Wait until the liveliness token of every robot in ``ids`` is up; return the seconds it took.

    Raises ``RunError`` naming the missing robots after ``timeout_s``. ``sub``: an open liveliness subscription
    on ``keyexpr.all_alive(ns)`` (with history) to read, left open (default: one opened and closed here);
    ``alive``: filled with the robots whose token is up.
    """
    want = set(ids)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    deadline = t0 + timeout_s
    alive = set() if alive is None else alive
    last_report = t0
    own = sub is None
    if sub is None:
        sub = await t.subscribe_liveliness(keyexpr.all_alive(ns), history=True)
    try:
        while not want <= alive:
            now = loop.time()
            if now >= deadline:
                missing = format_ids(sorted(want - alive))
                raise RunError(f"robots {missing} did not come up within {timeout_s:g} s (no liveliness token in "
                               f"{ns}): start `swarm agent --ids {missing} --namespace {ns}` with --connect to "
                               "this swarm, or raise --wait-agents-s")
            if not quiet and now - last_report >= 5.0:
                last_report = now
                print(f"swarm sim: waiting for robots: {len(want & alive)}/{len(want)} up", file=sys.stderr,
                      flush=True)
            try:
                ev = await asyncio.wait_for(sub.get(), min(deadline - now, 1.0))
            except TimeoutError:
                continue
            rid = keyexpr.parse_rid(ev.key, "alive")
            if rid is None:
                continue
            if ev.alive:
                alive.add(rid)
            else:
                alive.discard(rid)
    finally:
        if own:
            sub.close()
    return loop.time() - t0


def agent_memory(records: list[StepRecord]) -> dict[str, float | None]:
    """The largest peak RSS and private RSS (MB) any agent process reported (None if none did)."""
    peak = [float(d["host_peak_rss_mb"]) for r in records for d in r.diags.values() if "host_peak_rss_mb" in d]
    anon = [float(d["host_rss_anon_mb"]) for r in records for d in r.diags.values() if "host_rss_anon_mb" in d]
    return {"agent_peak_rss_mb": max(peak, default=None), "agent_rss_anon_mb": max(anon, default=None)}


def agent_counters(records: list[StepRecord]) -> dict[str, int]:
    """Sum the agents' cumulative counters (the latest value each robot reported in its command diag):
    ``host_published``, ``host_bad_dropped``, ``host_fault_dropped`` (always present) and every per-reason
    drop counter ``host_drop_<reason>`` some agent reported."""
    latest: dict[str, dict[int, float]] = {"host_published": {}, "host_bad_dropped": {}, "host_fault_dropped": {}}
    for r in records:
        for rid, d in r.diags.items():
            for key, value in d.items():
                per_robot = latest.get(key)
                if per_robot is None:
                    if not key.startswith(DROP_DIAG_PREFIX):
                        continue
                    per_robot = latest[key] = {}
                per_robot[rid] = max(per_robot.get(rid, 0.0), float(value))
    return {k: int(sum(v.values())) for k, v in latest.items()}


async def run_sim_node(opts: RunOptions, net: NetOptions, ns: str, wait_agents_s: float = 120.0,
                       run_info: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the sim process of one run; returns the summary (also written to summary.json)."""
    p = prepare(opts)
    zt = await open_zenoh(net)
    try:
        ids = range(len(p.groups))
        alive_sub = await zt.subscribe_liveliness(keyexpr.all_alive(ns), history=True)
        up: set[int] = set()
        up_s = await wait_for_agents(zt, ns, ids, wait_agents_s, quiet=not opts.progress, sub=alive_sub, alive=up)
        if opts.progress:
            print(f"swarm sim: all {len(p.groups)} robots up after {up_s:.1f} s; running {p.steps} steps",
                  file=sys.stderr, flush=True)
        return await _run(p, zt, net, ns, up_s, run_info or {}, alive_sub, up)
    finally:
        await zt.close()


async def _run(p: Prepared, zt: Transport, net: NetOptions, ns: str, up_s: float,
               run_info: dict[str, Any], alive_sub: LivelinessSubscription, up: set[int]) -> dict[str, Any]:
    opts = p.opts
    writer = RunDirWriter(p.out)
    recorder = McapRecorder(p.out / "recording.mcap", scenario_meta(p.scenario, opts.seed, opts.method))
    progress = Progress(p.steps, f"{p.scenario.name} {opts.method} (zenoh)", enabled=opts.progress)
    endpoints = list(dict.fromkeys(net.connect + net.listen))
    writer.write_run_json({"namespace": ns, "transport": "zenoh", "endpoints": endpoints,
                           "robot_ids": list(range(len(p.groups))), "scenario": p.scenario.name,
                           "method": opts.method, "seed": opts.seed, "wire_version": wire.Message.VERSION,
                           "steps": p.steps,
                           "realtime_hz": opts.realtime_hz, "sim_pid": os.getpid(), **run_info})

    def on_step(rec: StepRecord) -> None:
        recorder.write_step(rec, rec.telemetry)
        progress.update(rec)

    sim = SimServer(p.scenario, opts.seed, zt, ns, sim_settings(p), writer, on_step=on_step, alive_sub=alive_sub,
                    present=up)
    for rid, step in run_info.get("scheduled_deaths", []):  # the launcher's --kill: it kills the process then
        sim.kill_at(int(step), int(rid))
    t0 = time.perf_counter()
    try:
        records = await sim.run()
    finally:
        writer.close()
        recorder.close()
        progress.close()
        if not zt.closed:
            stop = wire.Control(kind=STOP, body={"steps": len(sim.stats.records)})
            await zt.publish(keyexpr.ctl(ns, STOP), codec.encode(stop), QoS.CONTROL)
    wall_s = time.perf_counter() - t0
    counters = agent_counters(records)
    stats = {
        "messages_sent": zt.stats.messages_sent + counters["host_published"],
        "messages_dropped_fault": counters["host_fault_dropped"],
        "bad_messages_dropped": sim.drops.total + counters["host_bad_dropped"],
        "sim_drops_by_reason": sim.drops.counts(),  # run.finish adds the agents' (host_drop_<reason>)
        "extra": {"swarm_up_s": up_s, "namespace": ns, **agent_memory(records), **run_info,
                  "robot_events": [e.as_dict() for e in sim.stats.robot_events],
                  "robots_lost_during_step": sim.stats.lost_during_step},
    }
    return finish(p, records, stats, "zenoh", wall_s)

