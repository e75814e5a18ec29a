"""The dashboard's state: telemetry samples in, JSON documents for the page out. Pure (no I/O, no clock).

Theory of operation. ``DashboardState`` is fed every sample the dashboard's subscriptions deliver
(``on_sample(key, payload, now_s)``) and every liveliness change (``on_liveliness``). A ``StepTelemetry`` on
``<ns>/telemetry/step`` becomes the *latest frame* and one *row* of the bounded metric history; an
``AgentTelemetry`` on ``<ns>/telemetry/agent/<rid>`` is folded into the row of its step (ADMM iterations,
tree rounds, dropped messages, when the sim's metrics lack them). Anything that fails ``codec.decode`` is
counted per reason in a ``DropLog`` and dropped; nothing a peer sends can raise out of ``on_sample``.

A frame carries the robots' own estimates when the telemetry has them (``estimates``: [x, y] or null per robot)
and, for each, the semi-axes and angle of the ``scene.confidence`` ellipse of its posterior covariance
(``est_ellipses``: [major m, minor m, angle rad] or null), computed here so the page only draws.

A *restart* of the run is a frame whose step is lower than the latest one (a new run or a replay starting
over at step 0) or whose robot count differs: the history and trails are cleared and ``epoch`` increases, so a
page knows to throw away what it drew. Every accepted frame increases ``seq``; a page that saw ``seq = s`` of
the current epoch asks ``update_since(s)`` for what it missed; a page that just connected gets ``snapshot()``
(the whole history, so a late joiner is caught up at once).

Run status (``status(now_s)``), in order:

- ``no data``: nothing received yet (``disconnected`` if the session is known to have no link at all);
- ``finished``: the latest frame's status word says so (finished, done, stopped), or telemetry has been
  silent for longer than the idle time while the session is still linked, or the last step is the run's last;
- ``disconnected``: silent, no link left, and the run's last step was not reached;
- ``running``: otherwise. The idle time is ``max(idle_s, idle_periods * median recent inter-arrival)``.

Kept out: sockets, Zenoh, HTTP (:mod:`.service`, :mod:`.web`); the scene (:mod:`.scene`).
"""

from __future__ import annotations

import collections
import math
import statistics
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

from transport import codec, keyexpr
from transport.droplog import DropLog
from transport.messages import AgentTelemetry, StepTelemetry

from .scene import SceneInfo, ellipse_axes_array

__all__ = ["FINISHED_WORDS", "ROW_KEYS", "STATUSES", "DashboardState", "StateLimits"]

STATUSES: Final = ("no data", "running", "finished", "disconnected")
FINISHED_WORDS: Final = frozenset({"finished", "done", "stopped", "ended", "complete"})

ROW_KEYS: Final = ("safety_margin", "lambda2", "lambda2_min_subgroup", "perturbation", "task_distance",
                   "collisions", "admm_iterations", "tree_rounds", "missing_commands", "tree_edges",
                   "infeasible_robots")
"""Per-step quantities of a history row from the run (None where the run does not report them). Every row also
has ``bad_telemetry``: the malformed telemetry this dashboard dropped since the previous step."""

_ALIASES: Final[Mapping[str, tuple[str, ...]]] = {
    "admm_iterations": ("admm_iterations_max", "admm_iterations"),
    "tree_rounds": ("tree_rounds_max", "tree_rounds"),
    "missing_commands": ("messages_dropped", "dropped_messages"),
}
"""Row key -> the metric names (in preference order) a sim may publish it under (the wire's ``messages_dropped``
counts missing commands, docs/wire.md)."""

_AGENT_MAX: Final[Mapping[str, str]] = {"admm_iterations": "admm_iterations", "tree_rounds": "tree_rounds"}
_AGENT_SUM: Final[Mapping[str, str]] = {"missing_commands": "messages_dropped", "infeasible_robots": "infeasible"}
_AGENT_STEPS: Final = 256


@dataclass(frozen=True)
class StateLimits:
    """Bounds of the state: history rows kept, truth frames kept for trails, idle time before "finished"."""

    history_steps: int = 20_000
    trail_steps: int = 40
    idle_s: float = 3.0
    idle_periods: float = 8.0

    def __post_init__(self) -> None:
        if self.history_steps < 1 or self.trail_steps < 0:
            raise ValueError("history_steps must be >= 1 and trail_steps >= 0")
        if not (self.idle_s > 0 and self.idle_periods > 0):
            raise ValueError("idle_s and idle_periods must be > 0")


def _num(v: float) -> float | None:
    """A JSON-safe number, 6 significant digits (None for a non-finite value)."""
    return float(f"{v:.6g}") if math.isfinite(v) else None


def _rows(a: Any) -> list[list[float]]:
    return [[round(float(x), 5), round(float(y), 5)] for x, y in a.tolist()]


class DashboardState:
    """See the module docstring. ``ns``: the run namespace; ``scene``: what telemetry does not carry."""

    def __init__(self, ns: str, scene: SceneInfo | None = None, limits: StateLimits | None = None) -> None:
        self.ns = keyexpr.validate_namespace(ns)
        self.scene = scene or SceneInfo(namespace=ns)
        self.limits = limits or StateLimits()
        self.drops = DropLog("dashboard")
        self._step_key = keyexpr.telemetry_step(ns)
        self.epoch = 0
        self.seq = 0
        self.restarts = 0
        self.received = 0
        self.links: int | None = None
        self.endpoints: tuple[str, ...] = ()
        """Where the session connects (shown when there is no link)."""
        self._frame: dict[str, Any] | None = None
        self.last_message: StepTelemetry | None = None
        """The latest valid step telemetry as decoded (for the Foxglove bridge)."""
        self._frame_status = ""
        self._n: int | None = None
        self._history: collections.deque[dict[str, Any]] = collections.deque(maxlen=self.limits.history_steps)
        self._trail: collections.deque[tuple[int, int, list[list[float]]]] = collections.deque(
            maxlen=max(1, self.limits.trail_steps))
        self._arrivals: collections.deque[float] = collections.deque(maxlen=32)
        self._last_rx_s: float | None = None
        self._agent: collections.OrderedDict[int, dict[str, float]] = collections.OrderedDict()
        self._agents_seen: set[int] = set()
        self._drops_at_last_row = 0
        self._alive: set[int] = set()
        self._alive_seen = False

    # ------------------------------------------------------------------------------------------ input

    def on_sample(self, key: str, payload: bytes, now_s: float) -> str:
        """Take one sample; returns what it was: ``"step"``, ``"agent"`` or ``"dropped"``. Never raises."""
        if key == self._step_key:
            try:
                msg = codec.decode(payload, StepTelemetry)
            except codec.DecodeError as exc:
                self.drops.drop(key, exc.reason, exc.detail)
                return "dropped"
            self.on_step(msg, now_s)
            return "step"
        rid = keyexpr.parse_rid(key, "telemetry_agent")
        if rid is None or not key.startswith(self.ns + "/"):
            self.drops.drop(key, "unknown_key")
            return "dropped"
        try:
            agent = codec.decode(payload, AgentTelemetry, key_rid=rid)
        except codec.DecodeError as exc:
            self.drops.drop(key, exc.reason, exc.detail)
            return "dropped"
        self.on_agent(agent)
        return "agent"

    def on_step(self, msg: StepTelemetry, now_s: float) -> None:
        """A valid step telemetry: new latest frame and history row (a restart clears the history first)."""
        n = int(msg.truth.shape[0])
        last = self._frame
        if last is not None and (msg.step < last["step"] or n != self._n):
            self._reset()
        self.received += 1
        self.last_message = msg
        if self._last_rx_s is not None:
            self._arrivals.append(max(0.0, now_s - self._last_rx_s))
        self._last_rx_s = now_s
        self.seq += 1
        truth = _rows(msg.truth)
        self._frame = {
            "seq": self.seq, "step": msg.step, "n": n, "truth": truth, "measured": _rows(msg.measured),
            "targets": _rows(msg.targets), "groups": list(msg.groups), "edges": [list(e) for e in msg.edges],
            "metrics": {k: _num(v) for k, v in msg.metrics.items()}, "status": msg.status,
            "estimates": None, "est_ellipses": None,
        }
        if msg.estimates is not None and msg.est_cov is not None:
            axes = ellipse_axes_array(msg.est_cov, self.scene.confidence)
            self._frame["estimates"] = [None if math.isnan(x) else [round(x, 5), round(y, 5)]
                                        for x, y in msg.estimates.tolist()]
            self._frame["est_ellipses"] = [None if math.isnan(a) else [_num(a), _num(b), round(t, 5)]
                                           for a, b, t in axes.tolist()]
        self._frame_status = msg.status.strip().lower()
        self._n = n
        row = self._row(msg)
        if self._history and self._history[-1]["step"] == msg.step:
            self._history.pop()  # the same step again (a duplicate): replace, do not append
        self._history.append(row)
        if self._trail and self._trail[-1][1] == msg.step:
            self._trail.pop()
        if self.limits.trail_steps:
            self._trail.append((self.seq, msg.step, truth))

    def on_agent(self, msg: AgentTelemetry) -> None:
        """A valid agent telemetry: folded into the aggregate of its step (and into that row if it exists)."""
        self._agents_seen.add(msg.rid)
        agg = self._agent.setdefault(msg.step, {})
        self._agent.move_to_end(msg.step)
        while len(self._agent) > _AGENT_STEPS:
            self._agent.popitem(last=False)
        for row_key, diag_key in _AGENT_MAX.items():
            v = msg.diag.get(diag_key)
            if v is not None and math.isfinite(v):
                agg[row_key] = max(agg.get(row_key, -math.inf), float(v))
        for row_key, diag_key in _AGENT_SUM.items():
            v = msg.diag.get(diag_key)
            if v is not None and math.isfinite(v):
                agg[row_key] = agg.get(row_key, 0.0) + float(v)
        for row in reversed(self._history):
            if row["step"] == msg.step:
                for k, v in agg.items():
                    if row.get("_from_sim", {}).get(k) is None:
                        row[k] = _num(v)
                break
            if row["step"] < msg.step:
                break

    def on_liveliness(self, key: str, alive: bool) -> None:
        """An agent's liveliness token appeared or went away."""
        rid = keyexpr.parse_rid(key, "alive")
        if rid is None:
            return
        self._alive_seen = True
        if alive:
            self._alive.add(rid)
        else:
            self._alive.discard(rid)

    def set_links(self, links: int | None) -> None:
        """How many Zenoh nodes the session is linked to (None: unknown, e.g. an in-memory bus)."""
        self.links = links

    def _reset(self) -> None:
        self.epoch += 1
        self.restarts += 1
        self._history.clear()
        self._trail.clear()
        self._agent.clear()
        self._arrivals.clear()
        self._last_rx_s = None
        self._frame = None

    def _row(self, msg: StepTelemetry) -> dict[str, Any]:
        m = msg.metrics
        row: dict[str, Any] = {"seq": self.seq, "step": msg.step}
        from_sim: dict[str, float | None] = {}
        for k in ROW_KEYS:
            names = _ALIASES.get(k, (k,))
            v = next((m[name] for name in names if name in m), None)
            from_sim[k] = v
            row[k] = None if v is None else _num(v)
        if row["tree_edges"] is None:
            row["tree_edges"] = len(msg.edges)
        row["bad_telemetry"] = self.drops.total - self._drops_at_last_row
        self._drops_at_last_row = self.drops.total
        for k, v in self._agent.get(msg.step, {}).items():
            if row.get(k) is None:
                row[k] = _num(v)
        row["_from_sim"] = from_sim
        return row

    # ------------------------------------------------------------------------------------------ output

    @property
    def latest_step(self) -> int | None:
        """The step of the latest frame (None before any)."""
        return None if self._frame is None else int(self._frame["step"])

    @property
    def history_len(self) -> int:
        """Rows in the history of the current epoch."""
        return len(self._history)

    def last_row(self) -> dict[str, Any]:
        """The history row of the latest step (empty before any)."""
        return self._public(self._history[-1]) if self._history else {}

    def idle_s(self) -> float:
        """How long telemetry may be silent before the run counts as ended."""
        if len(self._arrivals) >= 3:
            return max(self.limits.idle_s, self.limits.idle_periods * statistics.median(self._arrivals))
        return self.limits.idle_s

    def status(self, now_s: float) -> str:
        """One of ``STATUSES`` (see the module docstring)."""
        if self._frame is None or self._last_rx_s is None:
            return "disconnected" if self.links == 0 else "no data"
        if self._frame_status in FINISHED_WORDS:
            return "finished"
        if now_s - self._last_rx_s <= self.idle_s():
            return "running"
        steps = self.scene.steps
        reached_end = steps is not None and int(self._frame["step"]) >= steps - 1
        if self.links == 0 and not reached_end:
            return "disconnected"
        return "finished"

    def info(self, now_s: float) -> dict[str, Any]:
        """Status and counters (small: sent with every update)."""
        return {
            "status": self.status(now_s), "epoch": self.epoch, "seq": self.seq, "step": self.latest_step,
            "received": self.received, "restarts": self.restarts, "links": self.links,
            "endpoints": list(self.endpoints),
            "dropped": self.drops.total, "dropped_by_reason": dict(sorted(self.drops.by_reason.items())),
            "since_last_s": None if self._last_rx_s is None else round(max(0.0, now_s - self._last_rx_s), 3),
            "idle_s": round(self.idle_s(), 3),
            "alive": sorted(self._alive) if self._alive_seen else None,
            "agents_reporting": len(self._agents_seen),
        }

    @staticmethod
    def _public(row: Mapping[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in row.items() if not k.startswith("_")}

    def snapshot(self, now_s: float) -> dict[str, Any]:
        """Everything a page needs to draw the current state at once: scene, latest frame, history, trails."""
        return {
            "kind": "snapshot", "epoch": self.epoch, "seq": self.seq, "scene": self.scene.to_json(),
            "frame": self._frame, "rows": [self._public(r) for r in self._history],
            "trail": [[step, t] for _, step, t in self._trail], "info": self.info(now_s),
        }

    def update_since(self, seq: int, epoch: int, now_s: float) -> dict[str, Any]:
        """What a page that has seen ``seq`` of ``epoch`` is missing: the latest frame if newer, the rows and
        trail frames accepted after ``seq`` (a row may replace one of the same step); a snapshot instead if the
        page is of another epoch or further behind than the history reaches."""
        oldest = self._history[0]["seq"] if self._history else self.seq + 1
        if epoch != self.epoch or seq > self.seq or (seq < self.seq and seq + 1 < oldest):
            return self.snapshot(now_s)
        frame = self._frame if self._frame is not None and self._frame["seq"] > seq else None
        rows: list[dict[str, Any]] = []
        for r in reversed(self._history):
            if r["seq"] <= seq:
                break
            rows.append(self._public(r))
        trail = [[step, t] for s, step, t in self._trail if s > seq]
        return {"kind": "update", "epoch": self.epoch, "seq": self.seq, "frame": frame, "rows": rows[::-1],
                "trail": trail, "info": self.info(now_s)}
