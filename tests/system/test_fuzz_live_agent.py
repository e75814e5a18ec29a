"""Hostile input at a live swarm: garbage on every key the agents and the sim consume never changes a run.

Two ``swarm run --transport zenoh`` runs of the same seed go side by side; the test joins the second one from
outside (a Zenoh client of its router, from ``run.json``) and, after every step it sees on the step telemetry,
publishes a burst of garbage on every message kind an agent process consumes (``sim/obs``, ``sim/radio``,
``agent/*/beacon|tree|admm``, ``ctl/stop``, liveliness) and the sim consumes (``agent/*/cmd``): random bytes,
random msgpack and mutated valid messages (hypothesis), NaN and infinite floats, huge lists, oversized payloads,
wrong versions and type tags, a sender id in the payload other than the key's (spoofing, commands included),
malformed radio models (self loops, duplicate ids), steps the receivers have finished, malformed keys, and
fake liveliness tokens. Every payload is checked before it is sent to be one no receiver may act on
(:func:`never_valid`), so the premise "the garbage is never valid" is part of the test. Pinned: the run
completes with exit 0; every step is in ``metrics.csv`` and ``recording.mcap``; per-step metrics (except wall
time), recorded truth, applied commands and final positions are identical to the clean run; ``summary.json``
counts the dropped garbage, per reason too (``bad_messages_by_reason``: the sim's own counts plus the agents',
which ride in their commands' diagnostics as ``host_drop_<reason>``), and every reason the corpus is sure to
provoke is counted.

Left out on purpose, because the runtime acts on them by design (keeping them off the bus is the ACL's job,
deploy/zenoh/router-acl.json5): a valid ``radio`` of a step the robots have not finished (the radio has no
sender to check; an agent host's channel takes the first radio of each step and ignores a repeat, so a forged
one that came first would decide that step's deliveries) and a valid ``obs`` of a step within a robot's step
window (indistinguishable from the sim's), or beyond it (the robot rejoins there if it has heard nothing for
``resync_after_s``, which a slow step can make true). Valid payloads on keys that name no robot are not sent
(those keys get random msgpack only), so :func:`never_valid` does not vouch for them.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, TypeVar

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from sim_server.recording import read_steps
from transport import codec, keyexpr
from transport import messages as wire
from transport.base import QoS, Token
from transport.zenoh_transport import ZenohSettings, ZenohTransport

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
STEPS = 40
SEED = 0
N_ROBOTS = 8  # small8
RUN_TIMEOUT_S = 240.0
T = TypeVar("T")

# The message classes by the key kind that carries them, and who consumes them.
AGENT_KINDS: dict[str, type[wire.Message]] = {"obs": wire.Observation, "radio": wire.Radio, "beacon": wire.Beacon,
                                              "tree": wire.TreeMsg, "admm": wire.AdmmMsg}
KINDS: dict[str, type[wire.Message]] = {**AGENT_KINDS, "cmd": wire.Command}
KEYS: dict[str, Callable[[str, int], str]] = {  # the key robot rid's message of a kind is published on
    "obs": keyexpr.obs, "radio": lambda ns, rid: keyexpr.radio(ns), "beacon": keyexpr.beacon,
    "tree": keyexpr.tree, "admm": keyexpr.admm, "cmd": keyexpr.cmd,
}
UNKEYED = frozenset({"radio"})  # one key for the whole run: no robot id in the key, no sender in the payload
BAD_KEYS: dict[str, Callable[[str], str]] = {  # keys that name no robot, and that the subscriptions match
    "obs": lambda ns: f"{ns}/sim/obs/07", "beacon": lambda ns: f"{ns}/agent/x/beacon",
    "tree": lambda ns: f"{ns}/agent/01/tree", "admm": lambda ns: f"{ns}/agent/-1/admm",
    "cmd": lambda ns: f"{ns}/agent/x/cmd",
    "radio": lambda ns: f"{ns}/sim/radio/x",  # below the radio key: no subscription may match it
}
COV = np.array([[0.003, 0.0], [0.0, 0.004]])


def vec(x: float, y: float) -> np.ndarray[Any, np.dtype[np.float64]]:
    return np.array([x, y], dtype=np.float64)


def template(kind: str, rid: int, step: int) -> wire.Message:
    """A valid message of ``kind`` from robot ``rid`` at ``step`` (what a well-behaved sender would publish)."""
    other = (rid + 1) % N_ROBOTS
    if kind == "obs":
        return wire.Observation(rid, step, vec(0.1, -0.2), COV, vec(1.0, 0.0), N_ROBOTS)
    if kind == "radio":  # the sim's radio model (rid only picks the link)
        return wire.Radio(step, tuple(range(N_ROBOTS)), ((min(rid, other), max(rid, other)),))
    if kind == "beacon":
        return wire.Beacon(rid, step, vec(0.1, -0.2), COV, vec(0.3, 0.0), 0, [(rid, other)])
    if kind == "tree":
        rec = wire.NodeRecord(rid, (other,), (0.5,), 0)
        return wire.TreeMsg(rid, step, 0, (rec,), ((rid, other),), False, (rid,))
    if kind == "admm":
        return wire.AdmmMsg(rid, step, 0, vec(0.1, 0.0), {other: vec(0.0, 0.1)})
    return wire.Command(rid, step, vec(0.05, 0.0), vec(0.05, 0.0), {"admm_iterations": 3}, ((rid, other),))


def wire_of(msg: wire.Message) -> dict[str, Any]:
    return {"type": msg.TYPE, "v": msg.VERSION, **msg.to_wire()}


def pack(obj: object) -> bytes:
    data: bytes = msgpack.packb(obj, use_bin_type=True)
    return data


def never_valid(kind: str, key: str, payload: bytes, done_step: int) -> bool:
    """Must every receiver reject or ignore ``payload`` on ``key`` once every robot finished ``done_step``?

    Yes if it does not decode (with the key's sender id; a radio names none), or if it is of a step already
    finished: for the sim a command of step <= ``done_step`` (it collects ``done_step + 1``); for an agent
    host a message of a step before ``done_step`` (an observation is dropped as ``stale_step``, a peer message
    is of a step over for every robot, and the channel ignores a radio of a step it already has: every host
    has had the radio of each step its robots finished, which they could not finish without it). Valid
    payloads on keys that name no robot are excluded (see the module docstring).
    """
    rid = None if kind in UNKEYED else keyexpr.parse_rid(key, kind)  # type: ignore[arg-type]
    try:
        msg = codec.decode(payload, KINDS[kind], key_rid=rid)
    except codec.DecodeError:
        return True
    if rid is None and kind not in UNKEYED:
        return False
    step = getattr(msg, "step", None)
    assert isinstance(step, int)
    return step <= done_step if kind == "cmd" else step < done_step


def is_stop(payload: bytes) -> bool:
    """Would an agent take ``payload`` on ``ctl/stop`` as the end of the run?"""
    try:
        return codec.decode(payload, wire.Control).kind == "stop"
    except codec.DecodeError:
        return False


# ---------------------------------------------------------------------------------------------- hypothesis corpora

msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=10)
    | st.binary(max_size=10),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=16,
)


def draw_all(strategy: st.SearchStrategy[T], n: int) -> list[T]:
    """``n`` (or fewer) examples of ``strategy``, the same ones every run (derandomized, no database)."""
    out: list[T] = []

    @settings(max_examples=n, database=None, derandomize=True, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def collect(value: T) -> None:
        out.append(value)

    collect()
    return out


@st.composite
def mutations(draw: st.DrawFn) -> tuple[str, dict[str, Any], str]:
    """(kind, wire map, top-level field) of a template with one value, anywhere inside, replaced by random
    msgpack (the unit test's mutation, applied to live keys)."""
    kind = draw(st.sampled_from(sorted(KINDS)))
    obj: dict[str, Any] = wire_of(template(kind, 0, 0))
    container: dict[str, Any] | list[Any] = obj
    top = ""
    while True:
        slot: Any = draw(st.sampled_from(sorted(container)) if isinstance(container, dict)
                         else st.integers(0, len(container) - 1))
        top = top or str(slot)
        inner = container[slot]
        if isinstance(inner, dict | list) and inner and draw(st.booleans()):
            container = inner
            continue
        container[slot] = draw(msgpack_values)
        return kind, obj, top


class Corpus:
    """Hypothesis-generated garbage; ``take(n)`` hands out the next n indices into it."""

    def __init__(self) -> None:
        self.raw = draw_all(st.binary(max_size=400), 150)
        self.structures = [pack(v) for v in draw_all(msgpack_values, 150)]
        self.mutated = draw_all(mutations(), 300)
        self._next = 0

    def take(self, count: int) -> Iterator[int]:
        for _ in range(count):
            self._next += 1
            yield self._next


def fixed_cases(kind: str, rid: int, done_step: int) -> Iterator[bytes]:
    """The hand-written defects of one kind for key robot ``rid`` (the sim collects ``done_step + 1``)."""
    now = done_step + 1
    good = wire_of(template(kind, rid, now))
    other = (rid + 1) % N_ROBOTS
    floats = {"obs": "x_hat", "beacon": "u_nom", "tree": "records", "admm": "own", "cmd": "u"}.get(kind)
    for bad in (math.nan, math.inf, -math.inf):
        if kind == "tree" and bad == math.inf:
            continue  # a record weight of +inf is valid: an edge the tree may not use (line of sight)
        obj = dict(good)
        if kind == "tree":
            obj["records"] = [{**good["records"][0], "weights": [bad]}]
        elif kind == "radio":  # no float field: a float where a robot id belongs
            obj["links"] = [[rid, bad]]
        else:
            assert floats is not None
            obj[floats] = [bad, 0.0]
        yield pack(obj)
    version = wire.Message.VERSION
    for v in (version + 1, version - 1, str(version), float(version), None, True):
        yield pack({**good, "v": v})
    yield pack({k: v for k, v in good.items() if k != "v"})
    yield pack({**good, "type": "cmd" if kind != "cmd" else "beacon"})  # a valid message of the wrong kind
    yield pack({**good, "type": "teleport"})
    yield pack({**good, "extra": 1})
    yield pack({k: v for k, v in good.items() if k != "step"})
    yield pack({**good, "step": -1})
    yield pack({**good, "step": 2**64 - 1})
    if kind in UNKEYED:  # a radio names no sender (nothing to spoof): malformed robot ids and links instead
        yield pack({**good, "alive": [True, rid]})
        yield pack({**good, "alive": [str(rid)]})
        yield pack({**good, "alive": [rid, other, rid]})  # a robot twice
        yield pack({**good, "alive": [-1]})
        yield pack({**good, "links": [[rid, rid]]})  # a self loop
        yield pack({**good, "links": [[rid, other, other]]})
        yield pack({**good, "links": [[-1, rid]]})
        yield pack({**good, "links": [rid, other]})  # ids where the pairs belong
    else:
        yield pack({**good, "rid": True})
        yield pack({**good, "rid": str(rid)})
        yield codec.encode(template(kind, other, now))  # spoofed: the payload names another robot
        yield codec.encode(template(kind, 10_000 + rid, now))  # a robot that does not exist, on a real robot's key
    if done_step >= 2:
        yield codec.encode(template(kind, rid, done_step - 2))  # valid, but of a finished step
    if kind == "cmd" and done_step >= 0:
        yield codec.encode(template(kind, rid, done_step))  # the step the sim just integrated
    yield pack(list(good.values()))
    yield b""
    yield b"\xc1"


def large_cases(kind: str, rid: int, done_step: int) -> Iterator[bytes]:
    """Large ones (for one robot's keys per step): a list beyond msgpack's length limit, a long list of the
    wrong shape."""
    good = wire_of(template(kind, rid, done_step + 1))
    huge = {"obs": "target", "radio": "links", "beacon": "tree_edges", "tree": "have", "admm": "copies",
            "cmd": "edges"}[kind]
    yield pack({**good, huge: list(range(70_000))})
    yield pack({**good, huge: [[i, i + 1, "x"] for i in range(9_000)]})


def big_cases(kind: str, rid: int, done_step: int) -> Iterator[bytes]:
    """Expensive ones, sent now and then: over the size limit, and a large valid-shaped spoofed message (the
    receiver validates all of it before it compares the sender ids; a radio, which names no sender, has a
    self loop as its last link instead)."""
    yield b"\x00" * (codec.DEFAULT_MAX_BYTES + 1)
    if kind in UNKEYED:
        radio = wire_of(template(kind, rid, done_step + 1))
        radio["links"] = [[i % N_ROBOTS, (i + 1) % N_ROBOTS] for i in range(20_000)] + [[rid, rid]]
        yield pack(radio)
        return
    spoof = wire_of(template(kind, (rid + 1) % N_ROBOTS, done_step + 1))
    if kind == "tree":
        spoof["records"] = [{"node": i, "nbrs": [i + 1], "weights": [0.5], "group": 0} for i in range(5_000)]
    elif kind in ("beacon", "cmd"):
        spoof["tree_edges" if kind == "beacon" else "edges"] = [[i, i + 1] for i in range(20_000)]
    yield pack(spoof)


# ---------------------------------------------------------------------------------------------- the injector


class Injector:
    """Joins a running swarm and publishes garbage after each step it sees; counts what it sent."""

    def __init__(self, zt: ZenohTransport, ns: str, corpus: Corpus) -> None:
        self.zt = zt
        self.ns = ns
        self.corpus = corpus
        self.sent: dict[str, int] = {k: 0 for k in (*KINDS, "ctl", "alive")}
        self.bursts = 0
        self.burst_steps: list[int] = []  # the finished step each burst followed (-1: before step 0)
        self._tokens: list[Token] = []

    async def send(self, kind: str, key: str, payload: bytes, done_step: int) -> None:
        assert never_valid(kind, key, payload, done_step), (kind, key, payload[:80])
        await self.zt.publish(key, payload, QoS.PROTOCOL)
        self.sent[kind] += 1

    async def burst(self, done_step: int) -> None:
        """Garbage on every kind, every robot's key, a bad key, ``ctl/stop`` and liveliness."""
        ns, c = self.ns, self.corpus
        for kind in KINDS:
            keyed = kind not in UNKEYED  # a radio has one key: its cases once per burst, for a rotating link
            for rid in range(N_ROBOTS) if keyed else (self.bursts % N_ROBOTS,):
                key = KEYS[kind](ns, rid)
                for payload in fixed_cases(kind, rid, done_step):
                    await self.send(kind, key, payload, done_step)
                if rid == self.bursts % N_ROBOTS:
                    for payload in large_cases(kind, rid, done_step):
                        await self.send(kind, key, payload, done_step)
                if self.bursts % 20 == 0 and (rid == self.bursts // 20 % N_ROBOTS or not keyed):
                    for payload in big_cases(kind, rid, done_step):
                        await self.send(kind, key, payload, done_step)
            for i in c.take(4):
                await self.send(kind, BAD_KEYS[kind](ns), c.structures[i % len(c.structures)], done_step)
                rid = i % N_ROBOTS
                await self.send(kind, KEYS[kind](ns, rid), c.raw[i % len(c.raw)], done_step)
                await self.send(kind, KEYS[kind](ns, rid), c.structures[(i * 7) % len(c.structures)], done_step)
        for i in c.take(12):
            kind, obj, top = c.mutated[i % len(c.mutated)]
            rid = i % N_ROBOTS
            obj = {**obj, **{f: v for f, v in (("rid", rid), ("step", done_step + 1)) if f in obj and f != top}}
            payload = pack(obj)
            if never_valid(kind, KEYS[kind](ns, rid), payload, done_step):  # a mutation may stay valid: skip it
                await self.send(kind, KEYS[kind](ns, rid), payload, done_step)
        await self.ctl_garbage()
        await self.liveliness_garbage()
        self.bursts += 1
        self.burst_steps.append(done_step)

    async def ctl_garbage(self) -> None:
        """Nothing but a valid ``Control("stop")`` may stop the agents."""
        key = keyexpr.ctl(self.ns, "stop")
        stop = wire_of(wire.Control("stop"))
        for payload in (pack({**stop, "v": stop["v"] + 1}), pack({**stop, "extra": 1}), pack({**stop, "kind": 1}),
                        codec.encode(wire.Control("stopp")), codec.encode(wire.Radio(0, (0, 1), ((0, 1),))),
                        b"\x00stop"):
            assert not is_stop(payload)
            await self.zt.publish(key, payload, QoS.CONTROL)
            self.sent["ctl"] += 1

    async def liveliness_garbage(self) -> None:
        """A token of a robot that does not exist comes and goes; a second token on a live robot's key comes
        and goes (Zenoh reports the key gone only when the last token on it is)."""
        for tok in self._tokens:
            tok.undeclare()
        rid = 99 if self.bursts % 2 == 0 else self.bursts % N_ROBOTS
        self._tokens = [await self.zt.declare_token(keyexpr.alive(self.ns, rid))]
        self.sent["alive"] += 1

    def close(self) -> None:
        for tok in self._tokens:
            tok.undeclare()


async def inject_until_done(proc: subprocess.Popen[bytes], run_json: dict[str, Any], corpus: Corpus) -> Injector:
    """Publish garbage from the moment the swarm is up, then after each step's telemetry, until ``proc`` ends."""
    ns = run_json["namespace"]
    zt = await ZenohTransport.open(ZenohSettings(mode="client", connect=tuple(run_json["endpoints"])))
    injector = Injector(zt, ns, corpus)
    try:
        assert await zt.wait_for_peers(1, 30.0), f"could not join the swarm at {run_json['endpoints']}"
        tel = await zt.subscribe(keyexpr.telemetry_step(ns))
        done = -1
        await injector.burst(done)
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                sample = await asyncio.wait_for(tel.get(), 0.5)
            except TimeoutError:
                continue
            step = codec.decode(sample.payload, wire.StepTelemetry).step
            while (more := tel.get_nowait()) is not None:  # a burst can outlast steps: catch up to the newest
                step = max(step, codec.decode(more.payload, wire.StepTelemetry).step)
            if step > done:  # telemetry may drop: a lower bound of what every robot has finished
                done = step
                await injector.burst(done)
    finally:
        injector.close()
        await zt.close()
    return injector


# ---------------------------------------------------------------------------------------------- runs


def start_run(out: Path, log: IO[bytes]) -> subprocess.Popen[bytes]:
    argv = [sys.executable, "-m", "swarm_agents.cli", "run", "--transport", "zenoh", "--scenario", "small8",
            "--steps", str(STEPS), "--seed", str(SEED), "--out", str(out), "--quiet"]
    return subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})


def wait_run_json(out: Path, proc: subprocess.Popen[bytes], timeout_s: float) -> dict[str, Any]:
    """run.json once the sim has written it (all robots up), polled with a deadline."""
    path = out / "run.json"
    deadline = time.monotonic() + timeout_s
    while True:
        if path.exists():
            try:
                info: dict[str, Any] = json.loads(path.read_text())
                return info
            except json.JSONDecodeError:
                pass  # caught mid-write
        assert proc.poll() is None, f"the run exited with {proc.returncode} before writing run.json"
        assert time.monotonic() < deadline, f"no run.json in {out} within {timeout_s} s"
        time.sleep(0.05)


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()  # the launcher reaps its children on SIGTERM
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def metric_rows(out: Path) -> list[dict[str, str]]:
    """metrics.csv without the wall-clock column (the only one a scheduling difference may change)."""
    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        del row["step_wall_s"]
    return rows


def test_garbage_on_every_kind_never_changes_a_live_run(tmp_path: Path) -> None:
    corpus = Corpus()
    clean_dir, dirty_dir = tmp_path / "clean", tmp_path / "dirty"
    with open(tmp_path / "clean.log", "wb") as clean_log, open(tmp_path / "dirty.log", "wb") as dirty_log:
        clean = start_run(clean_dir, clean_log)
        dirty = start_run(dirty_dir, dirty_log)
        try:
            info = wait_run_json(dirty_dir, dirty, 120.0)
            injector = asyncio.run(inject_until_done(dirty, info, corpus))
            assert dirty.wait(RUN_TIMEOUT_S) == 0, (tmp_path / "dirty.log").read_text()[-2000:]
            assert clean.wait(RUN_TIMEOUT_S) == 0, (tmp_path / "clean.log").read_text()[-2000:]
        finally:
            stop(dirty)
            stop(clean)
    steps_hit = injector.burst_steps  # garbage arrived throughout the run (telemetry may drop: not every step)
    assert steps_hit[0] == -1 and max(steps_hit) >= STEPS - 5 and len(steps_hit) >= 10, steps_hit
    assert all(injector.sent.values()), injector.sent

    clean_rows, dirty_rows = metric_rows(clean_dir), metric_rows(dirty_dir)
    assert [int(r["step"]) for r in dirty_rows] == list(range(STEPS))
    assert dirty_rows == clean_rows
    clean_summary = json.loads((clean_dir / "summary.json").read_text())
    summary = json.loads((dirty_dir / "summary.json").read_text())
    assert summary["steps_completed"] == STEPS
    assert summary["final_positions"] == clean_summary["final_positions"]
    assert summary["missing_commands"] == 0
    assert summary["round_deadlines_fired"] == clean_summary["round_deadlines_fired"]
    clean_steps, dirty_steps = read_steps(clean_dir), read_steps(dirty_dir)
    assert [s["step"] for s in dirty_steps] == list(range(STEPS))
    for a, b in zip(clean_steps, dirty_steps, strict=True):
        assert np.array_equal(a["truth"], b["truth"]) and np.array_equal(a["u"], b["u"]), a["step"]
        assert a["edges"] == b["edges"] and a["missing"] == b["missing"] == (), a["step"]
    assert clean_summary["bad_messages_dropped"] == 0 and clean_summary["bad_messages_by_reason"] == {}
    assert summary["bad_messages_dropped"] > 0, summary["bad_messages_dropped"]
    by_reason = summary["bad_messages_by_reason"]
    assert sum(by_reason.values()) == summary["bad_messages_dropped"], by_reason
    provoked = {"not_msgpack", "bad_version", "unknown_type", "unexpected_type", "unknown_field", "missing_field",
                "not_finite", "sender_mismatch", "bad_key", "too_large",
                "duplicate_id"}  # a radio's alive set naming a robot twice (radio only, every burst)
    assert {r for r in provoked if by_reason.get(r, 0) > 0} == provoked, by_reason
    assert any(k.startswith("host_drop_") for s in dirty_steps for d in s["diags"].values() for k in d)
    logs = "".join(p.read_text(errors="replace") for p in (dirty_dir / "logs").glob("*.log"))
    assert "Traceback" not in logs
    # the radio garbage reached the agent hosts and was dropped there, counted (by_reason above) and logged
    assert f"dropped message on {keyexpr.radio(info['namespace'])}: duplicate_id" in logs
