"""``swarm run --transport zenoh``: one run as real processes on this machine, over Zenoh on loopback.

Theory of operation. The launcher validates the options (:func:`run.prepare`: a bad option fails here,
before anything starts), picks a namespace and a free port on 127.0.0.1 (or ``--listen``), and starts the
children, each ``python -m swarm_agents.cli <role> ...`` in its own session (process group), with this
process's ``-v`` flags (:func:`logs.child_flags`). Every role process of the run (sim, agents, planner) gets the
experiment's options (:func:`experiment_argv`) and the message fault plan as one JSON payload,
``--fault-plan`` (:meth:`FaultPlan.to_json`; the child builds exactly that plan, and a bad payload is a
one-line error, exit 2); the sim also gets ``--run-info`` (a JSON object of run.json keys):

- ``topology="router"``: a ``swarm router`` listening on the endpoint; the sim and the agent processes are
  Zenoh clients of it (the default: with 48 agent processes on 2 cores it formed in 1.8 s and ran 5.6 s per
  step, the peer mesh 14.5 s and 15.5 s; with 4 processes both ran 1.6 s per step);
- ``topology="peer"``: no router; the sim listens on the endpoint, the agents are peers that connect to it
  and mesh with each other through gossip (each listens on a free loopback port).

Robots are packed ``agents_per_process`` to a process; the centralised methods run one ``swarm planner``
instead. The sim process waits for every robot's liveliness token, writes ``run.json``, shows progress on
stderr (inherited), records ``metrics.csv`` / ``recording.mcap`` per step, tells the agents to stop, and
writes ``summary.json``; the launcher returns that summary. Children's output goes to ``<out>/logs/``.

Process faults (``--kill ID@STEP``, ``--pause ID@START-END``; docs/architecture.md, "Failures"): the launcher
follows the sim's progress by counting the rows of ``<out>/metrics.csv`` (the sim appends and flushes one per
finished step; polled every 0.1 s once ``run.json`` says the swarm is up). When the sim reaches step STEP (STEP rows
recorded) it sends SIGKILL to the process group of the agent process holding robot ID; the sim, told the
schedule (``scheduled_deaths`` in ``--run-info``), starts step STEP only once that robot's liveliness token is
gone, so a kill lands between two steps in every run. A pause is SIGSTOP at START and SIGCONT at END (and in
any case before shutdown), unannounced: the sim finds out as it would about a hung process. With
``--agents-per-process P > 1`` the signal takes the whole process, every robot it holds: the launcher prints
which. A killed process is not a failure of the run. ``summary.json`` gets ``process_faults`` (what was
signalled, when, which robots) next to the sim's ``robot_events`` (which robots it froze and unfroze, and from
which step).

Shutdown: on completion the agents exit on the sim's stop message and the router is terminated; on an
error, Ctrl-C or SIGTERM every child's process group gets SIGTERM, then SIGKILL after a grace period, and is
reaped in a ``finally``. Children also get SIGTERM from the kernel if the launcher itself dies
(``PR_SET_PDEATHSIG``), so no process outlives a run.

Why one module past 400 lines: it owns the child processes of one run from start to reaping, and the process faults
act on those same processes; split, the fault scheduler would need the launcher's process table.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any, Literal

from sim_server.rundir import replace_text
from transport.fault import FaultPlan
from transport.keyexpr import fresh_namespace, validate_namespace
from transport.zenoh_transport import ZenohSettings

from .logs import child_flags
from .node import CHILD_ENV, format_ids, set_parent_death_signal
from .run import RunError, RunOptions, prepare

Topology = Literal["router", "peer"]
DEFAULT_TOPOLOGY: Topology = "router"
"""Measured on 2 cores, paper48, 5 lockstep steps: router + clients 5.6 s/step with 48 agent processes (swarm
up in 1.8 s) against 15.5 s/step for a peer mesh (up in 14.5 s); equal (1.6 s/step) with 4 processes."""


class LaunchError(RuntimeError):
    """A child process failed; ``code`` is the exit code ``swarm run`` should return."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class LaunchOptions:
    """How ``swarm run --transport zenoh`` lays the run out in processes (see the module docstring).

    ``listen``: the endpoint outside sessions connect to (the router's, or the sim's in the peer topology);
    default a free port on 127.0.0.1. ``agents_per_process``: None packs the robots into one process per core
    (:func:`auto_agents_per_process`).
    """

    topology: Topology = DEFAULT_TOPOLOGY
    agents_per_process: int | None = None
    namespace: str | None = None
    listen: tuple[str, ...] = ()
    wait_agents_s: float = 180.0
    lease_ms: int = 10000
    grace_s: float = 5.0
    python: str = sys.executable
    pauses: tuple[tuple[int, int, int], ...] = ()
    """(robot id, start step, end step): SIGSTOP the robot's agent process at start, SIGCONT at end."""
    bundle: bool = True
    """Agent processes hosting several robots bundle their peer messages (:mod:`transport.bundle`)."""

    def __post_init__(self) -> None:
        if self.lease_ms < 1:
            raise RunError(f"--lease-ms: must be >= 1, got {self.lease_ms}")
        if self.topology not in ("router", "peer"):
            raise RunError(f"--topology: must be router or peer, got {self.topology!r}")
        if self.agents_per_process is not None and self.agents_per_process < 1:
            raise RunError(f"--agents-per-process: must be >= 1, got {self.agents_per_process}")
        if self.namespace is not None:
            try:
                validate_namespace(self.namespace)
            except ValueError as exc:
                raise RunError(f"--namespace: {exc}") from None
        if not self.wait_agents_s > 0:
            raise RunError(f"--wait-agents-s: must be > 0, got {self.wait_agents_s}")
        try:
            ZenohSettings(listen=self.listen)
        except ValueError as exc:
            raise RunError(f"--listen: {exc}") from None


def parse_kill(text: str) -> tuple[int, int]:
    """``"5@20"`` -> (robot 5, step 20); ``RunError`` (one line) otherwise."""
    rid, sep, step = text.partition("@")
    try:
        if not sep:
            raise ValueError
        out = (int(rid), int(step))
    except ValueError:
        raise RunError(f"--kill: expected ID@STEP like 5@20, got {text!r}") from None
    if out[0] < 0 or out[1] < 0:
        raise RunError(f"--kill {text}: the robot id and the step must be >= 0")
    return out


def parse_pause(text: str) -> tuple[int, int, int]:
    """``"3@10-20"`` -> (robot 3, from step 10, to step 20); ``RunError`` (one line) otherwise."""
    rid, sep, window = text.partition("@")
    start, dash, end = window.partition("-")
    try:
        if not sep or not dash:
            raise ValueError
        out = (int(rid), int(start), int(end))
    except ValueError:
        raise RunError(f"--pause: expected ID@START-END like 3@10-20, got {text!r}") from None
    if min(out) < 0 or out[2] <= out[1]:
        raise RunError(f"--pause {text}: need a robot id >= 0 and 0 <= START < END")
    return out


@dataclass
class _Signal:
    """One scheduled signal to an agent process (see the module docstring)."""

    spec: str
    signame: str
    step: int
    robots: tuple[int, ...]
    child: Child | None = None
    sent_at_rows: int | None = None


@dataclass
class FaultSchedule:
    """Sends the ``--kill`` / ``--pause`` signals as the sim's ``metrics.csv`` grows; see the module docstring."""

    run_dir: Path
    signals: list[_Signal]
    rows: int = 0
    _offset: int = 0
    paused: set[int] = field(default_factory=set)  # pids of stopped processes
    killed: set[int] = field(default_factory=set)

    @staticmethod
    def plan(kills: Sequence[tuple[int, int]], pauses: Sequence[tuple[int, int, int]],
             groups: Sequence[tuple[int, ...]], steps: int, run_dir: Path) -> FaultSchedule:
        """Map each fault to the process holding its robot (``RunError`` for a spec that cannot be done); the
        processes are attached with :meth:`bind` once started."""
        n = sum(len(g) for g in groups)
        owner = {r: g for g in groups for r in g}
        out: list[_Signal] = []
        for rid, step in kills:
            spec = f"--kill {rid}@{step}"
            if rid not in owner or step >= steps:
                raise RunError(f"{spec}: need a robot in 0-{n - 1} and a step in 0-{steps - 1}")
            out.append(_Signal(spec, "SIGKILL", step, owner[rid]))
        windows: dict[tuple[int, ...], list[tuple[int, int]]] = {}
        for rid, start, end in pauses:
            spec = f"--pause {rid}@{start}-{end}"
            if rid not in owner or start >= steps:
                raise RunError(f"{spec}: need a robot in 0-{n - 1} and a start step in 0-{steps - 1}")
            g = owner[rid]
            for a, b in windows.get(g, []):
                if start < b and a < end:
                    raise RunError(f"{spec}: overlaps the pause {a}-{b} of the same agent process (robots "
                                   f"{format_ids(g)})")
            killed_before = [k for r, k in kills if owner.get(r) == g and k <= start]
            if killed_before:
                raise RunError(f"{spec}: that agent process (robots {format_ids(g)}) is killed at step "
                               f"{min(killed_before)}, before the pause starts")
            windows.setdefault(g, []).append((start, end))
            out.append(_Signal(spec, "SIGSTOP", start, g))
            out.append(_Signal(spec, "SIGCONT", min(end, steps), g))
        out.sort(key=lambda s: (s.step, s.signame != "SIGCONT"))  # a SIGCONT first when a pause ends as one starts
        return FaultSchedule(run_dir, out)

    def bind(self, children: dict[tuple[int, ...], Child]) -> None:
        """Attach the started agent process of every signal's robots."""
        for s in self.signals:
            s.child = children[s.robots]

    def deaths(self) -> list[list[int]]:
        """[robot, step] of every robot a ``--kill`` takes down (the sim holds that step until it is gone)."""
        return sorted([r, s.step] for s in self.signals if s.signame == "SIGKILL" for r in s.robots)

    def describe(self) -> list[str]:
        """One line per fault saying which robots it takes down (a process holds them all)."""
        return [f"{s.spec}: {s.signame} at step {s.step} to the agent process of robots {format_ids(s.robots)}"
                for s in self.signals if s.signame != "SIGCONT"]

    def _count_rows(self) -> int:
        path = self.run_dir / "metrics.csv"
        if not (self.run_dir / "run.json").exists() or not path.exists():
            return 0
        with open(path, "rb") as fh:
            fh.seek(self._offset)
            data = fh.read()
        self._offset += len(data)
        self.rows += data.count(b"\n")
        return max(0, self.rows - 1)  # the header line

    def poll(self) -> None:
        """Send every signal whose step the sim has reached."""
        if not any(s.sent_at_rows is None for s in self.signals):
            return
        done = self._count_rows()
        for s in self.signals:
            if s.sent_at_rows is None and done >= s.step and (self.run_dir / "run.json").exists():
                self._send(s, done)

    def _send(self, s: _Signal, done: int) -> None:
        s.sent_at_rows = done
        child = s.child
        if child is None or child.proc.pid in self.killed or child.proc.poll() is not None:
            return
        pid = child.proc.pid
        if s.signame == "SIGKILL":
            self.killed.add(pid)
            _signal_group(child.proc, signal.SIGKILL)
            self.paused.discard(pid)
        elif s.signame == "SIGSTOP":
            self.paused.add(pid)
            _signal_group(child.proc, signal.SIGSTOP)
        else:
            self.paused.discard(pid)
            _signal_group(child.proc, signal.SIGCONT)
        print(f"swarm run: {s.spec}: {s.signame} to {child.name} (robots {format_ids(s.robots)}) with {done} "
              "steps recorded", file=sys.stderr, flush=True)

    def release(self) -> None:
        """SIGCONT every process still stopped (before shutdown: a stopped process cannot exit)."""
        for s in self.signals:
            if s.child is not None and s.child.proc.pid in self.paused:
                self.paused.discard(s.child.proc.pid)
                _signal_group(s.child.proc, signal.SIGCONT)

    def faulted(self, child: Child) -> bool:
        return child.proc.pid in self.killed

    def record(self) -> list[dict[str, Any]]:
        """What ``summary.json`` keeps: each signal, the step it was meant for and the rows recorded when sent."""
        return [{"fault": s.spec, "signal": s.signame, "step": s.step, "robots": list(s.robots),
                 "process": s.child.name if s.child is not None else None,
                 "sent_with_steps_recorded": s.sent_at_rows} for s in self.signals]


def auto_agents_per_process(n_robots: int, cores: int | None = None) -> int:
    """Robots per agent process by default: the swarm in 4 agent processes, or one per core on a bigger machine.

    Measured on 2 cores, paper48 (s/step): 1 process 0.93, 2: 1.71, 4: 1.62, 8: 2.09, 48: 5.6; in memory 0.90.
    Every process decodes what its robots' neighbours send, so many more processes than cores only add work.
    """
    processes = max(4, cores or os.cpu_count() or 1)
    return max(1, math.ceil(n_robots / processes))


def chunks(n_robots: int, per_process: int) -> list[tuple[int, ...]]:
    """Robot ids 0..n-1 in consecutive groups of ``per_process``."""
    return [tuple(range(i, min(i + per_process, n_robots))) for i in range(0, n_robots, per_process)]




def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago on ``host``."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port: int = sock.getsockname()[1]
        return port


def wait_listening(child: Child, endpoint: str, timeout_s: float = 60.0) -> None:
    """Wait until ``child`` accepts TCP connections on ``endpoint`` (``tcp/HOST:PORT``); ``LaunchError`` if it
    exits or does not within ``timeout_s``. Other endpoint kinds are not checked."""
    proto, _, where = endpoint.partition("/")
    host, _, port = where.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        return
    host = host.strip("[]")
    if host in ("0.0.0.0", "::", ""):
        host = "127.0.0.1"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if child.proc.poll() is not None:
            raise LaunchError(f"{child.name} process exited with code {child.proc.returncode}: "
                              f"{child.tail() or 'no output'}", 2 if child.proc.returncode == 2 else 1)
        with contextlib.suppress(OSError), socket.create_connection((host, int(port)), timeout=1.0):
            return
        time.sleep(0.05)
    raise LaunchError(f"{child.name} did not listen on {endpoint} within {timeout_s:g} s: {child.tail()}")


def experiment_argv(opts: RunOptions) -> list[str]:
    """The options every role shares (the experiment), as role-command arguments."""
    out = ["--scenario", opts.scenario, "--method", opts.method, "--seed", str(opts.seed),
           "--round-timeout-ms", repr(opts.round_timeout_ms)]
    for flag, value in (("--robots", opts.robots), ("--steps", opts.steps), ("--estimator", opts.estimator),
                        ("--sigma", opts.sigma), ("--cov-scale", opts.cov_scale)):
        if value is not None:
            out += [flag, str(value)]
    for key, value in opts.control_overrides:
        out += ["--control", f"{key}={json.dumps(value)}"]
    if opts.step_budget_ms is not None:
        out += ["--step-budget-ms", repr(opts.step_budget_ms)]
    return out


def fault_plan_argv(plan: FaultPlan) -> list[str]:
    """The message fault plan for a role process: one JSON payload (``FaultPlan.to_json``), which the child
    reads back as exactly this plan (``cli.options.payload_fault_plan``)."""
    return ["--fault-plan", plan.to_json()]


@dataclass
class Child:
    """One started child process."""

    name: str
    proc: subprocess.Popen[bytes]
    log: Path | None

    def tail(self, lines: int = 3) -> str:
        """The last lines of the child's log (for error messages)."""
        if self.log is None or not self.log.exists():
            return ""
        text = self.log.read_text(errors="replace").strip().splitlines()
        return " | ".join(text[-lines:])


class Swarm:
    """The children of one run; ``close`` terminates and reaps every one of them (idempotent)."""

    def __init__(self, python: str, log_dir: Path, grace_s: float) -> None:
        self.python = python
        self.log_dir = log_dir
        self.grace_s = grace_s
        self.children: list[Child] = []
        self._files: list[IO[bytes]] = []

    def start(self, name: str, argv: Sequence[str], inherit_stderr: bool = False,
              module: str = "swarm_agents.cli") -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = self.log_dir / f"{name}.log"
        fh = open(log, "wb")  # noqa: SIM115 (closed in close())
        self._files.append(fh)
        env = {**os.environ, **CHILD_ENV}
        flags = child_flags() if module == "swarm_agents.cli" else []  # it logs at our level (swarm -v)
        proc = subprocess.Popen([self.python, "-m", module, *flags, *argv], stdin=subprocess.DEVNULL,
                                stdout=fh, stderr=None if inherit_stderr else subprocess.STDOUT, env=env,
                                start_new_session=True, preexec_fn=set_parent_death_signal)
        child = Child(name, proc, log)
        self.children.append(child)
        return child

    def alive(self) -> list[Child]:
        return [c for c in self.children if c.proc.poll() is None]

    def terminate(self, children: Sequence[Child]) -> None:
        """SIGTERM each child's process group, wait ``grace_s``, then SIGKILL what is left; reap all."""
        for c in children:
            _signal_group(c.proc, signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        for c in children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        for c in children:
            _signal_group(c.proc, signal.SIGKILL)  # the group: also anything the child started
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=5.0)

    def close(self) -> None:
        self.terminate(self.children)
        for fh in self._files:
            fh.close()
        self._files.clear()


def _signal_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)  # the child leads its own session: its pgid is its pid


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into KeyboardInterrupt while the swarm runs (so the ``finally`` reaps the children)."""
    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_zenoh(opts: RunOptions, launch: LaunchOptions | None = None) -> dict[str, Any]:
    """Run one experiment as router + sim + agent processes over Zenoh; return summary.json's content.

    Raises ``RunError`` for bad options and ``LaunchError`` when a child process fails.
    """
    launch = launch or LaunchOptions()
    p = prepare(opts)
    n = len(p.groups)
    kills = tuple(getattr(opts, "kills", ()))
    if (kills or launch.pauses) and not p.spec.decentralized:
        raise RunError(f"--kill/--pause: need agent processes (--method dec-lct); {opts.method} runs one planner "
                       "process")
    ns = launch.namespace or fresh_namespace()
    entry = launch.listen or (f"tcp/127.0.0.1:{free_port()}",)
    per = launch.agents_per_process or auto_agents_per_process(n)
    groups = chunks(n, per) if p.spec.decentralized else []
    faults = FaultSchedule.plan(kills, launch.pauses, groups, p.steps, p.out) if kills or launch.pauses else None
    common = ["--namespace", ns, "--lease-ms", str(launch.lease_ms)]
    if launch.topology == "router":
        node_net = ["--mode", "client", *_each("--connect", entry)]
        sim_net = node_net
    else:
        node_net = ["--mode", "peer", "--listen", "tcp/127.0.0.1:0", *_each("--connect", entry)]
        sim_net = ["--mode", "peer", *_each("--listen", entry)]
    info: dict[str, Any] = {"topology": launch.topology, "agent_processes": len(groups) or 1,
                            "agents_per_process": per if groups else n}
    if faults is not None and kills:
        info["scheduled_deaths"] = faults.deaths()
    plan = fault_plan_argv(p.faults)
    sim_argv = ["sim", *experiment_argv(opts), *plan, *common, *sim_net, "--out", str(p.out),
                "--wait-agents-s", repr(launch.wait_agents_s), "--step-deadline-s", repr(opts.step_deadline_s),
                "--run-info", json.dumps(info)]
    pacing = [] if opts.realtime_hz is None else ["--realtime", repr(opts.realtime_hz)]
    sim_argv += pacing
    if opts.figures:
        sim_argv.append("--figures")
    if not opts.progress:
        sim_argv.append("--quiet")
    if opts.progress:
        layout = (f"{len(groups)} agent processes of up to {per} robots" if groups else "1 planner process")
        print(f"swarm run: {p.scenario.name} {opts.method} over Zenoh ({launch.topology} topology, {layout}) on "
              f"{', '.join(entry)}, namespace {ns}, run directory {p.out}", file=sys.stderr, flush=True)
    swarm = Swarm(launch.python, p.out / "logs", launch.grace_s)
    with _sigterm_as_interrupt():
        try:
            if launch.topology == "router":
                router = swarm.start("router", ["router", *_each("--listen", entry), "--lease-ms",
                                                str(launch.lease_ms)])
                wait_listening(router, entry[0])
            sim = swarm.start("sim", sim_argv, inherit_stderr=True)
            if launch.topology == "peer":
                wait_listening(sim, entry[0])
            if groups:
                agents = {ids: swarm.start(f"agent-{format_ids(ids)}", ["agent", "--ids", format_ids(ids),
                                                                        *experiment_argv(opts), *plan,
                                                                        *common, *node_net,
                                                                        *([] if launch.bundle else ["--no-bundle"]),
                                                                        *pacing])
                          for ids in groups}
                if faults is not None:
                    faults.bind(agents)
                    for line in faults.describe():
                        print(f"swarm run: {line}", file=sys.stderr, flush=True)
            else:
                swarm.start("planner", ["planner", *experiment_argv(opts), *plan, *common, *node_net])
            _supervise(swarm, sim, faults)
        finally:
            if faults is not None:
                faults.release()
            swarm.close()
    summary = dict(json.loads((p.out / "summary.json").read_text()))
    if faults is not None:
        summary["process_faults"] = faults.record()
        summary["kills"] = [list(k) for k in kills]
        replace_text(p.out / "summary.json", json.dumps(summary, indent=2) + "\n")
        if opts.progress:
            died = ", ".join(f"robot {e['robot']} {e['event']} at step {e['step']}"
                             for e in summary.get("robot_events", [])) or "none"
            print(f"swarm run: process faults done; missing commands {summary.get('missing_commands')}; "
                  f"robot events: {died}", file=sys.stderr, flush=True)
    return summary


def _each(flag: str, values: Sequence[str]) -> list[str]:
    return [x for v in values for x in (flag, v)]


def _supervise(swarm: Swarm, sim: Child, faults: FaultSchedule | None = None) -> None:
    """Wait for the sim; fail fast if another child dies first (not one killed by ``faults``); then let the
    agents exit on their own."""
    while sim.proc.poll() is None:
        if faults is not None:
            faults.poll()
        for c in swarm.children:
            rc = c.proc.poll()
            if c is not sim and rc is not None and rc != 0 and not (faults is not None and faults.faulted(c)):
                raise LaunchError(f"{c.name} process exited with code {rc}: {c.tail() or 'no output'} "
                                  f"(logs in {swarm.log_dir})", 2 if rc == 2 else 1)
        time.sleep(0.1)
    rc = sim.proc.returncode
    if rc != 0:
        raise LaunchError(f"the sim process exited with code {rc} (see above; logs in {swarm.log_dir})",
                          2 if rc == 2 else 1)
    if faults is not None:
        faults.release()
    others = [c for c in swarm.children if c is not sim and c.name != "router"
              and not (faults is not None and faults.faulted(c))]
    deadline = time.monotonic() + 15.0
    while any(c.proc.poll() is None for c in others) and time.monotonic() < deadline:
        time.sleep(0.05)
