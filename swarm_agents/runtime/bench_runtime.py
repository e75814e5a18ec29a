"""``swarm bench runtime``: steps per second of the Zenoh runtime against the raw Zenoh exchange round.

Measured in one run, on this machine: paper48 dec-lct (lockstep) with 48 single-agent processes, with the
48 agents packed in 4 processes (with and without bundles, :mod:`transport.bundle`), and over the in-memory
bus (one process, no transport); the per-step
breakdown from the agents' timing diagnostics (beacon, tree rounds, ADMM iterations, compute vs waiting,
median over steps of the swarm's slowest robot); the raw exchange round (:mod:`exchange`) among the same
number of processes with the same neighbour graph (paper48's radio graph at step 0), and the ratio of our
per-message-round time (the slowest robot's phase time / its message rounds) to it; the peak RSS of an agent
process. Steps are kept small so that the default bench stays under ~10 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim_server.radio import links, neighbors_of
from sim_server.recording import read_steps
from sim_server.scenario import initial_positions, load_scenario
from transport.keyexpr import fresh_namespace

from . import benches
from .launcher import LaunchOptions, Swarm, Topology, chunks, free_port, run_zenoh, wait_listening
from .node import format_ids
from .run import RunOptions, run_memory, step_rounds


@dataclass(frozen=True)
class Layout:
    label: str
    per_process: int | None  # None: in-memory bus
    steps: int
    bundle: bool = True


def radio_graph(scenario: str) -> dict[int, list[int]]:
    """The scenario's radio neighbours at step 0."""
    sc = load_scenario(scenario)
    nb = neighbors_of(links(initial_positions(sc), sc.radio.range_m), sc.n_robots)
    return {i: nb[i] for i in range(sc.n_robots)}


def raw_exchange(graph: dict[int, list[int]], per_process: int, rounds: int, topology: Topology = "router",
                 selective: bool = True, warmup: int = 20) -> dict[str, float]:
    """Mean raw exchange round (s) among ``ceil(N / per_process)`` processes, and their peak RSS (MB)."""
    ns = fresh_namespace(prefix="bench")
    entry = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory(prefix="swarm-bench-") as tmp:
        swarm = Swarm(LaunchOptions().python, Path(tmp), grace_s=2.0)
        try:
            if topology == "router":
                wait_listening(swarm.start("router", ["router", "--listen", entry]), entry)
                net = ["--mode", "client", "--connect", entry]
            else:
                net = ["--mode", "peer", "--listen", "tcp/127.0.0.1:0", "--connect", entry]
            graph_json = json.dumps(graph)
            procs = []
            for k, ids in enumerate(chunks(len(graph), per_process)):
                extra = ["--listen", entry] if topology == "peer" and k == 0 else []
                node_net = (["--mode", "peer", *extra] if extra else net)
                procs.append(swarm.start(f"exchange-{format_ids(ids)}", [
                    "--ids", format_ids(ids), "--graph", graph_json, "--rounds", str(rounds), "--warmup",
                    str(warmup), "--namespace", ns, *node_net, *(["--selective"] if selective else [])],
                    module="swarm_agents.runtime.exchange"))
            results = _collect(procs, timeout_s=300.0)
        finally:
            swarm.close()
    return {"round_s": statistics.median(r["round_s"] for r in results),
            "peak_rss_mb": max(r["peak_rss_mb"] for r in results)}


def _collect(procs: list[Any], timeout_s: float) -> list[dict[str, Any]]:
    deadline = time.monotonic() + timeout_s
    out: dict[str, dict[str, Any]] = {}
    while len(out) < len(procs):
        if time.monotonic() > deadline:
            raise RuntimeError(f"raw exchange: only {len(out)}/{len(procs)} processes finished")
        for c in procs:
            if c.name in out:
                continue
            if c.proc.poll() is not None:
                raise RuntimeError(f"raw exchange process {c.name} exited: {c.tail()}")
            for line in c.log.read_text().splitlines():
                if line.startswith("{"):
                    out[c.name] = json.loads(line)
        time.sleep(0.1)
    return list(out.values())


_PROCESS_KEYS = ("host_core_cpu_s", "host_decode_cpu_s", "host_encode_cpu_s", "host_busy_s")


def process_breakdown(run_dir: Path) -> dict[str, float]:
    """Per step, median over steps, of where robot 0's process spent its loop time (from its cumulative
    counters): CPU inside the cores, receiving (routing and decoding), encoding and publishing; and the loop's
    busy wall time."""
    per_step: dict[str, list[float]] = {k: [] for k in _PROCESS_KEYS}
    last: dict[str, float] | None = None
    for s in read_steps(run_dir):
        d = s["diags"].get(0, {})
        if not all(k in d for k in _PROCESS_KEYS):
            continue
        cur = {k: float(d[k]) for k in _PROCESS_KEYS}
        if last is not None:
            for k in _PROCESS_KEYS:
                per_step[k].append(cur[k] - last[k])
        last = cur
    return {k: statistics.median(v) if v else math.nan for k, v in per_step.items()}


def cpu_per_robot_round(run_dir: Path) -> float:
    """Median over steps of the agent processes' CPU per robot-round, in seconds: the growth of every process's
    ``host_cpu_s`` (its CPU time, all threads; carried by its lowest robot id) from one step to the next, summed
    over processes, divided by the message rounds all robots used in the later step. NaN without the counter."""
    ratios: list[float] = []
    last: dict[int, float] = {}
    for s in read_steps(run_dir):
        diags = s["diags"]
        cur = {rid: float(d["host_cpu_s"]) for rid, d in diags.items() if "host_cpu_s" in d}
        robot_rounds = sum(step_rounds(d) for d in diags.values())
        if cur and cur.keys() == last.keys() and robot_rounds > 0:
            ratios.append(sum(cur[k] - last[k] for k in cur) / robot_rounds)
        last = cur
    return statistics.median(ratios) if ratios else math.nan


def breakdown(run_dir: Path) -> dict[str, float]:
    """Median over steps of the slowest robot's phase times and message rounds, and of the whole swarm's time
    inside the algorithm (``compute_all``, the sum over robots), from the recording."""
    rows: dict[str, list[float]] = {k: [] for k in ("beacon", "tree", "admm", "compute", "wait", "rounds",
                                                      "per_round", "tree_rounds", "admm_rounds", "compute_all")}
    for s in read_steps(run_dir):
        diags = s["diags"]
        if not diags:
            continue
        slow = max(diags.values(), key=lambda d: float(d.get("t_beacon_s", 0)) + float(d.get("t_tree_s", 0))
                   + float(d.get("t_admm_s", 0)))
        phase = float(slow.get("t_beacon_s", 0)) + float(slow.get("t_tree_s", 0)) + float(slow.get("t_admm_s", 0))
        rounds = step_rounds(slow)
        rows["beacon"].append(float(slow.get("t_beacon_s", 0)))
        rows["tree"].append(float(slow.get("t_tree_s", 0)))
        rows["admm"].append(float(slow.get("t_admm_s", 0)))
        rows["compute"].append(float(slow.get("t_compute_s", 0)))
        rows["wait"].append(float(slow.get("t_wait_s", 0)))
        rows["rounds"].append(rounds)
        rows["tree_rounds"].append(float(slow.get("tree_rounds", 0)))
        rows["admm_rounds"].append(float(slow.get("admm_rounds", 0)))
        rows["per_round"].append(phase / rounds)
        rows["compute_all"].append(sum(float(d.get("t_compute_s", 0)) for d in diags.values()))
    return {k: statistics.median(v) if v else math.nan for k, v in rows.items()}


def bench_runtime(quick: bool = False, steps: int | None = None, rounds: int | None = None) -> str:
    steps = steps or (5 if quick else 20)
    rounds = rounds or (60 if quick else 200)
    graph = radio_graph("paper48")
    n = len(graph)
    degree = statistics.mean(len(v) for v in graph.values())
    layouts = [Layout("48 agent processes", 1, max(3, steps // 2)), Layout("48 agents in 4 processes", 12, steps),
               Layout("48 agents in 4 processes, --no-bundle", 12, steps, bundle=False),
               Layout("in-memory bus (1 process)", None, steps)]
    lines = [f"paper48 dec-lct, lockstep, seed 0; radio graph mean degree {degree:.1f}; router topology, clients",
             "",
             "| layout | steps | steps/s | rounds / step (median / max) | beacon ms | tree ms (rounds) "
             "| ADMM ms (rounds) | robot compute / wait ms "
             "| swarm compute ms | robot 0's process: core / receive / send / busy ms | per-round ms "
             "| CPU us / robot-round | raw round ms | ratio | agent process RSS MB peak (private) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    raws: dict[int, dict[str, float]] = {}
    for lay in layouts:
        with tempfile.TemporaryDirectory(prefix="swarm-bench-run-") as tmp:
            out = Path(tmp) / "run"
            opts = RunOptions(scenario="paper48", steps=lay.steps, out=out, progress=False,
                              round_timeout_ms=30000.0 if lay.per_process else 2000.0)
            t0 = time.perf_counter()
            if lay.per_process is None:
                summary = run_memory(opts)
            else:
                summary = run_zenoh(opts, LaunchOptions(agents_per_process=lay.per_process, bundle=lay.bundle))
            total_s = time.perf_counter() - t0
            b = breakdown(out)
            pb = process_breakdown(out)
            cpu_rr = cpu_per_robot_round(out)
        wall = float(summary.get("wall_s") or total_s)
        rate = lay.steps / wall
        raw_ms, ratio = "-", "-"
        if lay.per_process is not None:
            if lay.per_process not in raws:
                raws[lay.per_process] = raw_exchange(graph, lay.per_process, rounds, selective=False)
            raw = raws[lay.per_process]
            raw_ms = f"{raw['round_s'] * 1e3:.2f}"
            ratio = f"{b['per_round'] / raw['round_s']:.1f}x"
        rps = summary.get("rounds_per_step") or {}
        rounds_cell = f"{rps.get('median', math.nan):.0f} / {rps.get('max', math.nan):.0f}"
        rss, anon = summary.get("agent_peak_rss_mb"), summary.get("agent_rss_anon_mb")
        mem = "-" if rss is None else f"{rss:.0f} ({anon:.0f})" if anon is not None else f"{rss:.0f}"
        lines.append(
            f"| {lay.label} | {lay.steps} | {rate:.2f} | {rounds_cell} | {b['beacon'] * 1e3:.0f} | "
            f"{b['tree'] * 1e3:.0f} ({b['tree_rounds']:.0f}) | {b['admm'] * 1e3:.0f} ({b['admm_rounds']:.0f}) | "
            f"{b['compute'] * 1e3:.0f} / {b['wait'] * 1e3:.0f} | {b['compute_all'] * 1e3:.0f} | "
            f"{' / '.join(f'{pb[k] * 1e3:.0f}' for k in _PROCESS_KEYS)} | "
            f"{b['per_round'] * 1e3:.2f} | {cpu_rr * 1e6:.0f} | {raw_ms} | {ratio} | {mem} |")
    lines += ["", " ".join([
        f"{n} robots. Rounds / step: summary.json's rounds_per_step (per step the most any robot used; median and",
        "max over steps). Phase times, rounds and robot compute/wait: the slowest robot of each step (median over",
        "steps); compute is thread CPU time inside the core, wait the rest of the phase (messages or a CPU); swarm",
        "compute: all robots' CPU inside the algorithm per step; robot 0's process: per step, CPU in the cores,",
        "receiving (routing, decoding), sending (building, encoding, publishing), and the wall time its loop was",
        "busy (in memory the one process hosts the sim too); per-round = (beacon + tree + ADMM time) / (1 + tree",
        "rounds + ADMM rounds); CPU / robot-round: every agent process's CPU time (all threads; in memory the one",
        "process, sim included) per step over the message rounds of all robots (median over steps); raw round:",
        f"{rounds} rounds of one 200-byte message per node, each node waiting for every neighbour's, over the same",
        "processes and graph (wildcard subscriptions, as the runtime), measured right after the run; ratio =",
        "per-round / raw round. RSS: the largest agent process; peak counts shared pages, private is its own",
        "anonymous memory."])]
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``swarm bench runtime [--quick]``."""
    benches.add_quick_bench(sub, "runtime", __doc__, lambda quick: bench_runtime(quick=quick))
