"""A robot knows only what it hears (docs/architecture.md, "What a robot knows").

A robot's core may depend on its own measurement, the messages that reached it, liveliness, its shell's round
closes and the clock, and on nothing else. Pinned two ways:

- **Property.** Two different TRUE worlds that give robot i the same inputs must give it the same decisions.
  The test records, for each robot, every batch of events its core is fed (``AgentCore.handle_many``), the
  shell's clock and every effect the core returns, bit for bit, and compares the two worlds.

  (a) The real in-memory run (``run_memory``, sim and host on the virtual clock). In world B, the true
      positions of some robots are moved by small offsets and their sensor noise is moved by the opposite
      amount, so every measurement is bit-identical. The offsets are small enough that no link of the true
      range radio changes, and the test checks that. The sim's own truth (telemetry, metrics) differs in B.
  (b) A replay with robot i alone in an AgentHost. Everything the in-memory run put on the bus is published
      again in the same order, and the driver waits for robot i's own messages where the run had them. In
      world B, the sim's radio differs on links that do not involve i, the other robots' observations differ
      and the telemetry's truth differs. None of that can reach i. This catches a leak of the radio model
      into a core, which (a) cannot see because its radio stays the same.

- **Static** (ast, nothing run). No agent-side module (the core, and the runtime modules of a robot's
  process) names a key of the sim's radio, its links or telemetry. The one exception is the host's radio
  subscription, whose samples go to ``Channel.on_radio`` only, and the channel hands a robot nothing but the
  peer events it was offered. The core's event types carry no field named like alive/links/neighbours/truth.
"""

from __future__ import annotations

import ast
import asyncio
import contextlib
import dataclasses
import functools
import inspect
import pickle
import re
import tempfile
import typing
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

import sim_server.server as sim_server_module
import swarm_agents.core
import swarm_agents.runtime
from sim_server.scenario import Scenario
from sim_server.world import Observation as WorldObservation
from sim_server.world import World
from swarm_agents.core import agent as core
from swarm_agents.runtime.host import AgentHost
from swarm_agents.runtime.run import Prepared, RunOptions, load, make_cores, run_memory
from swarm_agents.runtime.vclock import run_virtual
from transport import codec, keyexpr
from transport import messages as wire
from transport.base import QoS, Sample
from transport.memory import MemoryBus, MemoryTransport

F = NDArray[np.float64]
SCENARIO, STEPS, SEED = "small8", 4, 0
N_ROBOTS = 8
SHIFTABLE = (1, 2, 5, 6)
"""small8's two inner grid columns. Over the first STEPS steps of seed 0, every distance from one of them to
another robot is at least 0.05 m away from the 0.6 m radio range, so offsets of at most 0.01 m per axis on
two of them (at most 0.029 m between them) cannot change a link. The outer columns start exactly at the
range (0.6 m apart), so moving them would change a link."""
MAX_OFFSET_M = 0.01
NO_SHRINK = (Phase.explicit, Phase.reuse, Phase.generate)
"""Each example is a whole run (about a second): a failure is reported with the example as drawn."""


# ------------------------------------------------------------------------------------ exact records
def exact(v: object) -> bytes:
    """An exact form of ``v`` for comparison: its pickle. Arrays are pickled as their dtype, shape and bytes and
    floats as their 8 bytes, so two forms are equal only if every number is the same bit for bit, every
    class is the same and every container holds the same items in the same order."""
    return pickle.dumps(v, protocol=5)


@dataclass(frozen=True)
class Turn:
    """One call of ``AgentCore.handle_many``: the shell's clock, the events fed and the effects returned."""

    now_ns: int | None
    events: bytes
    effects: bytes


@dataclass
class CoreLog:
    """Per robot: every turn of its core and every command it returned (by step)."""

    turns: dict[int, list[Turn]] = field(default_factory=lambda: defaultdict(list))
    commands: dict[int, dict[int, bytes]] = field(default_factory=lambda: defaultdict(dict))
    kinds: dict[int, set[str]] = field(default_factory=lambda: defaultdict(set))


@contextlib.contextmanager
def recording_cores() -> Iterator[CoreLog]:
    """Record what every AgentCore is fed and returns, for as long as the context is open."""
    log = CoreLog()
    original = core.AgentCore.handle_many

    def handle_many(self: core.AgentCore, events: Iterable[core.Event], now_ns: int | None = None) -> list[
            core.Effect]:
        evs = tuple(events)
        fed = exact(evs)  # before the core runs: what it was given
        effects = original(self, evs, now_ns)
        log.turns[self.rid].append(Turn(now_ns, fed, exact(effects)))
        log.kinds[self.rid].update(type(e).__name__ for e in evs)
        for eff in effects:
            if isinstance(eff, core.SendCommand):
                log.commands[self.rid][eff.step] = exact(eff)
        return effects

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(core.AgentCore, "handle_many", handle_many)
        yield log


def decisions(turns: list[Turn]) -> list[bytes]:
    """The publications and commands a core produced, in order (the batching of its input left out)."""
    return [exact(e) for t in turns for e in pickle.loads(t.effects) if isinstance(e, core.Publish | core.SendCommand)]


def assert_same_turns(a: list[Turn], b: list[Turn], what: str) -> None:
    """``a == b``, reporting the first turn that differs (not a page of bytes)."""
    for n, (ta, tb) in enumerate(zip(a, b, strict=False)):
        for part in ("now_ns", "events", "effects"):
            va, vb = getattr(ta, part), getattr(tb, part)
            if va != vb:
                shown = [pickle.loads(v) if isinstance(v, bytes) else v for v in (va, vb)]
                raise AssertionError(f"{what}: turn {n} differs in its {part}:\n  A: {shown[0]!r:.1500}\n"
                                     f"  B: {shown[1]!r:.1500}")
    assert len(a) == len(b), f"{what}: {len(a)} turns in world A, {len(b)} in world B"


# --------------------------------------------------------------------------- (a) the real in-memory run
@dataclass(frozen=True)
class StepTruth:
    step: int
    truth: F
    measured: F
    links: tuple[tuple[int, int], ...]


class LoggedWorld(World):
    """The sim's World, remembering each step's truth, measurement and true-range radio links.

    With ``shift`` (N, 2) it is world B: the true positions are those of world A (the same scenario and seed,
    run alongside as ``twin``) moved by ``shift`` and integrated from there with the same commands and
    actuation noise, while the measurement is world A's, bit for bit (B's sensor noise is whatever makes
    it so: world A's noise minus the shift). The radio comes from B's own truth."""

    def __init__(self, scenario: Scenario, seed: int, log: dict[int, StepTruth], shift: F | None = None) -> None:
        super().__init__(scenario, seed)
        self.log = log
        self.twin = None if shift is None else World(scenario, seed)
        if shift is not None:
            self._x = self._x + shift

    def observe(self) -> WorldObservation:
        return super().observe() if self.twin is None else self.twin.observe()

    def radio_links(self) -> list[tuple[int, int]]:
        links = super().radio_links()
        self.log[self.step] = StepTruth(self.step, self.positions, np.array(self.observe().measured), tuple(links))
        return links

    def advance(self, u: F) -> None:
        if self.twin is not None:
            self.twin.advance(u)
        super().advance(u)

    def freeze(self, rid: int) -> None:
        if self.twin is not None:
            self.twin.freeze(rid)
        super().freeze(rid)

    def unfreeze(self, rid: int) -> None:
        if self.twin is not None:
            self.twin.unfreeze(rid)
        super().unfreeze(rid)


@dataclass
class MemoryRun:
    cores: CoreLog
    world: dict[int, StepTruth]
    bus: list[tuple[str, bytes]]
    """Every publication on the bus, in order (sim and agents)."""


def run_world(shift: F | None) -> MemoryRun:
    """small8, STEPS steps, in memory, with world A (``shift`` None) or world B (see :class:`LoggedWorld`)."""
    truth: dict[int, StepTruth] = {}
    bus: list[tuple[str, bytes]] = []
    publish = MemoryTransport.publish

    async def logged_publish(self: MemoryTransport, key: str, payload: bytes, qos: QoS = QoS.PROTOCOL) -> None:
        bus.append((key, bytes(payload)))
        await publish(self, key, payload, qos)

    def world(scenario: Scenario, seed: int) -> World:
        return LoggedWorld(scenario, seed, truth, shift)

    with recording_cores() as log, pytest.MonkeyPatch.context() as mp, tempfile.TemporaryDirectory() as tmp:
        mp.setattr(sim_server_module, "World", world)
        mp.setattr(MemoryTransport, "publish", logged_publish)
        summary = run_memory(RunOptions(scenario=SCENARIO, steps=STEPS, seed=SEED, out=Path(tmp) / "run",
                                        progress=False))
    assert summary["steps_completed"] == STEPS and summary["missing_commands"] == 0
    assert sorted(truth) == list(range(STEPS))
    return MemoryRun(log, truth, bus)


@functools.cache
def world_a() -> MemoryRun:
    return run_world(None)


def inputs_differ(a: MemoryRun, b: MemoryRun, shift: F, steps: range) -> list[str]:
    """The precondition of the property, per step: B's truth differs from A's (by ``shift``, where it is not
    zero), but the measurements and the true-range radio links are exactly A's. Returns what breaks it."""
    moved = np.flatnonzero(np.any(shift != 0.0, axis=1))
    still = np.flatnonzero(np.all(shift == 0.0, axis=1))
    out = []
    for k in steps:
        ta, tb = a.world[k], b.world[k]
        if tb.links != ta.links:
            out.append(f"step {k}: the true-range links differ: {sorted(set(ta.links) ^ set(tb.links))}")
        if tb.measured.tobytes() != ta.measured.tobytes():
            out.append(f"step {k}: the measurements differ")
        if not (np.all(tb.truth[moved] != ta.truth[moved])
                and np.allclose(tb.truth[moved] - ta.truth[moved], shift[moved], rtol=0, atol=1e-12)):
            out.append(f"step {k}: the moved robots' true positions are not A's plus the offsets")
        if tb.truth[still].tobytes() != ta.truth[still].tobytes():
            out.append(f"step {k}: robots not moved have other true positions")
    return out


offsets = st.tuples(st.floats(min_value=1e-3, max_value=MAX_OFFSET_M), st.sampled_from((-1.0, 1.0))).map(
    lambda t: t[0] * t[1])


@settings(max_examples=2, phases=NO_SHRINK)
@given(moves=st.dictionaries(st.sampled_from(SHIFTABLE), st.tuples(offsets, offsets), min_size=1, max_size=2))
def test_moving_true_positions_without_changing_what_robots_hear_changes_no_decision(
        moves: dict[int, tuple[float, float]]) -> None:
    shift = np.zeros((N_ROBOTS, 2))
    for rid, d in moves.items():
        shift[rid] = d
    a, b = world_a(), run_world(shift)
    # the construction: at the start the truth differs and the inputs do not (later steps too, unless a
    # decision differed, which moves the robots differently: see the end)
    assert not inputs_differ(a, b, shift, range(1)), inputs_differ(a, b, shift, range(1))
    # the sim's own view of the run (its telemetry: truth, metrics) does differ
    tel_a = [p for k, p in a.bus if k.endswith("/telemetry/step")]
    tel_b = [p for k, p in b.bus if k.endswith("/telemetry/step")]
    assert len(tel_a) == len(tel_b) == STEPS and all(x != y for x, y in zip(tel_a, tel_b, strict=True))
    for rid in range(N_ROBOTS):
        # not vacuous: every robot measured, heard beacons, trees and C-ADMM packets, and commanded each step
        assert {"ObsIn", "BeaconIn", "TreeIn", "AdmmIn"} <= a.cores.kinds[rid]
        assert sorted(a.cores.commands[rid]) == list(range(STEPS))
        assert_same_turns(a.cores.turns[rid], b.cores.turns[rid], f"robot {rid} (moved: {sorted(moves)}; "
                          f"inputs differ: {inputs_differ(a, b, shift, range(STEPS)) or 'never'})")
        assert b.cores.commands[rid] == a.cores.commands[rid]
    assert not inputs_differ(a, b, shift, range(STEPS)), "the offsets are too large for the radio margin"


# ------------------------------------------------------------------------------- (b) replay to robot i
def _sender(key: str) -> int | None:
    kinds: tuple[keyexpr.Kind, ...] = ("beacon", "tree", "admm", "cmd")
    for kind in kinds:
        rid = keyexpr.parse_rid(key, kind)
        if rid is not None:
            return rid
    return None


Rewrite = Callable[[str, bytes], bytes]


def replay_to(p: Prepared, bus: list[tuple[str, bytes]], i: int, rewrite: Rewrite) -> CoreLog:
    """Robot ``i`` alone in an AgentHost. The driver publishes every recorded sample except robot i's own,
    each one passed through ``rewrite``. At each of robot i's recorded publications it waits for the host to
    publish that key, so i's inputs come in the run's causal order."""
    ns = next(k for k, _ in bus if k.endswith("/sim/radio")).removesuffix("/sim/radio")

    async def go() -> None:
        mem = MemoryBus()
        driver = MemoryTransport(mem, "replay")
        own = await driver.subscribe(f"{ns}/agent/{i}/*")
        host = AgentHost(make_cores(p, [i]), MemoryTransport(mem, "agents"), ns, peer_lost_grace_s=0.0,
                         seed=p.opts.seed, close_rounds=True)
        await host.start()
        task = asyncio.create_task(host.run(STEPS))

        async def next_own() -> Sample:
            getter = asyncio.ensure_future(own.get())
            done, _ = await asyncio.wait({getter, task}, timeout=120.0, return_when=asyncio.FIRST_COMPLETED)
            if getter in done:
                return getter.result()
            getter.cancel()
            if task in done:
                task.result()  # the host's failure, if it failed
            raise AssertionError(f"replay stalled: robot {i} published nothing more (120 virtual seconds)")

        try:
            for n, (key, payload) in enumerate(bus):
                if _sender(key) == i:
                    got = await next_own()
                    assert got.key == key, f"replay diverged at sample {n}: robot {i} sent {got.key}, not {key}"
                    continue
                await driver.publish(key, rewrite(key, payload))
            await asyncio.wait_for(task, 10.0)  # robot i has done every step: the host returns
        finally:
            host.stop()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            await host.close()

    with recording_cores() as log:
        run_virtual(go())
    return log


@functools.cache
def prepared() -> Prepared:
    return load(RunOptions(scenario=SCENARIO, steps=STEPS, seed=SEED, progress=False))


@functools.cache
def replay_a(i: int) -> CoreLog:
    return replay_to(prepared(), world_a().bus, i, lambda key, payload: payload)


@dataclass
class WorldB:
    """A rewrite of the run's sim traffic into world B (see the module docstring) and what it changed."""

    i: int
    rng: np.random.Generator
    radio_changed: int = 0
    obs_changed: int = 0
    telemetry_changed: int = 0

    def __call__(self, key: str, payload: bytes) -> bytes:
        if key.endswith("/sim/radio"):
            return self.radio(codec.decode(payload, wire.Radio))
        if key.endswith("/telemetry/step"):
            tel = codec.decode(payload, wire.StepTelemetry)
            others = np.arange(len(tel.truth)) != self.i
            measured = np.array(tel.measured)
            measured[others] += self.rng.normal(0.0, 0.05, (int(others.sum()), 2))
            self.telemetry_changed += 1
            return codec.encode(dataclasses.replace(tel, truth=tel.truth + self.rng.normal(0.0, 0.05, tel.truth.shape),
                                                    measured=measured))
        rid = keyexpr.parse_rid(key, "obs")
        if rid is not None and rid != self.i:
            obs = codec.decode(payload, wire.Observation)
            self.obs_changed += 1
            return codec.encode(dataclasses.replace(obs, x_hat=obs.x_hat + self.rng.normal(0.0, 0.05, 2)))
        return payload

    def radio(self, r: wire.Radio) -> bytes:
        """Robot i's links exactly as they were; the links between other robots, one of (drawn per step): each
        flipped with probability 1/2 (at least one), all of them cut (every robot out of i's range hears no
        one), or all of them up."""
        old = {(int(e[0]), int(e[1])) for e in r.links}
        mine = {e for e in old if self.i in e}
        pairs = {(j, k) for j in range(N_ROBOTS) for k in range(j + 1, N_ROBOTS) if self.i not in (j, k)}
        mode = int(self.rng.integers(3))
        if mode == 0:
            flip = {pq for pq in sorted(pairs) if self.rng.random() < 0.5} or {min(pairs)}
            new = old ^ flip
        else:
            new = mine | (pairs if mode == 2 else set())
        assert {e for e in new if self.i in e} == mine
        self.radio_changed += new != old
        return codec.encode(wire.Radio(step=r.step, alive=r.alive, links=tuple(sorted(new))))


@settings(max_examples=4, phases=NO_SHRINK)
@given(i=st.integers(0, N_ROBOTS - 1), seed=st.integers(0, 2**32 - 1))
def test_what_robot_i_cannot_hear_changes_none_of_its_decisions(i: int, seed: int) -> None:
    a_run, a = world_a(), replay_a(i)
    # the replay is faithful: robot i alone decides exactly what it decided with the whole swarm in one host
    assert decisions(a.turns[i]) == decisions(a_run.cores.turns[i])
    assert a.commands[i] == a_run.cores.commands[i] and sorted(a.commands[i]) == list(range(STEPS))
    world_b = WorldB(i, np.random.default_rng(seed))
    b = replay_to(prepared(), a_run.bus, i, world_b)
    assert world_b.radio_changed >= 1 and world_b.telemetry_changed == STEPS
    assert world_b.obs_changed == STEPS * (N_ROBOTS - 1)
    assert sorted(a.turns) == sorted(b.turns) == [i]
    assert_same_turns(a.turns[i], b.turns[i], f"robot {i}")
    assert b.commands[i] == a.commands[i]


# ------------------------------------------------------------------------------------- static check
CORE_DIR = Path(swarm_agents.core.__file__).parent
RUNTIME_DIR = Path(swarm_agents.runtime.__file__).parent
AGENT_RUNTIME = ("host.py", "agent_node.py", "wire.py", "channel.py", "ctl.py")
"""The runtime modules that run in a robot's process (agent_node.py also holds ``swarm planner``, the
central planner's process, which imports planner_node; that module is not checked here)."""
TRUTH_KEY = re.compile(r"sim/radio|sim/links|(^|/)telemetry(/|$)")
TRUTH_NAME = re.compile(r"radio|links|telemetry|everything", re.IGNORECASE)
TRUTH_FIELD = re.compile(r"alive|links?$|neighbou?rs?|nbrs|truth|true|radio|in_range", re.IGNORECASE)
RADIO_ALLOWED = {("host.py", "AgentHost.start"), ("channel.py", None)}
"""Where ``keyexpr.radio`` may appear: the host's subscription (AgentHost.start) and, anywhere, channel.py."""


def _truth_builders() -> set[str]:
    """keyexpr's public builders whose key expression covers the sim's radio or links, or telemetry."""
    ns = "t/ns"
    probes = [keyexpr.radio(ns), f"{ns}/sim/links", f"{ns}/sim/links/0", keyexpr.telemetry_step(ns),
              keyexpr.telemetry_agent(ns, 0)]
    out = set()
    for name in keyexpr.__all__:
        fn = getattr(keyexpr, name)
        if not inspect.isfunction(fn) or next(iter(inspect.signature(fn).parameters), None) != "ns":
            continue  # builders take the namespace first
        for args in ((ns,), (ns, 0), (ns, "x"), (ns, [0])):
            try:
                expr = fn(*args)
            except (TypeError, ValueError):
                continue
            if isinstance(expr, str) and any(keyexpr.matches(expr, key) for key in probes):
                out.add(name)
    return out


@dataclass(frozen=True)
class Ref:
    """A use of transport.keyexpr in a module: the attribute used (None: the module itself, as a value), the
    line and the enclosing class/function (None: module level)."""

    attr: str | None
    line: int
    scope: str | None


class _Scan(ast.NodeVisitor):
    """One module: its uses of transport.keyexpr (however imported), its imports, its non-docstring string
    constants, and the functions (by qualified name) with their bodies."""

    def __init__(self, tree: ast.Module) -> None:
        self.refs: list[Ref] = []
        self.imports: list[tuple[str, int]] = []
        self.strings: list[tuple[str, int]] = []
        self.functions: dict[str, ast.FunctionDef | ast.AsyncFunctionDef] = {}
        self._module_alias: set[str] = set()  # names bound to transport.keyexpr
        self._member_alias: dict[str, str] = {}  # names bound to transport.keyexpr.<member>
        self._transport_alias: set[str] = set()  # names bound to the transport package
        self._scope: list[str] = []
        self._docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                            if isinstance(n, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                            and n.body and isinstance(n.body[0], ast.Expr)
                            and isinstance(n.body[0].value, ast.Constant)}
        self.visit(tree)

    def _here(self) -> str | None:
        return ".".join(self._scope) or None

    def visit_Import(self, node: ast.Import) -> None:
        for a in node.names:
            self.imports.append((a.name, node.lineno))
            if a.name == "transport.keyexpr" and a.asname:
                self._module_alias.add(a.asname)
            elif a.name.split(".")[0] == "transport":
                self._transport_alias.add(a.asname or "transport")

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        mod = node.module or ""
        for a in node.names:
            self.imports.append((f"{mod}.{a.name}" if node.level == 0 else f"{'.' * node.level}{mod}", node.lineno))
            if node.level == 0 and mod == "transport" and a.name == "keyexpr":
                self._module_alias.add(a.asname or "keyexpr")
            elif node.level == 0 and mod == "transport.keyexpr":
                self._member_alias[a.asname or a.name] = a.name
                self.refs.append(Ref(a.name, node.lineno, self._here()))

    def _scoped(self, node: ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        self._scope.append(node.name)
        if not isinstance(node, ast.ClassDef):
            self.functions[".".join(self._scope)] = node
        self.generic_visit(node)
        self._scope.pop()

    visit_ClassDef = _scoped
    visit_FunctionDef = _scoped
    visit_AsyncFunctionDef = _scoped

    def visit_Attribute(self, node: ast.Attribute) -> None:
        v = node.value
        if isinstance(v, ast.Name) and v.id in self._module_alias:
            self.refs.append(Ref(node.attr, node.lineno, self._here()))
            return
        if isinstance(v, ast.Attribute) and v.attr == "keyexpr" and isinstance(v.value, ast.Name) \
                and v.value.id in self._transport_alias:
            self.refs.append(Ref(node.attr, node.lineno, self._here()))
            return
        self.generic_visit(node)

    def visit_Name(self, node: ast.Name) -> None:
        if node.id in self._module_alias:
            self.refs.append(Ref(None, node.lineno, self._here()))  # keyexpr passed around: getattr & co.
        elif node.id in self._member_alias:
            self.refs.append(Ref(self._member_alias[node.id], node.lineno, self._here()))

    def visit_Constant(self, node: ast.Constant) -> None:
        if isinstance(node.value, str) and id(node) not in self._docstrings:
            self.strings.append((node.value, node.lineno))


@functools.cache
def _scan(path: Path) -> tuple[_Scan, ast.Module]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    return _Scan(tree), tree


def _names_in(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)} | {
        n.attr for n in ast.walk(node) if isinstance(n, ast.Attribute)}


def _agent_runtime_paths() -> list[Path]:
    paths = [RUNTIME_DIR / name for name in AGENT_RUNTIME]
    assert all(p.is_file() for p in paths), "an agent-side runtime module moved: update AGENT_RUNTIME"
    return paths


def test_agent_side_modules_cannot_reach_truth() -> None:
    """The core imports no transport and never names keyexpr. Agent-side runtime modules use no keyexpr
    builder that covers the sim's radio or links, or telemetry, and spell no such key themselves. The one
    exception is ``keyexpr.radio``, in the host's subscription, whose samples go to the channel only."""
    problems: list[str] = []
    truth_builders = _truth_builders()
    assert {"radio", "telemetry_step", "all_telemetry", "everything"} <= truth_builders  # the probe works

    core_paths = sorted(CORE_DIR.glob("*.py"))
    assert {p.name for p in core_paths} >= {"agent.py", "dmst.py", "admm.py", "estimator.py"}
    for path in core_paths:
        scan, tree = _scan(path)
        for mod, line in scan.imports:
            if mod.split(".")[0] in ("transport", "sim_server", "asyncio", "zenoh"):
                problems.append(f"core/{path.name}:{line}: imports {mod}")
        for node in ast.walk(tree):
            name = node.id if isinstance(node, ast.Name) else node.attr if isinstance(node, ast.Attribute) else \
                node.name if isinstance(node, ast.alias) else None
            if name is not None and "keyexpr" in name:
                problems.append(f"core/{path.name}:{getattr(node, 'lineno', '?')}: names keyexpr")
        problems += [f"core/{path.name}:{line}: spells a key {s!r}" for s, line in scan.strings if TRUTH_KEY.search(s)]

    for path in _agent_runtime_paths():
        scan, _ = _scan(path)
        for ref in scan.refs:
            where = f"runtime/{path.name}:{ref.line} ({ref.scope or 'module level'})"
            if ref.attr is None:
                problems.append(f"{where}: uses the keyexpr module as a value")
            elif not hasattr(keyexpr, ref.attr):
                problems.append(f"{where}: keyexpr.{ref.attr} does not exist")
            elif ref.attr == "radio":
                if (path.name, ref.scope) not in RADIO_ALLOWED and (path.name, None) not in RADIO_ALLOWED:
                    problems.append(f"{where}: subscribes to the sim's radio outside the host's radio routing")
            elif ref.attr in truth_builders or TRUTH_NAME.search(ref.attr):
                problems.append(f"{where}: keyexpr.{ref.attr} reaches the sim's radio, links or telemetry")
        problems += [f"runtime/{path.name}:{line}: spells a key {s!r}" for s, line in scan.strings
                     if TRUTH_KEY.search(s)]
        for mod, line in scan.imports:  # the scenario is mission data; the rest of sim_server is the oracle
            if mod.startswith("sim_server") and not mod.startswith("sim_server.scenario"):
                problems.append(f"runtime/{path.name}:{line}: imports {mod}")
    assert not problems, "agent-side code can reach truth:\n" + "\n".join(problems)


def test_the_radio_goes_to_the_channel_and_nowhere_else() -> None:
    """host.py: ``keyexpr.radio`` is subscribed in AgentHost.start only, under the kind "radio". _route hands
    that kind to _route_radio and returns. _route_radio passes the decoded Radio to ``channel.on_radio`` and
    touches no core. channel.py delivers to a robot only the peer event it was offered."""
    scan, _ = _scan(RUNTIME_DIR / "host.py")
    radio_refs = [r for r in scan.refs if r.attr == "radio"]
    assert radio_refs and {r.scope for r in radio_refs} == {"AgentHost.start"}
    start = scan.functions["AgentHost.start"]
    for stmt in ast.walk(start):  # the statement that builds the radio key files it under the kind "radio"
        if isinstance(stmt, ast.stmt) and not isinstance(stmt, ast.If | ast.For | ast.AsyncFor | ast.With) and any(
                isinstance(n, ast.Attribute) and n.attr == "radio" and isinstance(n.value, ast.Name)
                and n.value.id == "keyexpr" for n in ast.walk(stmt)):
            assert any(isinstance(n, ast.Constant) and n.value == "radio" for n in ast.walk(stmt)), ast.unparse(stmt)

    route = scan.functions["AgentHost._route"]
    branch = [n for n in ast.walk(route) if isinstance(n, ast.If) and isinstance(n.test, ast.Compare)
              and any(isinstance(c, ast.Constant) and c.value == "radio" for c in n.test.comparators)]
    assert len(branch) == 1, "AgentHost._route must branch once on the kind 'radio'"
    body = branch[0].body
    assert isinstance(body[-1], ast.Return) and all(
        {"_route_radio"} >= {n.attr for n in ast.walk(s) if isinstance(n, ast.Attribute) and n.attr != "stats"}
        for s in body[:-1]), ast.unparse(branch[0])

    route_radio = scan.functions["AgentHost._route_radio"]
    used = _names_in(route_radio)
    assert "Radio" in used and "on_radio" in used
    # it may read the cores' steps (which radios to keep), never hand them anything
    feeds = {"_pending", "_deliver", "_feed", "_turn", "handle", "handle_many", "_ingest", "core", "conv"}
    assert not used & feeds, sorted(used & feeds)
    decoded = {t.id for n in ast.walk(route_radio) if isinstance(n, ast.Assign) and isinstance(n.value, ast.Call)
               and "Radio" in _names_in(n.value) for t in n.targets if isinstance(t, ast.Name)}
    assert decoded, "no decoded Radio in AgentHost._route_radio"
    on_radio = [n for n in ast.walk(route_radio) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                and n.func.attr == "on_radio"]
    assert len(on_radio) == 1 and ast.unparse(on_radio[0].func) == "self.channel.on_radio"
    inside = {id(n) for a in on_radio[0].args for n in ast.walk(a)}
    leaks = [n.lineno for n in ast.walk(route_radio) if isinstance(n, ast.Name) and n.id in decoded
             and isinstance(n.ctx, ast.Load) and id(n) not in inside]
    assert not leaks, f"host.py lines {leaks}: the decoded radio goes somewhere other than channel.on_radio"

    for name in AGENT_RUNTIME:  # on_radio is called there only; wire.Radio is read in host.py only
        s, tree = _scan(RUNTIME_DIR / name)
        calls = [fn for fn, node in s.functions.items() for n in ast.walk(node)
                 if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr == "on_radio"]
        assert calls == ([] if name != "host.py" else ["AgentHost._route_radio"]), (name, calls)
        if name != "channel.py":  # the channel's view of the radio (a robot's links) stays in the channel
            asks = [fn for fn, node in s.functions.items() for n in ast.walk(node) if isinstance(n, ast.Attribute)
                    and n.attr == "neighbours" and "channel" in ast.unparse(n.value)]
            assert not asks, f"{name} reads the radio's links from the channel in {asks}"
        if name != "host.py":
            assert "Radio" not in _names_in(tree), f"{name} reads the sim's radio message"

    channel_scan, _ = _scan(RUNTIME_DIR / "channel.py")
    delivers = [(fn, n) for fn, node in channel_scan.functions.items() for n in ast.walk(node)
                if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr == "_deliver"]
    assert delivers
    for fn, call in delivers:
        assert len(call.args) == 2 and isinstance(call.args[1], ast.Name) and call.args[1].id == "event", (
            f"Channel.{fn} delivers something other than the peer event it was offered: {ast.unparse(call)}")


def test_core_events_carry_nothing_a_robot_is_not_told() -> None:
    """The core consumes exactly: its own measurement, the messages that reached it, liveliness, round
    closes and the clock. No event field, and no field of the sim's observation message, is named like
    alive/links/neighbours/truth; ObsIn is the measurement and the task target, nothing more."""
    events = {t.__name__: t for t in typing.get_args(core.Event)}
    assert set(events) == {"ObsIn", "BeaconIn", "TreeIn", "AdmmIn", "PeerLost", "PeerFound", "RoundClosed", "Tick"}
    for name, t in events.items():
        assert dataclasses.is_dataclass(t), name
        assert not TRUTH_FIELD.search(name), name
        bad = [f.name for f in dataclasses.fields(t) if TRUTH_FIELD.search(f.name)]
        assert not bad, f"{name} carries {bad}"
    assert [f.name for f in dataclasses.fields(core.ObsIn)] == ["step", "x_meas", "cov_meas", "target"]
    bad = [f.name for f in dataclasses.fields(wire.Observation) if TRUTH_FIELD.search(f.name)]
    assert not bad, f"the sim's Observation carries {bad}"
