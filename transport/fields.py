"""Field checkers of the wire messages: types, shapes, finite values, ranges (used by :mod:`messages`).

Each ``check_*`` returns the field in its stored form (read-only float64 arrays, tuples, dicts) or raises
``InvalidMessage(reason, detail)`` naming the field. The ``fast_*`` helpers recognise the exact form the
wire carries (msgpack lists of Python floats and ints) in one pass and return None for anything else, so the
caller can fall back to the full checks, which name the fault. Limits (``MAX_*``) and the rejection
``REASONS`` are part of the wire contract.

Kept out: the message classes (``messages``), msgpack (``codec``).

Why one module past 400 lines: one checker per wire field type, and the fast paths beside the full checks they must
agree with (tests/unit/transport compare them).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Final, TypeAlias, cast

import numpy as np
from numpy.typing import NDArray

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
SHAPE_SLACK: Final = 64
"""Short lists up to this length get a shape check (``bad_shape``) rather than a size check."""
INT_MAX: Final = 2**63 - 1
MAX_ID: Final = 2**53
"""Largest robot id the vector-map fast path accepts (exact in float64 arithmetic elsewhere)."""
INT_MIN: Final = -(2**63)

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


def check_int(value: object, name: str, lo: int = 0, hi: int = INT_MAX) -> int:
    if type(value) is int and lo <= value <= hi:  # fast path: what the wire carries
        return value
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise InvalidMessage("bad_type", f"{name} must be an int, got {type(value).__name__}")
    out = int(value)
    if not lo <= out <= hi:
        raise InvalidMessage("out_of_range", f"{name}={out} outside [{lo}, {hi}]")
    return out


def check_bool(value: object, name: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise InvalidMessage("bad_type", f"{name} must be a bool, got {type(value).__name__}")
    return bool(value)


def check_float(value: object, name: str) -> float:
    if type(value) is float and math.isfinite(value):  # fast path: what the wire carries
        return value
    if isinstance(value, bool | np.bool_) or not isinstance(value, float | int | np.floating | np.integer):
        raise InvalidMessage("bad_type", f"{name} must be a number, got {type(value).__name__}")
    out = float(value)
    if not math.isfinite(out):
        raise InvalidMessage("not_finite", f"{name} is {out}")
    return out


def check_str(value: object, name: str, max_len: int = MAX_NAME_LEN, empty_ok: bool = True) -> str:
    if not isinstance(value, str):
        raise InvalidMessage("bad_type", f"{name} must be a string, got {type(value).__name__}")
    if len(value) > max_len or (not empty_ok and not value):
        raise InvalidMessage("out_of_range", f"{name} has length {len(value)}")
    return value


def check_seq(value: object, name: str, max_len: int) -> Sequence[object]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple):
        raise InvalidMessage("bad_type", f"{name} must be a list, got {type(value).__name__}")
    if len(value) > max_len:
        raise InvalidMessage("out_of_range", f"{name} has {len(value)} entries, more than {max_len}")
    return value


def frozen(array: FloatArray) -> FloatArray:
    array.setflags(write=False)
    return array


def check_rows(value: object, name: str, cols: int, max_rows: int) -> FloatArray:
    """An ``(N, cols)`` float64 array from an array or a list of rows."""
    if isinstance(value, np.ndarray) and value.dtype.kind in "fiu":
        if value.ndim != 2 or value.shape[1] != cols:
            raise InvalidMessage("bad_shape", f"{name} has shape {value.shape}, expected (N, {cols})")
        if value.shape[0] > max_rows:
            raise InvalidMessage("out_of_range", f"{name} has {value.shape[0]} rows, more than {max_rows}")
        out = np.array(value, dtype=np.float64)
        if not np.isfinite(out).all():
            raise InvalidMessage("not_finite", f"{name} has a non-finite entry")
        return frozen(out)
    rows = check_seq(value, name, max_rows)
    if all(type(r) is list and len(r) == cols for r in rows) and set(
        map(type, itertools.chain.from_iterable(cast("list[list[object]]", rows)))
    ) <= {float}:
        fast = np.array(rows, dtype=np.float64).reshape(len(rows), cols)  # fast path: a list of float rows
        if np.isfinite(fast).all():
            return frozen(fast)
    data = np.empty((len(rows), cols), dtype=np.float64)
    for i, row in enumerate(rows):
        entries = check_seq(row, f"{name}[{i}]", SHAPE_SLACK)
        if len(entries) != cols:
            raise InvalidMessage("bad_shape", f"{name}[{i}] has {len(entries)} entries, expected {cols}")
        for j, entry in enumerate(entries):
            data[i, j] = check_float(entry, f"{name}[{i}][{j}]")
    return frozen(data)


def check_vec(value: object, name: str, n: int = 2) -> FloatArray:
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
        return frozen(out)
    entries = check_seq(value, name, SHAPE_SLACK)
    if len(entries) != n:
        raise InvalidMessage("bad_shape", f"{name} has {len(entries)} entries, expected {n}")
    if set(map(type, entries)) == {float} and all(map(math.isfinite, cast("Sequence[float]", entries))):
        return frozen(np.array(entries, dtype=np.float64))  # fast path: finite floats
    return frozen(np.array([check_float(e, f"{name}[{i}]") for i, e in enumerate(entries)], dtype=np.float64))


def check_mat22(value: object, name: str) -> FloatArray:
    out = check_rows(value, name, 2, SHAPE_SLACK)
    if out.shape != (2, 2):
        raise InvalidMessage("bad_shape", f"{name} has shape {out.shape}, expected (2, 2)")
    return out


def check_cov(value: object, name: str) -> FloatArray:
    """A symmetric positive-semidefinite ``(2, 2)`` covariance."""
    cov = check_mat22(value, name)
    if abs(cov[0, 1] - cov[1, 0]) > 1e-9 * max(1.0, abs(cov[0, 1]), abs(cov[1, 0])):
        raise InvalidMessage("not_symmetric", f"{name} is not symmetric")
    det = cov[0, 0] * cov[1, 1] - cov[0, 1] * cov[1, 0]
    if cov[0, 0] < 0.0 or cov[1, 1] < 0.0 or det < -1e-12 * max(1.0, cov[0, 0] * cov[1, 1]):
        raise InvalidMessage("not_psd", f"{name} is not positive semidefinite")
    return cov


def check_ids(value: object, name: str, max_len: int = MAX_ROBOTS, unique: bool = True) -> tuple[int, ...]:
    items = check_seq(value, name, max_len)
    out: tuple[int, ...]
    ints = cast("Sequence[int]", items)
    if set(map(type, items)) <= {int} and (not ints or (min(ints) >= 0 and max(ints) <= INT_MAX)):
        out = tuple(ints)  # fast path: ints in range
    else:
        out = tuple(check_int(v, f"{name}[{i}]") for i, v in enumerate(items))
    if unique and len(set(out)) != len(out):
        raise InvalidMessage("duplicate_id", f"{name} repeats an id")
    return out


def check_edges(value: object, name: str, n_nodes: int | None = None) -> tuple[tuple[int, int], ...]:
    out: list[tuple[int, int]] = []
    hi = INT_MAX if n_nodes is None else n_nodes - 1
    for k, pair in enumerate(check_seq(value, name, MAX_EDGES)):
        if isinstance(pair, list | tuple) and len(pair) == 2:
            i, j = pair
            if type(i) is int and type(j) is int and 0 <= i <= hi and 0 <= j <= hi and i != j:
                out.append((i, j))  # fast path
                continue
        ends = check_seq(pair, f"{name}[{k}]", SHAPE_SLACK)
        if len(ends) != 2:
            raise InvalidMessage("bad_shape", f"{name}[{k}] has {len(ends)} ends, expected 2")
        i, j = check_int(ends[0], f"{name}[{k}][0]", 0, hi), check_int(ends[1], f"{name}[{k}][1]", 0, hi)
        if i == j:
            raise InvalidMessage("out_of_range", f"{name}[{k}] is a self loop ({i}, {i})")
        out.append((i, j))
    return tuple(out)


def check_vec_map(value: object, name: str) -> dict[int, FloatArray]:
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
    return {check_int(k, f"{name} key"): check_vec(v, f"{name}[{k}]") for k, v in items}


def vec_map_from_wire(value: object, name: str) -> dict[int, FloatArray]:
    """The full checks of a wire vector map (``[[id, x, y], ...]``); the exact form has ``fast_triples``."""
    out: dict[int, FloatArray] = {}
    items = check_seq(value, name, MAX_ROBOTS)
    for k, triple in enumerate(items):
        entries = check_seq(triple, f"{name}[{k}]", SHAPE_SLACK)
        if len(entries) != 3:
            raise InvalidMessage("bad_shape", f"{name}[{k}] must be [id, x, y]")
        rid = check_int(entries[0], f"{name}[{k}][0]")
        if rid in out:
            raise InvalidMessage("duplicate_id", f"{name} repeats id {rid}")
        out[rid] = check_vec(entries[1:], f"{name}[{rid}]")
    return out


def fast_uint(v: object) -> bool:
    return type(v) is int and 0 <= v <= INT_MAX


def fast_vec2(v: object) -> FloatArray | None:
    """A frozen (2,) array if ``v`` is the wire's exact form (a list of two finite floats), else None."""
    if type(v) is list and len(v) == 2 and type(v[0]) is float and type(v[1]) is float \
            and math.isfinite(v[0]) and math.isfinite(v[1]):
        return frozen(np.array(v))
    return None


def fast_triples(items: object) -> dict[int, FloatArray] | None:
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


def fast_ids(v: object, max_len: int = MAX_ROBOTS) -> tuple[int, ...] | None:
    """The ids as a tuple if ``v`` is a list of distinct in-range ints, else None."""
    if type(v) is not list or len(v) > max_len:
        return None
    if v and (set(map(type, v)) != {int} or min(v) < 0 or max(v) > INT_MAX or len(set(v)) != len(v)):
        return None
    return tuple(v)


def vec_map_to_wire(value: Mapping[int, FloatArray]) -> list[list[float | int]]:
    return [[rid, float(v[0]), float(v[1])] for rid, v in value.items()]


MAX_LINK_ROWS: Final = 32
"""Cap on the entries of one robot's row vector in a row map (the pair rows two robots share)."""


def check_row_map(value: object, name: str) -> dict[int, FloatArray]:
    """A mapping id -> (k,) read-only float64 vector with 0 <= k <= MAX_LINK_ROWS, finite entries."""
    if not isinstance(value, Mapping):
        raise InvalidMessage("bad_type", f"{name} must be a mapping id -> vector")
    if len(value) > MAX_ROBOTS:
        raise InvalidMessage("out_of_range", f"{name} has more than {MAX_ROBOTS} entries")
    out: dict[int, FloatArray] = {}
    for k, v in value.items():
        rid = check_int(k, f"{name} key")
        out[rid] = _row_vector(v, f"{name}[{rid}]")
    return out


def _row_vector(v: object, name: str) -> FloatArray:
    if isinstance(v, np.ndarray):
        if v.ndim != 1 or v.dtype.kind not in "fiu":
            raise InvalidMessage("bad_shape", f"{name} must be a vector of numbers")
        entries: Sequence[object] = v.tolist()
    else:
        entries = check_seq(v, name, SHAPE_SLACK)
    if len(entries) > MAX_LINK_ROWS:
        raise InvalidMessage("out_of_range", f"{name} has more than {MAX_LINK_ROWS} entries")
    out = np.array([check_float(e, f"{name}[{i}]") for i, e in enumerate(entries)], dtype=np.float64)
    return frozen(out)


def row_map_from_wire(value: object, name: str) -> dict[int, FloatArray]:
    """The full checks of a wire row map (``[[id, v1, ..., vk], ...]``); the exact form has ``fast_rows``."""
    out: dict[int, FloatArray] = {}
    items = check_seq(value, name, MAX_ROBOTS)
    for k, entry in enumerate(items):
        entries = check_seq(entry, f"{name}[{k}]", SHAPE_SLACK)
        if not entries:
            raise InvalidMessage("bad_shape", f"{name}[{k}] must be [id, v1, ..., vk]")
        rid = check_int(entries[0], f"{name}[{k}][0]")
        if rid in out:
            raise InvalidMessage("duplicate_id", f"{name} repeats id {rid}")
        out[rid] = _row_vector(list(entries[1:]), f"{name}[{rid}]")
    return out


def fast_rows(items: object) -> dict[int, FloatArray] | None:
    """``{id: (k,) frozen vector}`` if ``items`` is the wire's exact form of a row map (a list of
    ``[int id, float, ...]`` with distinct ids, finite values, at most MAX_LINK_ROWS values), else None."""
    if type(items) is not list or len(items) > MAX_ROBOTS:
        return None
    out: dict[int, FloatArray] = {}
    isfinite = math.isfinite
    for t in items:
        if type(t) is not list or not t or len(t) > MAX_LINK_ROWS + 1:
            return None
        i = t[0]
        vals = t[1:]
        if type(i) is not int or not 0 <= i <= MAX_ID or i in out \
                or any(type(x) is not float or not isfinite(x) for x in vals):
            return None
        arr = np.array(vals, dtype=np.float64)
        arr.setflags(write=False)
        out[i] = arr
    return out


def row_map_to_wire(value: Mapping[int, FloatArray]) -> list[list[float | int]]:
    return [[rid, *(float(x) for x in v)] for rid, v in value.items()]


def check_number_map(value: object, name: str, floats_only: bool) -> dict[str, float | int]:
    if not isinstance(value, Mapping):
        raise InvalidMessage("bad_type", f"{name} must be a mapping str -> number")
    if len(value) > MAX_DIAG:
        raise InvalidMessage("out_of_range", f"{name} has more than {MAX_DIAG} entries")
    out: dict[str, float | int] = {}
    for k, v in value.items():
        key = check_str(k, f"{name} key", empty_ok=False)
        if not floats_only and isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_):
            out[key] = check_int(v, f"{name}[{key}]", INT_MIN, INT_MAX)
        else:
            out[key] = check_float(v, f"{name}[{key}]")
    return out


def check_scalar(value: object, name: str) -> Scalar:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, str):
        return check_str(value, name, MAX_TEXT_LEN)
    if isinstance(value, int | np.integer):
        return check_int(value, name, INT_MIN, INT_MAX)
    return check_float(value, name)


def check_body(value: object, name: str) -> dict[str, ControlValue]:
    if not isinstance(value, Mapping):
        raise InvalidMessage("bad_type", f"{name} must be a mapping")
    if len(value) > MAX_DIAG:
        raise InvalidMessage("out_of_range", f"{name} has more than {MAX_DIAG} entries")
    out: dict[str, ControlValue] = {}
    for k, v in value.items():
        key = check_str(k, f"{name} key", empty_ok=False)
        if isinstance(v, list | tuple):
            out[key] = tuple(check_scalar(e, f"{name}[{key}][{i}]") for i, e in enumerate(check_seq(v, key, 1024)))
        else:
            out[key] = check_scalar(v, f"{name}[{key}]")
    return out


def set_field(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


def same_value(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and np.array_equal(a, b)
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(same_value(a[k], b[k]) for k in a)
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def require_fields(wire: Mapping[str, object], names: Iterable[str], optional: Iterable[str] = ()) -> None:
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
    return check_vec(value, name, n)


def to_wire_mat(value: FloatArray | Sequence[Sequence[float]]) -> list[list[float]]:
    """An ``(N, M)`` matrix as a list of rows of Python floats."""
    array = np.asarray(value, dtype=np.float64)
    return [[float(x) for x in row] for row in array]


def from_wire_mat(value: object, cols: int = 2, max_rows: int = MAX_ROBOTS, name: str = "matrix") -> FloatArray:
    """A read-only ``(N, cols)`` float64 array from a wire list of rows; raises ``InvalidMessage``."""
    return check_rows(value, name, cols, max_rows)
