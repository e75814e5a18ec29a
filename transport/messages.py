"""Wire messages (the shared wire contract of ARCHITECTURE.md section 3), validated at construction.

Every message is a frozen dataclass with a type tag ``TYPE`` and a version ``VERSION`` (1). Construction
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
Kept out: msgpack itself, size limits, sender and step checks (``codec``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Final, Self, TypeAlias, cast

import numpy as np
from numpy.typing import NDArray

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
    "Links",
    "Message",
    "NodeRecord",
    "Observation",
    "StepTelemetry",
    "TreeMsg",
    "from_wire_mat",
    "from_wire_vec",
    "to_wire_mat",
    "to_wire_vec",
]

FloatArray: TypeAlias = NDArray[np.float64]
Scalar: TypeAlias = str | int | float | bool
ControlValue: TypeAlias = Scalar | Sequence[Scalar]

MAX_ROBOTS: Final = 10_000
"""Cap on robot-indexed lists (alive ids, neighbours, per-robot rows, tree records)."""
MAX_EDGES: Final = 65_536
"""Cap on edge lists."""
MAX_DIAG: Final = 256
"""Cap on entries of diagnostics, metrics and control bodies."""
MAX_NAME_LEN: Final = 64
"""Cap on diagnostic names, statuses and control kinds."""
MAX_TEXT_LEN: Final = 4096
"""Cap on string values of a control body."""
_SHAPE_SLACK: Final = 64
"""Short lists up to this length get a shape check (``bad_shape``) rather than a size check."""
_INT_MAX: Final = 2**63 - 1
MAX_ID: Final = 2**53
"""Largest robot id the vector-map fast path accepts (exact in float64 arithmetic elsewhere)."""
_INT_MIN: Final = -(2**63)

REASONS: Final = frozenset(
    {
        "too_large",
        "not_msgpack",
        "not_a_map",
        "bad_version",
        "unknown_type",
        "unexpected_type",
        "missing_field",
        "unknown_field",
        "bad_type",
        "bad_shape",
        "not_finite",
        "out_of_range",
        "duplicate_id",
        "not_symmetric",
        "not_psd",
        "sender_mismatch",
        "stale_step",
    }
)
"""Every reason an ``InvalidMessage`` or ``codec.DecodeError`` can carry."""


class InvalidMessage(ValueError):
    """A message field is invalid; ``reason`` is one of ``REASONS``, ``detail`` says which field and why."""

    def __init__(self, reason: str, detail: str = "") -> None:
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


# ---------------------------------------------------------------------------------------------- checkers


def _int(value: object, name: str, lo: int = 0, hi: int = _INT_MAX) -> int:
    if type(value) is int and lo <= value <= hi:  # fast path: what the wire carries
        return value
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise InvalidMessage("bad_type", f"{name} must be an int, got {type(value).__name__}")
    out = int(value)
    if not lo <= out <= hi:
        raise InvalidMessage("out_of_range", f"{name}={out} outside [{lo}, {hi}]")
    return out


def _bool(value: object, name: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise InvalidMessage("bad_type", f"{name} must be a bool, got {type(value).__name__}")
    return bool(value)


def _float(value: object, name: str) -> float:
    if type(value) is float and math.isfinite(value):  # fast path: what the wire carries
        return value
    if isinstance(value, bool | np.bool_) or not isinstance(value, float | int | np.floating | np.integer):
        raise InvalidMessage("bad_type", f"{name} must be a number, got {type(value).__name__}")
    out = float(value)
    if not math.isfinite(out):
        raise InvalidMessage("not_finite", f"{name} is {out}")
    return out


def _str(value: object, name: str, max_len: int = MAX_NAME_LEN, empty_ok: bool = True) -> str:
    if not isinstance(value, str):
        raise InvalidMessage("bad_type", f"{name} must be a string, got {type(value).__name__}")
    if len(value) > max_len or (not empty_ok and not value):
        raise InvalidMessage("out_of_range", f"{name} has length {len(value)}")
    return value


def _seq(value: object, name: str, max_len: int) -> Sequence[object]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple):
        raise InvalidMessage("bad_type", f"{name} must be a list, got {type(value).__name__}")
    if len(value) > max_len:
        raise InvalidMessage("out_of_range", f"{name} has {len(value)} entries, more than {max_len}")
    return value


def _frozen(array: FloatArray) -> FloatArray:
    array.setflags(write=False)
    return array


def _rows(value: object, name: str, cols: int, max_rows: int) -> FloatArray:
    """An ``(N, cols)`` float64 array from an array or a list of rows."""
    if isinstance(value, np.ndarray) and value.dtype.kind in "fiu":
        if value.ndim != 2 or value.shape[1] != cols:
            raise InvalidMessage("bad_shape", f"{name} has shape {value.shape}, expected (N, {cols})")
        if value.shape[0] > max_rows:
            raise InvalidMessage("out_of_range", f"{name} has {value.shape[0]} rows, more than {max_rows}")
        out = np.array(value, dtype=np.float64)
        if not np.isfinite(out).all():
            raise InvalidMessage("not_finite", f"{name} has a non-finite entry")
        return _frozen(out)
    rows = _seq(value, name, max_rows)
    if all(type(r) is list and len(r) == cols for r in rows) and set(
        map(type, itertools.chain.from_iterable(cast("list[list[object]]", rows)))
    ) <= {float}:
        fast = np.array(rows, dtype=np.float64).reshape(len(rows), cols)  # fast path: a list of float rows
        if np.isfinite(fast).all():
            return _frozen(fast)
    data = np.empty((len(rows), cols), dtype=np.float64)
    for i, row in enumerate(rows):
        entries = _seq(row, f"{name}[{i}]", _SHAPE_SLACK)
        if len(entries) != cols:
            raise InvalidMessage("bad_shape", f"{name}[{i}] has {len(entries)} entries, expected {cols}")
        for j, entry in enumerate(entries):
            data[i, j] = _float(entry, f"{name}[{i}][{j}]")
    return _frozen(data)


def _vec(value: object, name: str, n: int = 2) -> FloatArray:
    """An ``(n,)`` float64 array from an array or a sequence of numbers."""
    if isinstance(value, np.ndarray) and value.dtype.kind in "fiu":
        if value.shape != (n,):
            raise InvalidMessage("bad_shape", f"{name} has shape {value.shape}, expected ({n},)")
        if value.dtype == np.float64 and not value.flags.writeable:  # fast path: an already frozen vector
            if not all(map(math.isfinite, value.tolist())):
                raise InvalidMessage("not_finite", f"{name} has a non-finite entry")
            return value
        out = np.array(value, dtype=np.float64)
        if not np.isfinite(out).all():
            raise InvalidMessage("not_finite", f"{name} has a non-finite entry")
        return _frozen(out)
    entries = _seq(value, name, _SHAPE_SLACK)
    if len(entries) != n:
        raise InvalidMessage("bad_shape", f"{name} has {len(entries)} entries, expected {n}")
    if set(map(type, entries)) == {float} and all(map(math.isfinite, cast("Sequence[float]", entries))):
        return _frozen(np.array(entries, dtype=np.float64))  # fast path: finite floats
    return _frozen(np.array([_float(e, f"{name}[{i}]") for i, e in enumerate(entries)], dtype=np.float64))


def _mat22(value: object, name: str) -> FloatArray:
    out = _rows(value, name, 2, _SHAPE_SLACK)
    if out.shape != (2, 2):
        raise InvalidMessage("bad_shape", f"{name} has shape {out.shape}, expected (2, 2)")
    return out


def _cov(value: object, name: str) -> FloatArray:
    """A symmetric positive-semidefinite ``(2, 2)`` covariance."""
    cov = _mat22(value, name)
    if abs(cov[0, 1] - cov[1, 0]) > 1e-9 * max(1.0, abs(cov[0, 1]), abs(cov[1, 0])):
        raise InvalidMessage("not_symmetric", f"{name} is not symmetric")
    det = cov[0, 0] * cov[1, 1] - cov[0, 1] * cov[1, 0]
    if cov[0, 0] < 0.0 or cov[1, 1] < 0.0 or det < -1e-12 * max(1.0, cov[0, 0] * cov[1, 1]):
        raise InvalidMessage("not_psd", f"{name} is not positive semidefinite")
    return cov


def _ids(value: object, name: str, max_len: int = MAX_ROBOTS, unique: bool = True) -> tuple[int, ...]:
    items = _seq(value, name, max_len)
    out: tuple[int, ...]
    ints = cast("Sequence[int]", items)
    if set(map(type, items)) <= {int} and (not ints or (min(ints) >= 0 and max(ints) <= _INT_MAX)):
        out = tuple(ints)  # fast path: ints in range
    else:
        out = tuple(_int(v, f"{name}[{i}]") for i, v in enumerate(items))
    if unique and len(set(out)) != len(out):
        raise InvalidMessage("duplicate_id", f"{name} repeats an id")
    return out


def _edges(value: object, name: str, n_nodes: int | None = None) -> tuple[tuple[int, int], ...]:
    out: list[tuple[int, int]] = []
    hi = _INT_MAX if n_nodes is None else n_nodes - 1
    for k, pair in enumerate(_seq(value, name, MAX_EDGES)):
        if isinstance(pair, list | tuple) and len(pair) == 2:
            i, j = pair
            if type(i) is int and type(j) is int and 0 <= i <= hi and 0 <= j <= hi and i != j:
                out.append((i, j))  # fast path
                continue
        ends = _seq(pair, f"{name}[{k}]", _SHAPE_SLACK)
        if len(ends) != 2:
            raise InvalidMessage("bad_shape", f"{name}[{k}] has {len(ends)} ends, expected 2")
        i, j = _int(ends[0], f"{name}[{k}][0]", 0, hi), _int(ends[1], f"{name}[{k}][1]", 0, hi)
        if i == j:
            raise InvalidMessage("out_of_range", f"{name}[{k}] is a self loop ({i}, {i})")
        out.append((i, j))
    return tuple(out)


def _vec_map(value: object, name: str) -> dict[int, FloatArray]:
    if not isinstance(value, Mapping):
        raise InvalidMessage("bad_type", f"{name} must be a mapping id -> (2,)")
    if len(value) > MAX_ROBOTS:
        raise InvalidMessage("out_of_range", f"{name} has more than {MAX_ROBOTS} entries")
    items = list(value.items())
    if items and all(type(k) is int and 0 <= k <= MAX_ID and isinstance(v, np.ndarray) and v.shape == (2,)
                     and v.dtype == np.float64 for k, v in items):
        block = np.array([v for _, v in items], dtype=np.float64)  # fast path: one frozen block, row views
        if not np.isfinite(block).all():
            raise InvalidMessage("not_finite", f"{name} has a non-finite entry")
        block.setflags(write=False)
        return dict(zip([k for k, _ in items], block, strict=True))
    return {_int(k, f"{name} key"): _vec(v, f"{name}[{k}]") for k, v in items}


def _vec_map_from_wire(value: object, name: str) -> dict[int, FloatArray]:
    out: dict[int, FloatArray] = {}
    items = _seq(value, name, MAX_ROBOTS)
    if all(type(t) is list and len(t) == 3 and type(t[0]) is int and 0 <= t[0] <= MAX_ID
           and type(t[1]) is float and type(t[2]) is float for t in items):
        # fast path: one array for all [id, x, y] triples, rows handed out as frozen views
        block = np.array([t[1:] for t in items], dtype=np.float64).reshape(len(items), 2)  # type: ignore[index]
        if np.isfinite(block).all():
            block.setflags(write=False)
            ids = [cast("list[int]", t)[0] for t in items]
            if len(set(ids)) != len(ids):
                raise InvalidMessage("duplicate_id", f"{name} repeats an id")
            return dict(zip(ids, block, strict=True))
    for k, triple in enumerate(items):
        entries = _seq(triple, f"{name}[{k}]", _SHAPE_SLACK)
        if len(entries) != 3:
            raise InvalidMessage("bad_shape", f"{name}[{k}] must be [id, x, y]")
        rid = _int(entries[0], f"{name}[{k}][0]")
        if rid in out:
            raise InvalidMessage("duplicate_id", f"{name} repeats id {rid}")
        out[rid] = _vec(entries[1:], f"{name}[{rid}]")
    return out


def _fast_uint(v: object) -> bool:
    return type(v) is int and 0 <= v <= _INT_MAX


def _fast_vec2(v: object) -> FloatArray | None:
    """A frozen (2,) array if ``v`` is the wire's exact form (a list of two finite floats), else None."""
    if type(v) is list and len(v) == 2 and type(v[0]) is float and type(v[1]) is float \
            and math.isfinite(v[0]) and math.isfinite(v[1]):
        return _frozen(np.array(v))
    return None


def _fast_triples(items: object) -> dict[int, FloatArray] | None:
    """``{id: (2,) frozen row}`` if ``items`` is the wire's exact form of a vector map (a list of
    ``[int id, float, float]`` with distinct ids and finite values), else None (the caller then runs the full
    checks, which name the fault)."""
    if type(items) is not list or len(items) > MAX_ROBOTS:
        return None
    ids: list[int] = []
    flat: list[float] = []
    isfinite = math.isfinite
    for t in items:
        if type(t) is not list or len(t) != 3:
            return None
        i, x, y = t
        if type(i) is not int or not 0 <= i <= MAX_ID or type(x) is not float or type(y) is not float \
                or not isfinite(x) or not isfinite(y):
            return None
        ids.append(i)
        flat += (x, y)
    if len(set(ids)) != len(ids):
        return None
    if not ids:
        return {}
    block = np.array(flat).reshape(len(ids), 2)
    block.setflags(write=False)
    return dict(zip(ids, block, strict=True))


def _fast_ids(v: object, max_len: int = MAX_ROBOTS) -> tuple[int, ...] | None:
    """The ids as a tuple if ``v`` is a list of distinct in-range ints, else None."""
    if type(v) is not list or len(v) > max_len:
        return None
    if v and (set(map(type, v)) != {int} or min(v) < 0 or max(v) > _INT_MAX or len(set(v)) != len(v)):
        return None
    return tuple(v)


def _vec_map_to_wire(value: Mapping[int, FloatArray]) -> list[list[float | int]]:
    return [[rid, float(v[0]), float(v[1])] for rid, v in value.items()]


def _number_map(value: object, name: str, floats_only: bool) -> dict[str, float | int]:
    if not isinstance(value, Mapping):
        raise InvalidMessage("bad_type", f"{name} must be a mapping str -> number")
    if len(value) > MAX_DIAG:
        raise InvalidMessage("out_of_range", f"{name} has more than {MAX_DIAG} entries")
    out: dict[str, float | int] = {}
    for k, v in value.items():
        key = _str(k, f"{name} key", empty_ok=False)
        if not floats_only and isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_):
            out[key] = _int(v, f"{name}[{key}]", _INT_MIN, _INT_MAX)
        else:
            out[key] = _float(v, f"{name}[{key}]")
    return out


def _scalar(value: object, name: str) -> Scalar:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, str):
        return _str(value, name, MAX_TEXT_LEN)
    if isinstance(value, int | np.integer):
        return _int(value, name, _INT_MIN, _INT_MAX)
    return _float(value, name)


def _body(value: object, name: str) -> dict[str, ControlValue]:
    if not isinstance(value, Mapping):
        raise InvalidMessage("bad_type", f"{name} must be a mapping")
    if len(value) > MAX_DIAG:
        raise InvalidMessage("out_of_range", f"{name} has more than {MAX_DIAG} entries")
    out: dict[str, ControlValue] = {}
    for k, v in value.items():
        key = _str(k, f"{name} key", empty_ok=False)
        if isinstance(v, list | tuple):
            out[key] = tuple(_scalar(e, f"{name}[{key}][{i}]") for i, e in enumerate(_seq(v, key, 1024)))
        else:
            out[key] = _scalar(v, f"{name}[{key}]")
    return out


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


def _same(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and np.array_equal(a, b)
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def _fields_of(wire: Mapping[str, object], names: Iterable[str], optional: Iterable[str] = ()) -> None:
    """Raise unless ``wire`` has exactly the fields ``names`` (plus any of ``optional``)."""
    required = set(names)
    missing = required - wire.keys()
    if missing:
        raise InvalidMessage("missing_field", f"missing {sorted(missing)}")
    unknown = wire.keys() - required - set(optional)
    if unknown:
        raise InvalidMessage("unknown_field", f"unknown {sorted(repr(k)[:40] for k in unknown)}")


# ---------------------------------------------------------------------------------------------- array wire helpers


def to_wire_vec(value: FloatArray | Sequence[float]) -> list[float]:
    """A finite ``(n,)`` vector as a list of Python floats (float64, bit-exact)."""
    return [float(x) for x in np.asarray(value, dtype=np.float64).reshape(-1)]


def from_wire_vec(value: object, n: int = 2, name: str = "vector") -> FloatArray:
    """A read-only ``(n,)`` float64 array from a wire list; raises ``InvalidMessage``."""
    return _vec(value, name, n)


def to_wire_mat(value: FloatArray | Sequence[Sequence[float]]) -> list[list[float]]:
    """An ``(N, M)`` matrix as a list of rows of Python floats."""
    array = np.asarray(value, dtype=np.float64)
    return [[float(x) for x in row] for row in array]


def from_wire_mat(value: object, cols: int = 2, max_rows: int = MAX_ROBOTS, name: str = "matrix") -> FloatArray:
    """A read-only ``(N, cols)`` float64 array from a wire list of rows; raises ``InvalidMessage``."""
    return _rows(value, name, cols, max_rows)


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
    VERSION: ClassVar[int] = 1

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self.__dict__.keys() == other.__dict__.keys() and all(
            _same(value, other.__dict__[name]) for name, value in self.__dict__.items()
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
        _fields_of(wire, [f.name for f in fields(cls)])  # type: ignore[arg-type]
        return cls(**wire)


@dataclass(frozen=True, eq=False)
class Observation(Message):
    """sim -> agent at step k: noisy position ``x_hat`` (2,), its covariance ``cov`` (2, 2) (symmetric, PSD),
    the task ``target`` (2,), the team size and the ids the sim considers alive."""

    TYPE: ClassVar[str] = "obs"
    rid: int
    step: int
    x_hat: FloatArray
    cov: FloatArray
    target: FloatArray
    n_robots: int
    alive: Sequence[int]

    def __post_init__(self) -> None:
        _set(self, "rid", _int(self.rid, "rid"))
        _set(self, "step", _int(self.step, "step"))
        _set(self, "x_hat", _vec(self.x_hat, "x_hat"))
        _set(self, "cov", _cov(self.cov, "cov"))
        _set(self, "target", _vec(self.target, "target"))
        _set(self, "n_robots", _int(self.n_robots, "n_robots", 1, MAX_ROBOTS))
        _set(self, "alive", _ids(self.alive, "alive"))


@dataclass(frozen=True, eq=False)
class Links(Message):
    """sim -> agent at step k: the robots within radio range of ``rid`` (simulation only)."""

    TYPE: ClassVar[str] = "links"
    rid: int
    step: int
    neighbors: Sequence[int]

    def __post_init__(self) -> None:
        _set(self, "rid", _int(self.rid, "rid"))
        _set(self, "step", _int(self.step, "step"))
        _set(self, "neighbors", _ids(self.neighbors, "neighbors"))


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
        _set(self, "rid", _int(self.rid, "rid"))
        _set(self, "step", _int(self.step, "step"))
        _set(self, "x_hat", _vec(self.x_hat, "x_hat"))
        _set(self, "cov", _cov(self.cov, "cov"))
        _set(self, "u_nom", _vec(self.u_nom, "u_nom"))
        _set(self, "group", _int(self.group, "group"))
        _set(self, "tree_edges", _edges(self.tree_edges, "tree_edges"))


@dataclass(frozen=True)
class NodeRecord:
    """One Dec-LCT record: ``node``'s neighbours and the edge weights to them (same length, finite), and the
    subgroup ``node`` belongs to."""

    node: int
    nbrs: Sequence[int]
    weights: Sequence[float]
    group: int = 0

    def __post_init__(self) -> None:
        _set(self, "node", _int(self.node, "node"))
        _set(self, "nbrs", _ids(self.nbrs, "nbrs"))
        raw = _seq(self.weights, "weights", MAX_ROBOTS)
        if all(type(w) is float for w in raw) and all(map(math.isfinite, cast("Sequence[float]", raw))):
            weights = tuple(cast("Sequence[float]", raw))  # fast path: finite Python floats
        else:
            weights = tuple(_float(w, f"weights[{i}]") for i, w in enumerate(raw))
        if len(weights) != len(self.nbrs):
            raise InvalidMessage("bad_shape", f"{len(self.nbrs)} nbrs but {len(weights)} weights")
        _set(self, "weights", weights)
        _set(self, "group", _int(self.group, "group"))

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
        _fields_of(wire, ("node", "nbrs", "weights", "group"))
        return cls(wire["node"], wire["nbrs"], wire["weights"], wire["group"])


@dataclass(frozen=True, eq=False)
class TreeMsg(Message):
    """agent -> neighbours: Dec-LCT protocol round ``round`` of step k (ALGORITHMS.md sections 5, 7): the
    records the sender relays, the edges it adopted, whether its view is complete, and the nodes whose
    records it has (``have``)."""

    TYPE: ClassVar[str] = "tree"
    rid: int
    step: int
    round: int
    records: Sequence[NodeRecord]
    adopted: Sequence[tuple[int, int]]
    complete: bool
    have: Sequence[int] = ()

    def __post_init__(self) -> None:
        _set(self, "rid", _int(self.rid, "rid"))
        _set(self, "step", _int(self.step, "step"))
        _set(self, "round", _int(self.round, "round"))
        records: list[NodeRecord] = []
        for i, record in enumerate(_seq(self.records, "records", MAX_ROBOTS)):
            if not isinstance(record, NodeRecord):
                raise InvalidMessage("bad_type", f"records[{i}] is not a NodeRecord")
            records.append(record)
        if len({r.node for r in records}) != len(records):
            raise InvalidMessage("duplicate_id", "records repeat a node")
        _set(self, "records", tuple(records))
        _set(self, "adopted", _edges(self.adopted, "adopted"))
        _set(self, "complete", _bool(self.complete, "complete"))
        _set(self, "have", _ids(self.have, "have"))

    @classmethod
    def from_wire(cls, wire: Mapping[str, Any]) -> Self:
        if wire.keys() == _TREE_FIELDS:  # fast path: the exact wire form, checked once
            w = wire
            raw = w["records"]
            adopted = w["adopted"]
            have = _fast_ids(w["have"])
            if _fast_uint(w["rid"]) and _fast_uint(w["step"]) and _fast_uint(w["round"]) \
                    and type(w["complete"]) is bool and have is not None and type(raw) is list \
                    and len(raw) <= MAX_ROBOTS and type(adopted) is list and len(adopted) <= MAX_EDGES:
                recs = [_fast_record(r) for r in raw]
                if None not in recs and len({r.node for r in recs if r is not None}) == len(recs):
                    return cls.unchecked(rid=w["rid"], step=w["step"], round=w["round"], records=tuple(recs),
                                         adopted=_edges(adopted, "adopted"), complete=w["complete"], have=have)
        _fields_of(wire, [f.name for f in fields(cls)])
        records = tuple(NodeRecord.from_wire(r) for r in _seq(wire["records"], "records", MAX_ROBOTS))
        return cls(**{**wire, "records": records})


_TREE_FIELDS: Final = frozenset(f.name for f in fields(TreeMsg))
_RECORD_FIELDS: Final = frozenset(("node", "nbrs", "weights", "group"))


def _fast_record(r: object) -> NodeRecord | None:
    """The record if ``r`` is its exact wire form with valid values, else None (then the full checks run)."""
    if type(r) is not dict or r.keys() != _RECORD_FIELDS:
        return None
    node, group, weights = r["node"], r["group"], r["weights"]
    nbrs = _fast_ids(r["nbrs"])
    if nbrs is None or not _fast_uint(node) or not _fast_uint(group) or type(weights) is not list \
            or len(weights) != len(nbrs) or (weights and set(map(type, weights)) != {float}) \
            or not all(map(math.isfinite, weights)):
        return None
    return NodeRecord.unchecked(node, nbrs, tuple(weights), group)


@dataclass(frozen=True, eq=False)
class AdmmMsg(Message):
    """agent -> neighbours: C-ADMM iteration ``iteration`` of step k (ALGORITHMS.md section 6).

    ``own`` is this robot's value for itself; ``copies[j]`` its value for neighbour j; ``aux[j]`` an optional
    second value per neighbour (duals; may be empty); ``streak`` the consecutive converged iterations;
    ``done`` whether this robot stopped iterating; ``round`` and ``phase`` (a short name such as
    ``exchange``) say where in the protocol the message belongs. On the wire ``copies`` and ``aux`` are lists
    of ``[id, x, y]``.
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

    def __post_init__(self) -> None:
        _set(self, "rid", _int(self.rid, "rid"))
        _set(self, "step", _int(self.step, "step"))
        _set(self, "iteration", _int(self.iteration, "iteration"))
        _set(self, "own", _vec(self.own, "own"))
        _set(self, "copies", _vec_map(self.copies, "copies"))
        _set(self, "aux", _vec_map(self.aux, "aux"))
        _set(self, "streak", _int(self.streak, "streak"))
        _set(self, "done", _bool(self.done, "done"))
        _set(self, "round", _int(self.round, "round"))
        _set(self, "phase", _str(self.phase, "phase", empty_ok=False))

    def to_wire(self) -> dict[str, Any]:
        own = self.own
        return {"rid": self.rid, "step": self.step, "iteration": self.iteration,
                "own": [float(own[0]), float(own[1])], "copies": _vec_map_to_wire(self.copies),
                "aux": _vec_map_to_wire(self.aux), "streak": self.streak, "done": self.done, "round": self.round,
                "phase": self.phase}

    @classmethod
    def from_wire(cls, wire: Mapping[str, Any]) -> Self:
        if wire.keys() == _ADMM_FIELDS:  # fast path: the exact wire form, checked once
            w = wire
            phase, done = w["phase"], w["done"]
            if _fast_uint(w["rid"]) and _fast_uint(w["step"]) and _fast_uint(w["iteration"]) \
                    and _fast_uint(w["streak"]) and _fast_uint(w["round"]) and type(done) is bool \
                    and type(phase) is str and 0 < len(phase) <= MAX_NAME_LEN:
                own = _fast_vec2(w["own"])
                copies = _fast_triples(w["copies"])
                aux = _fast_triples(w["aux"])
                if own is not None and copies is not None and aux is not None:
                    return cls.unchecked(rid=w["rid"], step=w["step"], iteration=w["iteration"], own=own,
                                         copies=copies, aux=aux, streak=w["streak"], done=done, round=w["round"],
                                         phase=phase)
        _fields_of(wire, [f.name for f in fields(cls)])
        copies, aux = _vec_map_from_wire(wire["copies"], "copies"), _vec_map_from_wire(wire["aux"], "aux")
        return cls(**{**wire, "copies": copies, "aux": aux})


_ADMM_FIELDS: Final = frozenset(f.name for f in fields(AdmmMsg))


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
        _set(self, "rid", _int(self.rid, "rid"))
        _set(self, "step", _int(self.step, "step"))
        _set(self, "u", _vec(self.u, "u"))
        _set(self, "u_nom", _vec(self.u_nom, "u_nom"))
        _set(self, "diag", _number_map(self.diag, "diag", floats_only=False))
        _set(self, "edges", _edges(self.edges, "edges"))


@dataclass(frozen=True, eq=False)
class StepTelemetry(Message):
    """sim -> anyone at step k, rows in robot order: ``truth``, ``measured`` and ``targets`` (N, 2),
    subgroup per robot, enforced ``edges`` (indices into the rows), metrics and a status word."""

    TYPE: ClassVar[str] = "telemetry_step"
    step: int
    truth: FloatArray
    measured: FloatArray
    groups: Sequence[int]
    edges: Sequence[tuple[int, int]]
    targets: FloatArray
    metrics: Mapping[str, float] = field(default_factory=dict)
    status: str = "ok"

    def __post_init__(self) -> None:
        _set(self, "step", _int(self.step, "step"))
        truth = _rows(self.truth, "truth", 2, MAX_ROBOTS)
        n = truth.shape[0]
        _set(self, "truth", truth)
        for name in ("measured", "targets"):
            rows = _rows(getattr(self, name), name, 2, MAX_ROBOTS)
            if rows.shape[0] != n:
                raise InvalidMessage("bad_shape", f"{name} has {rows.shape[0]} rows, truth has {n}")
            _set(self, name, rows)
        groups = _ids(self.groups, "groups", unique=False)
        if len(groups) != n:
            raise InvalidMessage("bad_shape", f"groups has {len(groups)} entries, truth has {n} rows")
        _set(self, "groups", groups)
        _set(self, "edges", _edges(self.edges, "edges", n_nodes=n))
        _set(self, "metrics", _number_map(self.metrics, "metrics", floats_only=True))
        _set(self, "status", _str(self.status, "status"))


@dataclass(frozen=True, eq=False)
class AgentTelemetry(Message):
    """agent -> anyone at step k: timings, iterations, residuals, fallbacks (small, finite numbers)."""

    TYPE: ClassVar[str] = "telemetry_agent"
    rid: int
    step: int
    diag: Mapping[str, float | int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _set(self, "rid", _int(self.rid, "rid"))
        _set(self, "step", _int(self.step, "step"))
        _set(self, "diag", _number_map(self.diag, "diag", floats_only=False))


@dataclass(frozen=True, eq=False)
class Control(Message):
    """Run control (``start``, ``stop``, ``faults``, ...): a kind and a flat body of scalars or scalar lists
    (lists are stored as tuples)."""

    TYPE: ClassVar[str] = "ctl"
    kind: str
    body: Mapping[str, ControlValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _set(self, "kind", _str(self.kind, "kind", empty_ok=False))
        _set(self, "body", _body(self.body, "body"))


MESSAGE_TYPES: Final[Mapping[str, type[Message]]] = {
    cls.TYPE: cls
    for cls in (Observation, Links, Beacon, TreeMsg, AdmmMsg, Command, StepTelemetry, AgentTelemetry, Control)
}
"""Type tag -> message class."""
