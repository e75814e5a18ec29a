"""Wire messages (the wire contract: docs/wire.md, "Messages"), validated at construction.

Every message is a frozen dataclass with a type tag ``TYPE`` and a version ``VERSION`` (5). Construction
validates types, shapes, finiteness and ranges and raises ``InvalidMessage(reason)`` ("we did something
illegal"); ``codec.decode`` turns the same failures into ``DecodeError(reason)`` ("the peer did"), so a
received message that exists is a valid one.

Representation (decided once, for the consumers' convenience):

- vectors and matrices are read-only ``numpy`` float64 arrays: ``(2,)`` for a position or control, ``(2, 2)``
  for a covariance, ``(N, 2)`` for per-robot rows (robot order); constructors also accept sequences;
- id lists, edge lists and records are stored as tuples (``Sequence`` in the annotations, so lists are
  accepted on construction), per-neighbour values ``dict[int, (2,) array]``, diagnostics
  ``dict[str, float | int]`` (ints stay ints), control-body lists tuples;
- on the wire (``to_wire``/``from_wire``): vectors are msgpack lists of float64 (bit-exact round trip),
  ``(2, 2)`` and ``(N, 2)`` are lists of rows, per-neighbour maps are lists of ``[id, x, y]`` (msgpack map keys
  are strings only), ``NodeRecord`` is a map.

Equality (``==``) compares field values (arrays with ``numpy.array_equal``); messages are not hashable.
The field checkers live in :mod:`fields`. Kept out: msgpack itself, size limits, sender and step checks (``codec``).

Why one module past 400 lines: the wire contract is one set of message classes, one per message, beside each other
so that versions and field rules stay consistent (docs/wire.md).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Final, Self, cast

import numpy as np

from transport.fields import (
    MAX_DIAG,
    MAX_EDGES,
    MAX_NAME_LEN,
    MAX_ROBOTS,
    REASONS,
    ControlValue,
    FloatArray,
    InvalidMessage,
    check_body,
    check_bool,
    check_cov,
    check_edges,
    check_float,
    check_ids,
    check_int,
    check_number_map,
    check_row_map,
    check_rows,
    check_seq,
    check_str,
    check_vec,
    check_vec_map,
    fast_ids,
    fast_rows,
    fast_triples,
    fast_uint,
    fast_vec2,
    from_wire_mat,
    from_wire_vec,
    frozen,
    require_fields,
    row_map_from_wire,
    row_map_to_wire,
    same_value,
    set_field,
    to_wire_mat,
    to_wire_vec,
    vec_map_from_wire,
    vec_map_to_wire,
)

__all__ = [
    "MAX_DIAG",
    "MAX_EDGES",
    "MAX_NAME_LEN",
    "MAX_ROBOTS",
    "MESSAGE_TYPES",
    "REASONS",
    "AdmmMsg",
    "AgentTelemetry",
    "Beacon",
    "Command",
    "Control",
    "ControlValue",
    "FloatArray",
    "InvalidMessage",
    "Message",
    "NodeRecord",
    "Observation",
    "Pose",
    "Radio",
    "StepTelemetry",
    "TreeMsg",
    "from_wire_mat",
    "from_wire_vec",
    "full_checks_only",
    "to_wire_mat",
    "to_wire_vec",
]

# ---------------------------------------------------------------------------------------------- messages


def _wire_value(value: object) -> Any:
    """A field value in msgpack-ready form: arrays and tuples become (nested) lists of Python scalars."""
    if isinstance(value, np.ndarray):
        return value.tolist()  # float64 -> Python float: bit-exact
    if isinstance(value, tuple):
        return [_wire_value(v) for v in value]
    if isinstance(value, NodeRecord):
        return value.to_wire()
    if isinstance(value, Mapping):
        return {k: _wire_value(v) for k, v in value.items()}
    return value


class Message:
    """Base of the wire messages: value equality, the wire-field interface."""

    TYPE: ClassVar[str]
    VERSION: ClassVar[int] = 5
    """The wire version every message carries as ``v`` (what changed in each: docs/wire.md, "Versions")."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self.__dict__.keys() == other.__dict__.keys() and all(
            same_value(value, other.__dict__[name]) for name, value in self.__dict__.items()
        )

    def to_wire(self) -> dict[str, Any]:
        """The message fields as msgpack-ready values (without ``type`` and ``v``)."""
        return {name: _wire_value(value) for name, value in self.__dict__.items()}

    @classmethod
    def unchecked(cls, **values: Any) -> Self:
        """The message from field values that are already valid, without running the checks.

        For the hot paths only: a decoder that has just checked the wire form, or a sender publishing values
        its own code computed (the receivers validate whatever arrives). Every field must be given in its
        stored form (tuples, read-only arrays, ``dict[int, (2,) array]``)."""
        names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
        if values.keys() != set(names):
            raise TypeError(f"{cls.__name__}.unchecked needs exactly the fields {names}")
        obj = object.__new__(cls)
        obj.__dict__.update((name, values[name]) for name in names)
        return obj

    @classmethod
    def from_wire(cls, wire: Mapping[str, Any]) -> Self:
        """The message from its wire fields (without ``type`` and ``v``); raises ``InvalidMessage``.

        The wire names are the field names, all required; the constructor validates. Messages whose wire form
        differs from the field form override this."""
        require_fields(wire, [f.name for f in fields(cls)])  # type: ignore[arg-type]
        return cls(**wire)


@dataclass(frozen=True, eq=False)
class Observation(Message):
    """sim -> agent at step k: noisy position ``x_hat`` (2,), its covariance ``cov`` (2, 2) (symmetric, PSD),
    the task ``target`` (2,) and the team size. Nothing else: who is alive or in range is not the robot's
    to be told (docs/architecture.md, "What a robot knows")."""

    TYPE: ClassVar[str] = "obs"
    rid: int
    step: int
    x_hat: FloatArray
    cov: FloatArray
    target: FloatArray
    n_robots: int

    def __post_init__(self) -> None:
        set_field(self, "rid", check_int(self.rid, "rid"))
        set_field(self, "step", check_int(self.step, "step"))
        set_field(self, "x_hat", check_vec(self.x_hat, "x_hat"))
        set_field(self, "cov", check_cov(self.cov, "cov"))
        set_field(self, "target", check_vec(self.target, "target"))
        set_field(self, "n_robots", check_int(self.n_robots, "n_robots", 1, MAX_ROBOTS))


@dataclass(frozen=True, eq=False)
class Pose(Message):
    """robot localization -> its own agent (no sim): step (the localization's sequence number), position
    estimate ``x_hat`` (2,) and its covariance ``cov`` (2, 2), symmetric PSD."""

    TYPE: ClassVar[str] = "pose"
    rid: int
    step: int
    x_hat: FloatArray
    cov: FloatArray

    def __post_init__(self) -> None:
        set_field(self, "rid", check_int(self.rid, "rid"))
        set_field(self, "step", check_int(self.step, "step"))
        set_field(self, "x_hat", check_vec(self.x_hat, "x_hat"))
        set_field(self, "cov", check_cov(self.cov, "cov"))


@dataclass(frozen=True, eq=False)
class Radio(Message):
    """sim -> the agent hosts' delivery layer (simulation only, never a core): the radio of step k, i.e. the
    robots whose radio is on (``alive``) and the undirected links ``(i, j)``, ``i < j``, between them that
    carry messages this step (true range, optional link loss)."""

    TYPE: ClassVar[str] = "radio"
    step: int
    alive: Sequence[int]
    links: Sequence[tuple[int, int]]

    def __post_init__(self) -> None:
        set_field(self, "step", check_int(self.step, "step"))
        set_field(self, "alive", check_ids(self.alive, "alive"))
        set_field(self, "links", check_edges(self.links, "links"))


@dataclass(frozen=True, eq=False)
class Beacon(Message):
    """agent -> neighbours at step k: estimate, covariance, nominal control, subgroup, known tree edges."""

    TYPE: ClassVar[str] = "beacon"
    rid: int
    step: int
    x_hat: FloatArray
    cov: FloatArray
    u_nom: FloatArray
    group: int
    tree_edges: Sequence[tuple[int, int]]

    def __post_init__(self) -> None:
        set_field(self, "rid", check_int(self.rid, "rid"))
        set_field(self, "step", check_int(self.step, "step"))
        set_field(self, "x_hat", check_vec(self.x_hat, "x_hat"))
        set_field(self, "cov", check_cov(self.cov, "cov"))
        set_field(self, "u_nom", check_vec(self.u_nom, "u_nom"))
        set_field(self, "group", check_int(self.group, "group"))
        set_field(self, "tree_edges", check_edges(self.tree_edges, "tree_edges"))


@dataclass(frozen=True)
class NodeRecord:
    """One Dec-LCT record: ``node``'s neighbours and the edge weights to them (same length; finite, or +inf for
    an edge the tree may not use: its line of sight is blocked), and the subgroup ``node`` belongs to."""

    node: int
    nbrs: Sequence[int]
    weights: Sequence[float]
    group: int = 0

    def __post_init__(self) -> None:
        set_field(self, "node", check_int(self.node, "node"))
        set_field(self, "nbrs", check_ids(self.nbrs, "nbrs"))
        raw = check_seq(self.weights, "weights", MAX_ROBOTS)
        if all(type(w) is float for w in raw) and all(_weight_ok(w) for w in cast("Sequence[float]", raw)):
            weights = tuple(cast("Sequence[float]", raw))  # fast path: Python floats, finite or +inf
        else:
            weights = tuple(math.inf if _is_pos_inf(w) else check_float(w, f"weights[{i}]")
                            for i, w in enumerate(raw))
        if len(weights) != len(self.nbrs):
            raise InvalidMessage("bad_shape", f"{len(self.nbrs)} nbrs but {len(weights)} weights")
        set_field(self, "weights", weights)
        set_field(self, "group", check_int(self.group, "group"))

    @classmethod
    def unchecked(cls, node: int, nbrs: tuple[int, ...], weights: tuple[float, ...], group: int) -> Self:
        """The record from values that are already valid, without the checks (see ``Message.unchecked``)."""
        rec = object.__new__(cls)
        rec.__dict__.update(node=node, nbrs=nbrs, weights=weights, group=group)
        return rec

    def to_wire(self) -> dict[str, Any]:
        """The record as a msgpack map."""
        return {"node": self.node, "nbrs": list(self.nbrs), "weights": list(self.weights), "group": self.group}

    @classmethod
    def from_wire(cls, wire: object) -> Self:
        """The record from its msgpack map; raises ``InvalidMessage``."""
        if not isinstance(wire, Mapping):
            raise InvalidMessage("bad_type", "a record must be a map")
        require_fields(wire, ("node", "nbrs", "weights", "group"))
        return cls(wire["node"], wire["nbrs"], wire["weights"], wire["group"])


@dataclass(frozen=True, eq=False)
class TreeMsg(Message):
    """agent -> neighbours: Dec-LCT protocol round ``round`` of step k: the records the sender relays, the edges
    it adopted, whether its view is complete, and the nodes whose records it took since its previous message of
    the step (``have``, since wire version 5) (docs/algorithms.md, "Dec-LCT tree agreement")."""

    TYPE: ClassVar[str] = "tree"
    rid: int
    step: int
    round: int
    records: Sequence[NodeRecord]
    adopted: Sequence[tuple[int, int]]
    complete: bool
    have: Sequence[int] = ()

    def __post_init__(self) -> None:
        set_field(self, "rid", check_int(self.rid, "rid"))
        set_field(self, "step", check_int(self.step, "step"))
        set_field(self, "round", check_int(self.round, "round"))
        records: list[NodeRecord] = []
        for i, record in enumerate(check_seq(self.records, "records", MAX_ROBOTS)):
            if not isinstance(record, NodeRecord):
                raise InvalidMessage("bad_type", f"records[{i}] is not a NodeRecord")
            records.append(record)
        if len({r.node for r in records}) != len(records):
            raise InvalidMessage("duplicate_id", "records repeat a node")
        set_field(self, "records", tuple(records))
        set_field(self, "adopted", check_edges(self.adopted, "adopted"))
        set_field(self, "complete", check_bool(self.complete, "complete"))
        set_field(self, "have", check_ids(self.have, "have"))

    @classmethod
    def from_wire(cls, wire: Mapping[str, Any]) -> Self:
        if _fast_paths and wire.keys() == _TREE_FIELDS:  # fast path: the exact wire form, checked once
            w = wire
            raw = w["records"]
            adopted = w["adopted"]
            have = fast_ids(w["have"])
            if fast_uint(w["rid"]) and fast_uint(w["step"]) and fast_uint(w["round"]) \
                    and type(w["complete"]) is bool and have is not None and type(raw) is list \
                    and len(raw) <= MAX_ROBOTS and type(adopted) is list and len(adopted) <= MAX_EDGES:
                recs = [_fast_record(r) for r in raw]
                if None not in recs and len({r.node for r in recs if r is not None}) == len(recs):
                    return cls.unchecked(rid=w["rid"], step=w["step"], round=w["round"], records=tuple(recs),
                                         adopted=check_edges(adopted, "adopted"), complete=w["complete"], have=have)
        require_fields(wire, [f.name for f in fields(cls)])
        records = tuple(NodeRecord.from_wire(r) for r in check_seq(wire["records"], "records", MAX_ROBOTS))
        return cls(**{**wire, "records": records})


def _weight_ok(w: float) -> bool:
    """A record weight: finite, or +inf (an ineligible edge); not nan, not -inf."""
    return -math.inf < w <= math.inf


def _is_pos_inf(w: object) -> bool:
    return isinstance(w, float | np.floating) and not isinstance(w, bool) and float(w) == math.inf


_TREE_FIELDS: Final = frozenset(f.name for f in fields(TreeMsg))
_RECORD_FIELDS: Final = frozenset(("node", "nbrs", "weights", "group"))


def _fast_record(r: object) -> NodeRecord | None:
    """The record if ``r`` is its exact wire form with valid values, else None (then the full checks run)."""
    if type(r) is not dict or r.keys() != _RECORD_FIELDS:
        return None
    node, group, weights = r["node"], r["group"], r["weights"]
    nbrs = fast_ids(r["nbrs"])
    if nbrs is None or not fast_uint(node) or not fast_uint(group) or type(weights) is not list \
            or len(weights) != len(nbrs) or (weights and set(map(type, weights)) != {float}) \
            or not all(map(_weight_ok, weights)):
        return None
    return NodeRecord.unchecked(node, nbrs, tuple(weights), group)


@dataclass(frozen=True, eq=False)
class AdmmMsg(Message):
    """agent -> neighbours: C-ADMM iteration ``iteration`` of step k (docs/algorithms.md, "C-ADMM").

    ``own`` is this robot's value for itself; ``copies[j]`` its value for neighbour j; ``aux[j]`` an optional
    second value per neighbour (duals; may be empty); ``streak`` the consecutive converged iterations;
    ``done`` whether this robot stopped iterating; ``round`` and ``phase`` (a short name such as
    ``exchange``) say where in the protocol the message belongs; ``gifts[j]`` the slack (one value per pair
    row shared with j, in row order) this robot has given j so far this step, cumulative; ``short`` that its
    shares are infeasible (it needs slack from its partners); ``tree`` the sender's Dec-LCT message of the same
    message round when the tree agreement runs inside the C-ADMM rounds (a :class:`TreeMsg` with the same
    ``rid`` and ``step``; None otherwise, and once the sender's agreement is over). On the wire ``copies`` and
    ``aux`` are lists of ``[id, x, y]``, ``gifts`` a list of ``[id, g1, ..., gk]``, ``tree`` nil or the tree
    message's map without its ``type`` and ``v``.
    """

    TYPE: ClassVar[str] = "admm"
    rid: int
    step: int
    iteration: int
    own: FloatArray
    copies: Mapping[int, FloatArray]
    aux: Mapping[int, FloatArray] = field(default_factory=dict)
    streak: int = 0
    done: bool = False
    round: int = 0
    phase: str = "exchange"
    gifts: Mapping[int, FloatArray] = field(default_factory=dict)
    short: bool = False
    tree: TreeMsg | None = None

    def __post_init__(self) -> None:
        set_field(self, "rid", check_int(self.rid, "rid"))
        set_field(self, "step", check_int(self.step, "step"))
        set_field(self, "iteration", check_int(self.iteration, "iteration"))
        set_field(self, "own", check_vec(self.own, "own"))
        set_field(self, "copies", check_vec_map(self.copies, "copies"))
        set_field(self, "aux", check_vec_map(self.aux, "aux"))
        set_field(self, "streak", check_int(self.streak, "streak"))
        set_field(self, "done", check_bool(self.done, "done"))
        set_field(self, "round", check_int(self.round, "round"))
        set_field(self, "phase", check_str(self.phase, "phase", empty_ok=False))
        set_field(self, "gifts", check_row_map(self.gifts, "gifts"))
        set_field(self, "short", check_bool(self.short, "short"))
        _check_inner_tree(self.tree, self.rid, self.step)

    def to_wire(self) -> dict[str, Any]:
        own = self.own
        return {"rid": self.rid, "step": self.step, "iteration": self.iteration,
                "own": [float(own[0]), float(own[1])], "copies": vec_map_to_wire(self.copies),
                "aux": vec_map_to_wire(self.aux), "streak": self.streak, "done": self.done, "round": self.round,
                "phase": self.phase, "gifts": row_map_to_wire(self.gifts), "short": self.short,
                "tree": None if self.tree is None else self.tree.to_wire()}

    @classmethod
    def from_wire(cls, wire: Mapping[str, Any]) -> Self:
        if _fast_paths and wire.keys() == _ADMM_FIELDS:  # fast path: the exact wire form, checked once
            w = wire
            phase, done = w["phase"], w["done"]
            if fast_uint(w["rid"]) and fast_uint(w["step"]) and fast_uint(w["iteration"]) \
                    and fast_uint(w["streak"]) and fast_uint(w["round"]) and type(done) is bool \
                    and type(w["short"]) is bool \
                    and type(phase) is str and 0 < len(phase) <= MAX_NAME_LEN:
                own = fast_vec2(w["own"])
                copies = fast_triples(w["copies"])
                aux = fast_triples(w["aux"])
                gifts = fast_rows(w["gifts"])
                inner = w["tree"]
                tree = None if inner is None else _inner_tree(inner)
                if own is not None and copies is not None and aux is not None and gifts is not None \
                        and (inner is None or (tree is not None and tree.rid == w["rid"] and tree.step == w["step"])):
                    return cls.unchecked(rid=w["rid"], step=w["step"], iteration=w["iteration"], own=own,
                                         copies=copies, aux=aux, streak=w["streak"], done=done, round=w["round"],
                                         phase=phase, gifts=gifts, short=w["short"], tree=tree)
        require_fields(wire, [f.name for f in fields(cls)])
        copies, aux = vec_map_from_wire(wire["copies"], "copies"), vec_map_from_wire(wire["aux"], "aux")
        gifts = row_map_from_wire(wire["gifts"], "gifts")
        inner = wire["tree"]
        if inner is not None and not isinstance(inner, Mapping):
            raise InvalidMessage("bad_type", "tree is neither nil nor a map")
        tree = None if inner is None else TreeMsg.from_wire(inner)
        return cls(**{**wire, "copies": copies, "aux": aux, "gifts": gifts, "tree": tree})


_ADMM_FIELDS: Final = frozenset(f.name for f in fields(AdmmMsg))


def _inner_tree(inner: object) -> TreeMsg | None:
    """The tree message inside an ADMM message, through the tree's fast path, or None (then the full checks
    run and say what is wrong)."""
    if type(inner) is not dict:
        return None
    try:
        return TreeMsg.from_wire(inner)
    except InvalidMessage:
        return None


def _check_inner_tree(tree: object, rid: int, step: int) -> None:
    if tree is None:
        return
    if not isinstance(tree, TreeMsg):
        raise InvalidMessage("bad_type", "tree is not a TreeMsg")
    if tree.rid != rid or tree.step != step:
        raise InvalidMessage("sender_mismatch", f"tree message of robot {tree.rid} step {tree.step} inside robot "
                             f"{rid}'s step {step} message")
_fast_paths = True


@contextlib.contextmanager
def full_checks_only() -> Iterator[None]:
    """Within the block, ADMM and tree messages decode through the full field checks alone (their one-pass
    fast paths off): the reference the fast paths are tested against, and the baseline of
    ``swarm bench wire``. Process-wide and not thread-safe: never for the runtime."""
    global _fast_paths
    saved, _fast_paths = _fast_paths, False
    try:
        yield
    finally:
        _fast_paths = saved


@dataclass(frozen=True, eq=False)
class Command(Message):
    """agent -> sim: the control ``u`` (2,) applied at step k, the nominal ``u_nom`` (2,), diagnostics, and
    the enforced tree edges incident to the agent (``edges``)."""

    TYPE: ClassVar[str] = "cmd"
    rid: int
    step: int
    u: FloatArray
    u_nom: FloatArray
    diag: Mapping[str, float | int] = field(default_factory=dict)
    edges: Sequence[tuple[int, int]] = ()

    def __post_init__(self) -> None:
        set_field(self, "rid", check_int(self.rid, "rid"))
        set_field(self, "step", check_int(self.step, "step"))
        set_field(self, "u", check_vec(self.u, "u"))
        set_field(self, "u_nom", check_vec(self.u_nom, "u_nom"))
        set_field(self, "diag", check_number_map(self.diag, "diag", floats_only=False))
        set_field(self, "edges", check_edges(self.edges, "edges"))


@dataclass(frozen=True, eq=False)
class StepTelemetry(Message):
    """sim -> anyone at step k, rows in robot order: ``truth``, ``measured`` and ``targets`` (N, 2),
    subgroup per robot, enforced ``edges`` (indices into the rows), metrics and a status word.

    Optional, together: ``estimates`` (N, 2) and ``est_cov`` (N, 2, 2), each robot's own position estimate and
    its (posterior) covariance as it reported them with its command; a row of NaN for a robot that reported
    none (other non-finite values are invalid, as are partial rows and a covariance that is not symmetric
    PSD). Both None: omitted from the wire, as in recordings made before they existed, which decode the same.
    """

    TYPE: ClassVar[str] = "telemetry_step"
    _OPTIONAL: ClassVar[tuple[str, str]] = ("estimates", "est_cov")
    step: int
    truth: FloatArray
    measured: FloatArray
    groups: Sequence[int]
    edges: Sequence[tuple[int, int]]
    targets: FloatArray
    metrics: Mapping[str, float] = field(default_factory=dict)
    status: str = "ok"
    estimates: FloatArray | None = None
    est_cov: FloatArray | None = None

    def __post_init__(self) -> None:
        set_field(self, "step", check_int(self.step, "step"))
        truth = check_rows(self.truth, "truth", 2, MAX_ROBOTS)
        n = truth.shape[0]
        set_field(self, "truth", truth)
        for name in ("measured", "targets"):
            rows = check_rows(getattr(self, name), name, 2, MAX_ROBOTS)
            if rows.shape[0] != n:
                raise InvalidMessage("bad_shape", f"{name} has {rows.shape[0]} rows, truth has {n}")
            set_field(self, name, rows)
        groups = check_ids(self.groups, "groups", unique=False)
        if len(groups) != n:
            raise InvalidMessage("bad_shape", f"groups has {len(groups)} entries, truth has {n} rows")
        set_field(self, "groups", groups)
        set_field(self, "edges", check_edges(self.edges, "edges", n_nodes=n))
        set_field(self, "metrics", check_number_map(self.metrics, "metrics", floats_only=True))
        set_field(self, "status", check_str(self.status, "status"))
        if (self.estimates is None) != (self.est_cov is None):
            raise InvalidMessage("missing_field", "estimates and est_cov come together (or neither)")
        if self.estimates is not None:
            est = self._block(self.estimates, "estimates", (n, 2))
            cov = self._block(self.est_cov, "est_cov", (n, 2, 2))
            none_e, none_c = np.isnan(est), np.isnan(cov).reshape(n, 4)
            gone = none_e.all(axis=1)
            if not ((gone == none_e.any(axis=1)) & (none_c.all(axis=1) == none_c.any(axis=1))
                    & (gone == none_c.all(axis=1))).all():
                raise InvalidMessage("not_finite", "estimates/est_cov: a robot's row is partly NaN")
            c = cov[~gone]
            a, b, b2, d = c[:, 0, 0], c[:, 0, 1], c[:, 1, 0], c[:, 1, 1]
            if (np.abs(b - b2) > 1e-9 * np.maximum(1.0, np.maximum(np.abs(b), np.abs(b2)))).any():
                raise InvalidMessage("not_symmetric", "est_cov has a non-symmetric row")
            if ((a < 0.0) | (d < 0.0) | (a * d - b * b2 < -1e-12 * np.maximum(1.0, a * d))).any():
                raise InvalidMessage("not_psd", "est_cov has a row that is not positive semidefinite")
            set_field(self, "estimates", frozen(est))
            set_field(self, "est_cov", frozen(cov))

    @staticmethod
    def _block(value: object, name: str, shape: tuple[int, ...]) -> FloatArray:
        """A float64 array of exactly ``shape`` from an array or nested lists; NaN kept, infinities refused."""
        try:
            raw = np.asarray(value)
        except (ValueError, TypeError):  # ragged nesting
            raise InvalidMessage("bad_shape", f"{name} is not a {shape} array") from None
        if raw.dtype.kind not in "fiu" and not (raw.size == 0 and raw.dtype.kind in "fiuO"):
            raise InvalidMessage("bad_type", f"{name} must hold numbers, got {raw.dtype.kind!r} entries")
        if raw.shape != shape:
            raise InvalidMessage("bad_shape", f"{name} has shape {raw.shape}, expected {shape}")
        out = np.array(raw, dtype=np.float64)
        if np.isinf(out).any():
            raise InvalidMessage("not_finite", f"{name} has an infinite entry")
        return out

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        if self.__dict__.keys() != other.__dict__.keys():
            return False
        for name, mine in self.__dict__.items():
            theirs = other.__dict__[name]
            if name in self._OPTIONAL and isinstance(mine, np.ndarray) and isinstance(theirs, np.ndarray):
                if not np.array_equal(mine, theirs, equal_nan=True):  # NaN rows: "no estimate" on both sides
                    return False
            elif not same_value(mine, theirs):
                return False
        return True

    def to_wire(self) -> dict[str, Any]:
        wire = super().to_wire()
        if self.estimates is None:
            for name in self._OPTIONAL:
                del wire[name]
        return wire

    @classmethod
    def from_wire(cls, wire: Mapping[str, Any]) -> Self:
        require_fields(wire, [f.name for f in fields(cls) if f.name not in cls._OPTIONAL], optional=cls._OPTIONAL)
        return cls(**wire)


@dataclass(frozen=True, eq=False)
class AgentTelemetry(Message):
    """agent -> anyone at step k: timings, iterations, residuals, fallbacks (small, finite numbers)."""

    TYPE: ClassVar[str] = "telemetry_agent"
    rid: int
    step: int
    diag: Mapping[str, float | int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_field(self, "rid", check_int(self.rid, "rid"))
        set_field(self, "step", check_int(self.step, "step"))
        set_field(self, "diag", check_number_map(self.diag, "diag", floats_only=False))


@dataclass(frozen=True, eq=False)
class Control(Message):
    """Run control (``start``, ``stop``, ``faults``, ...): a kind and a flat body of scalars or scalar lists
    (lists are stored as tuples)."""

    TYPE: ClassVar[str] = "ctl"
    kind: str
    body: Mapping[str, ControlValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_field(self, "kind", check_str(self.kind, "kind", empty_ok=False))
        set_field(self, "body", check_body(self.body, "body"))


MESSAGE_TYPES: Final[Mapping[str, type[Message]]] = {
    cls.TYPE: cls
    for cls in (Observation, Pose, Radio, Beacon, TreeMsg, AdmmMsg, Command, StepTelemetry, AgentTelemetry, Control)
}
"""Type tag -> message class."""
