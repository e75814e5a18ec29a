"""Codec and wire messages: bit-exact round trips of every message type; the decoder turns every malformed
payload (random bytes, random msgpack, mutated valid messages, each specific defect) into ``DecodeError``."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport import codec
from transport.codec import DecodeError, decode, encode, peek_step
from transport.messages import (
    MAX_ROBOTS,
    MESSAGE_TYPES,
    REASONS,
    AdmmMsg,
    AgentTelemetry,
    Beacon,
    Command,
    Control,
    InvalidMessage,
    Message,
    NodeRecord,
    Observation,
    Pose,
    Radio,
    StepTelemetry,
    TreeMsg,
    from_wire_mat,
    from_wire_vec,
    full_checks_only,
    to_wire_mat,
    to_wire_vec,
)

# ---------------------------------------------------------------------------------------------- strategies

finite = st.floats(allow_nan=False, allow_infinity=False)
ids = st.integers(0, 2**63 - 1)
small_ids = st.integers(0, 10_000)
steps = st.integers(0, 2**63 - 1)
vec2 = st.tuples(finite, finite).map(lambda v: np.array(v, dtype=np.float64))
names = st.text(min_size=1, max_size=20)


@st.composite
def covariances(draw: st.DrawFn) -> np.ndarray:
    bounded = st.floats(-1e3, 1e3, allow_nan=False)
    lower = np.array([[draw(bounded), 0.0], [draw(bounded), draw(bounded)]])
    return lower @ lower.T  # symmetric (bit-exact) and positive semidefinite


def id_lists(max_size: int = 12) -> st.SearchStrategy[list[int]]:
    return st.lists(small_ids, unique=True, max_size=max_size)


edges = st.lists(st.tuples(small_ids, small_ids).filter(lambda e: e[0] != e[1]), max_size=10)
diags = st.dictionaries(names, finite | st.integers(-(2**63), 2**63 - 1), max_size=8)
scalars = st.booleans() | st.integers(-(2**63), 2**63 - 1) | finite | st.text(max_size=30)
bodies = st.dictionaries(names, scalars | st.lists(scalars, max_size=5).map(tuple), max_size=6)


@st.composite
def node_records(draw: st.DrawFn) -> NodeRecord:
    nbrs = draw(id_lists(6))
    weights = draw(st.lists(finite, min_size=len(nbrs), max_size=len(nbrs)))
    return NodeRecord(draw(small_ids), tuple(nbrs), tuple(weights), draw(small_ids))


@st.composite
def step_telemetry(draw: st.DrawFn) -> StepTelemetry:
    n = draw(st.integers(0, 6))
    rows = st.lists(st.tuples(finite, finite), min_size=n, max_size=n).map(
        lambda r: np.array(r, dtype=np.float64).reshape(n, 2)
    )
    node = st.integers(0, max(n - 1, 0))
    pairs = st.lists(st.tuples(node, node).filter(lambda e: e[0] != e[1]), max_size=8) if n >= 2 else st.just([])
    return StepTelemetry(
        draw(steps),
        draw(rows),
        draw(rows),
        draw(st.lists(small_ids, min_size=n, max_size=n)),
        draw(pairs),
        draw(rows),
        draw(st.dictionaries(names, finite, max_size=6)),
        draw(st.text(max_size=64)),
    )


tree_messages = st.builds(
    TreeMsg,
    ids,
    steps,
    st.integers(0, 1000),
    st.lists(node_records(), max_size=5, unique_by=lambda r: r.node),
    edges,
    st.booleans(),
    id_lists(),
)
admm_messages = st.builds(
    AdmmMsg,
    ids,
    steps,
    st.integers(0, 10_000),
    vec2,
    st.dictionaries(small_ids, vec2, max_size=6),
    st.dictionaries(small_ids, vec2, max_size=6),
    st.integers(0, 100),
    st.booleans(),
    st.integers(0, 1000),
    st.sampled_from(["exchange", "copies", "consensus", "final"]),
)


@st.composite
def admm_with_tree(draw: st.DrawFn) -> AdmmMsg:
    """An ADMM message carrying the sender's tree message of the same round (the overlapped agreement)."""
    m: AdmmMsg = draw(admm_messages)
    t: TreeMsg = draw(tree_messages)
    inner = TreeMsg(m.rid, m.step, t.round, t.records, t.adopted, t.complete, t.have)
    return dataclasses.replace(m, tree=inner)


hot_messages: st.SearchStrategy[Message] = st.one_of(tree_messages, admm_messages, admm_with_tree())
"""The message kinds with a decoding fast path."""
messages: st.SearchStrategy[Message] = st.one_of(
    st.builds(Observation, ids, steps, vec2, covariances(), vec2, st.integers(1, MAX_ROBOTS)),
    st.builds(Pose, ids, steps, vec2, covariances()),
    st.builds(Radio, steps, id_lists(), edges),
    st.builds(Beacon, ids, steps, vec2, covariances(), vec2, small_ids, edges),
    tree_messages,
    admm_messages,
    st.builds(Command, ids, steps, vec2, vec2, diags, edges),
    step_telemetry(),
    st.builds(AgentTelemetry, ids, steps, diags),
    st.builds(Control, names, bodies),
)


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=10)
    | st.binary(max_size=10),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=16,
)


def _array_bits(msg: Message) -> list[bytes]:
    """The raw bytes of every float array inside ``msg`` (bit-exactness, -0.0 included)."""
    out: list[bytes] = []
    for value in msg.__dict__.values():
        if isinstance(value, np.ndarray):
            out.append(value.tobytes())
        elif isinstance(value, dict):
            out.extend(v.tobytes() for v in value.values() if isinstance(v, np.ndarray))
    return out


# ---------------------------------------------------------------------------------------------- round trips


@settings(max_examples=300)
@given(messages)
def test_every_message_round_trips_bit_exactly(msg: Message) -> None:
    payload = encode(msg)
    back = decode(payload)
    assert type(back) is type(msg)
    assert back == msg
    assert _array_bits(back) == _array_bits(msg)
    assert encode(back) == payload
    assert decode(payload, type(msg)) == msg


def test_every_message_type_is_covered_by_the_strategy() -> None:
    assert set(MESSAGE_TYPES) == {
        "obs",
        "pose",
        "radio",
        "beacon",
        "tree",
        "admm",
        "cmd",
        "telemetry_step",
        "telemetry_agent",
        "ctl",
    }


def test_float64_values_survive_exactly() -> None:
    tricky = [0.1, -0.0, 5e-324, 1.7976931348623157e308, 1 / 3, -2.5e-310]
    for a, b in itertools.pairwise(tricky):
        msg = Command(1, 2, [a, b], [b, a])
        back = decode(encode(msg), Command)
        assert back.u.tobytes() == np.array([a, b]).tobytes()
        assert back.u.dtype == np.float64 and not back.u.flags.writeable


def test_decoded_arrays_have_documented_types_and_shapes() -> None:
    obs = decode(encode(Observation(1, 2, [1, 2], [[1, 0], [0, 1]], [3, 4], 3)), Observation)
    assert obs.x_hat.shape == (2,) and obs.cov.shape == (2, 2) and obs.x_hat.dtype == np.float64
    radio = decode(encode(Radio(2, [0, 1], [(0, 1)])), Radio)
    assert radio.alive == (0, 1) and radio.links == ((0, 1),)
    admm = decode(encode(AdmmMsg(1, 2, 3, [0, 0], {4: [1, 2]})), AdmmMsg)
    assert list(admm.copies) == [4] and admm.copies[4].tolist() == [1.0, 2.0] and dict(admm.aux) == {}
    tel = decode(encode(StepTelemetry(0, np.zeros((3, 2)), np.zeros((3, 2)), [0, 0, 1], [(0, 1)], np.ones((3, 2)))))
    assert isinstance(tel, StepTelemetry) and tel.truth.shape == (3, 2) and tel.edges == ((0, 1),)
    ctl = decode(encode(Control("faults", {"partitions": ["0,1|2@1-3"], "drop": 0.1, "on": True})), Control)
    assert ctl.body == {"partitions": ("0,1|2@1-3",), "drop": 0.1, "on": True}
    diag = decode(encode(Command(0, 0, [0, 0], [0, 0], {"iters": 3, "residual": 1e-4})), Command).diag
    assert diag == {"iters": 3, "residual": 1e-4} and type(diag["iters"]) is int


def test_array_wire_helpers() -> None:
    assert to_wire_vec(np.array([1.5, -2.0])) == [1.5, -2.0]
    assert to_wire_mat([[1, 2], [3, 4]]) == [[1.0, 2.0], [3.0, 4.0]]
    assert from_wire_vec([1, 2.5]).tolist() == [1.0, 2.5]
    assert from_wire_mat([[1, 2]], cols=2).shape == (1, 2)
    with pytest.raises(InvalidMessage):
        from_wire_vec([1.0, float("nan")])


# ---------------------------------------------------------------------------------------------- fuzzing


def _decode_or_reason(payload: bytes, **kwargs: Any) -> str | None:
    try:
        decode(payload, **kwargs)
    except DecodeError as exc:
        assert exc.reason in REASONS
        return exc.reason
    return None


@settings(max_examples=500)
@given(st.binary(max_size=600))
def test_random_bytes_only_ever_raise_decode_error(payload: bytes) -> None:
    _decode_or_reason(payload)
    assert peek_step(payload) is None or isinstance(peek_step(payload), int)


@settings(max_examples=300)
@given(msgpack_values)
def test_random_msgpack_only_ever_raises_decode_error(value: object) -> None:
    _decode_or_reason(msgpack.packb(value, use_bin_type=True))


@settings(max_examples=300)
@given(messages, st.data())
def test_mutated_valid_messages_only_ever_raise_decode_error(msg: Message, data: st.DataObject) -> None:
    """Replace one value anywhere in a valid message's wire form (a field, a row, an entry) with random msgpack."""
    wire: dict[str, Any] = {"type": msg.TYPE, "v": msg.VERSION, **msg.to_wire()}
    container: dict[str, Any] | list[Any] = wire
    while True:
        slot: Any = data.draw(
            st.sampled_from(sorted(container)) if isinstance(container, dict) else st.integers(0, len(container) - 1)
        )
        inner = container[slot]
        if isinstance(inner, dict | list) and inner and data.draw(st.booleans()):
            container = inner
            continue
        container[slot] = data.draw(msgpack_values)
        break
    _decode_or_reason(msgpack.packb(wire, use_bin_type=True), key_rid=data.draw(st.none() | small_ids))


def _mutated_payload(msg: Message, data: st.DataObject) -> bytes:
    wire: dict[str, Any] = {"type": msg.TYPE, "v": msg.VERSION, **msg.to_wire()}
    field = data.draw(st.sampled_from(sorted(wire)))
    wire[field] = data.draw(msgpack_values)
    return bytes(msgpack.packb(wire, use_bin_type=True))


@settings(max_examples=400)
@given(messages, st.data())
def test_every_decoder_path_with_context_only_ever_raises_decode_error(msg: Message, data: st.DataObject) -> None:
    """Every (payload, expected type, key sender id, step window) the receivers use: random bytes, random
    msgpack, a mutated or an intact valid message; what is accepted satisfies every check asked for."""
    payload = data.draw(
        st.sampled_from(["bytes", "msgpack", "mutated", "valid"]).flatmap(
            lambda how: st.binary(max_size=400) if how == "bytes"
            else msgpack_values.map(lambda v: bytes(msgpack.packb(v, use_bin_type=True))) if how == "msgpack"
            else st.just(encode(msg)) if how == "valid"
            else st.just(b"")
        )
    )
    if not payload:
        payload = _mutated_payload(msg, data)
    expected = data.draw(st.sampled_from([None, type(msg), *MESSAGE_TYPES.values()]))
    key_rid = data.draw(st.none() | st.just(getattr(msg, "rid", 0)) | small_ids)
    step = getattr(msg, "step", 0)
    around = st.tuples(st.integers(0, step), st.integers(step, 2**63 - 1))
    window = data.draw(st.none() | around | st.tuples(steps, steps))
    try:
        got = decode(payload, expected, key_rid=key_rid, step_window=window)
    except DecodeError as exc:
        assert exc.reason in REASONS
        return
    assert expected is None or type(got) is expected
    assert key_rid is None or getattr(got, "rid", None) == key_rid
    assert window is None or window[0] <= getattr(got, "step", -1) <= window[1]
    step_seen = peek_step(payload)
    assert step_seen is None or step_seen == getattr(got, "step", None)


# ---------------------------------------------------------------------------------------------- rejections


def _obs_wire() -> dict[str, Any]:
    msg = Observation(3, 10, [1.0, 2.0], [[1.0, 0.5], [0.5, 2.0]], [5.0, 5.0], 4)
    return {"type": "obs", "v": 5, **msg.to_wire()}


def _radio_wire() -> dict[str, Any]:
    return {"type": "radio", "v": 5, **Radio(10, [0, 1, 2, 3], [(0, 1), (1, 2)]).to_wire()}


def _set(field: str, value: object) -> Callable[[dict[str, Any]], None]:
    def mutate(wire: dict[str, Any]) -> None:
        wire[field] = value

    return mutate


def _delete(field: str) -> Callable[[dict[str, Any]], None]:
    def mutate(wire: dict[str, Any]) -> None:
        del wire[field]

    return mutate


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (_set("x_hat", [float("nan"), 0.0]), "not_finite"),
        (_set("x_hat", [1.0, float("inf")]), "not_finite"),
        (_set("cov", [[1.0, float("-inf")], [0.0, 1.0]]), "not_finite"),
        (_set("x_hat", [1.0, 2.0, 3.0]), "bad_shape"),
        (_set("x_hat", [1.0]), "bad_shape"),
        (_set("cov", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), "bad_shape"),
        (_set("cov", [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]), "bad_shape"),
        (_set("x_hat", list(range(100))), "out_of_range"),
        (_set("cov", [[1.0, 0.0]]), "bad_shape"),
        (_set("cov", [1.0, 0.0, 0.0, 1.0]), "bad_type"),
        (_set("cov", [[1.0, 0.3], [0.0, 1.0]]), "not_symmetric"),
        (_set("cov", [[1.0, 2.0], [2.0, 1.0]]), "not_psd"),
        (_set("cov", [[-1.0, 0.0], [0.0, 1.0]]), "not_psd"),
        (_set("rid", True), "bad_type"),
        (_set("step", False), "bad_type"),
        (_set("n_robots", True), "bad_type"),
        (_set("x_hat", [True, 1.0]), "bad_type"),
        (_set("rid", 1.0), "bad_type"),
        (_set("rid", "3"), "bad_type"),
        (_set("rid", -1), "out_of_range"),
        (_set("step", 2**64 - 1), "out_of_range"),
        (_set("n_robots", 0), "out_of_range"),
        (_set("x_hat", b"\x00" * 16), "bad_type"),
        (_delete("target"), "missing_field"),
        (_set("extra", 1), "unknown_field"),
        (_set("v", 1), "bad_version"),
        (_set("v", 2), "bad_version"),
        (_set("v", 3), "bad_version"),
        (_set("v", 4), "bad_version"),
        (_set("v", 6), "bad_version"),
        (_set("v", "5"), "bad_version"),
        (_set("v", True), "bad_version"),
        (_delete("v"), "bad_version"),
        (_set("type", "teleport"), "unknown_type"),
        (_delete("type"), "unknown_type"),
    ],
)
def test_specific_defects_are_rejected_with_their_reason(mutate: Callable[[dict[str, Any]], None], reason: str) -> None:
    wire = _obs_wire()
    mutate(wire)
    assert _decode_or_reason(msgpack.packb(wire, use_bin_type=True)) == reason


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (_set("alive", [0, 1, 1]), "duplicate_id"),
        (_set("alive", list(range(MAX_ROBOTS + 1))), "out_of_range"),
        (_set("alive", list(range(70_000))), "not_msgpack"),
        (_set("alive", "0,1"), "bad_type"),
        (_set("links", [[0, 0]]), "out_of_range"),
        (_set("links", [[0, 1, 2]]), "bad_shape"),
        (_delete("links"), "missing_field"),
    ],
)
def test_radio_defects_are_rejected_with_their_reason(mutate: Callable[[dict[str, Any]], None], reason: str) -> None:
    wire = _radio_wire()
    mutate(wire)
    assert _decode_or_reason(msgpack.packb(wire, use_bin_type=True)) == reason


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "not_msgpack"),
        (b"\xc1", "not_msgpack"),
        (msgpack.packb({"type": "obs"}) + b"\x00", "not_msgpack"),
        (b"\x91" * 5000, "not_msgpack"),
        (msgpack.packb([1, 2, 3]), "not_a_map"),
        (msgpack.packb({1: 2}), "not_msgpack"),
        (msgpack.packb("obs"), "not_a_map"),
    ],
)
def test_envelope_defects_are_rejected(payload: bytes, reason: str) -> None:
    assert _decode_or_reason(payload) == reason


def test_context_checks_sender_step_type_and_size() -> None:
    payload = encode(Pose(rid=4, step=20, x_hat=(1.0, 2.0), cov=((1.0, 0.0), (0.0, 1.0))))
    assert decode(payload, Pose, key_rid=4, step_window=(20, 20)).rid == 4
    assert _decode_or_reason(payload, key_rid=5) == "sender_mismatch"
    assert _decode_or_reason(payload, step_window=(21, 30)) == "stale_step"
    assert _decode_or_reason(payload, step_window=(0, 19)) == "stale_step"
    assert _decode_or_reason(payload, expected_type=Command) == "unexpected_type"
    assert _decode_or_reason(payload, max_bytes=len(payload) - 1) == "too_large"
    control = encode(Control("stop"))
    assert _decode_or_reason(control, key_rid=0) == "sender_mismatch"  # no sender: fails closed
    assert _decode_or_reason(control, step_window=(0, 10)) == "stale_step"  # no step: fails closed
    assert decode(bytearray(payload)) == decode(memoryview(payload))


@pytest.mark.parametrize(
    ("build", "reason"),
    [
        (lambda: NodeRecord(1, (2, 3), (1.0,)), "bad_shape"),
        (lambda: NodeRecord(1, (2, 2), (1.0, 1.0)), "duplicate_id"),
        (lambda: NodeRecord(1, (2,), (float("nan"),)), "not_finite"),
        (lambda: TreeMsg(1, 0, 0, (NodeRecord(1, (), ()), NodeRecord(1, (), ())), (), False), "duplicate_id"),
        (lambda: TreeMsg(1, 0, 0, ((1, (), ()),), (), False), "bad_type"),  # type: ignore[arg-type]
        (lambda: TreeMsg(1, 0, 0, (), (), 1), "bad_type"),  # type: ignore[arg-type]
        (lambda: Beacon(1, 0, [0, 0], np.eye(2), [0, 0], 0, [(3, 3)]), "out_of_range"),
        (lambda: Beacon(1, 0, [0, 0], np.eye(2), [0, 0], 0, [(1, 2, 3)]), "bad_shape"),
        (lambda: Radio(0, [2, 3, 2], []), "duplicate_id"),
        (lambda: Pose(1, 0, [0, float("nan")], np.eye(2)), "not_finite"),
        (lambda: Pose(1, 0, [0, 0], [[1.0, 2.0], [2.0, 1.0]]), "not_psd"),
        (lambda: AdmmMsg(1, 0, 0, [0, 0], {2: [0, float("inf")]}), "not_finite"),
        (lambda: AdmmMsg(1, 0, 0, [0, 0], {-2: [0, 0]}), "out_of_range"),
        (lambda: AdmmMsg(1, 0, 0, np.zeros(3), {}), "bad_shape"),
        (lambda: AdmmMsg(1, 0, 0, np.array([True, False]), {}), "bad_type"),
        (lambda: Command(1, 0, [0, 0], [0, 0], {"x": float("nan")}), "not_finite"),
        (lambda: Command(1, 0, [0, 0], [0, 0], {"": 1}), "out_of_range"),
        (lambda: Command(1, 0, [0, 0], [0, 0], {"x": True}), "bad_type"),
        (lambda: Command(1, 0, [0, 0], [0, 0], {"x": "1"}), "bad_type"),
        (lambda: Command(1, 0, [0, 0], [0, 0], {f"k{i}": i for i in range(300)}), "out_of_range"),
        (lambda: Command(1, 0, [0, 0], [0, 0], {}, [(1, 1)]), "out_of_range"),
        (lambda: AdmmMsg(1, 0, 0, [0, 0], {}, phase=""), "out_of_range"),
        (lambda: AdmmMsg(1, 0, 0, [0, 0], {}, round=-1), "out_of_range"),
        (lambda: TreeMsg(1, 0, 0, (), (), False, have=(1, 1)), "duplicate_id"),
        (lambda: NodeRecord(1, (), (), group=True), "bad_type"),
        (lambda: StepTelemetry(0, np.zeros((2, 2)), np.zeros((3, 2)), [0, 0], [], np.zeros((2, 2))), "bad_shape"),
        (lambda: StepTelemetry(0, np.zeros((2, 2)), np.zeros((2, 2)), [0], [], np.zeros((2, 2))), "bad_shape"),
        (
            lambda: StepTelemetry(0, np.zeros((2, 2)), np.zeros((2, 2)), [0, 0], [(0, 2)], np.zeros((2, 2))),
            "out_of_range",
        ),
        (lambda: StepTelemetry(0, np.zeros((2, 3)), np.zeros((2, 2)), [0, 0], [], np.zeros((2, 2))), "bad_shape"),
        (
            lambda: StepTelemetry(0, np.zeros((1, 2)), np.zeros((1, 2)), [0], [], np.zeros((1, 2)), {"m": 1}, "x" * 65),
            "out_of_range",
        ),
        (lambda: Control("", {}), "out_of_range"),
        (lambda: Control("x", {"a": {"nested": 1}}), "bad_type"),
        (lambda: Control("x", {"a": [[1]]}), "bad_type"),
        (lambda: Control("x", {"a": float("inf")}), "not_finite"),
    ],
)
def test_constructors_reject_invalid_fields(build: Callable[[], object], reason: str) -> None:
    with pytest.raises(InvalidMessage) as info:
        build()
    assert info.value.reason == reason


def test_messages_are_immutable_and_compare_by_value() -> None:
    a = Command(1, 2, [0.5, 0.5], [1.0, 1.0], {"k": 1})
    b = Command(1, 2, np.array([0.5, 0.5]), (1.0, 1.0), {"k": 1})
    assert a == b and a != Command(1, 2, [0.5, 0.6], [1.0, 1.0], {"k": 1}) and a != Radio(2, (), ())
    with pytest.raises(AttributeError):
        a.rid = 3  # type: ignore[misc]
    with pytest.raises(ValueError):
        a.u[0] = 9.0
    with pytest.raises(TypeError):
        hash(a)


def test_encode_refuses_oversized_messages() -> None:
    big = StepTelemetry(
        0, np.zeros((MAX_ROBOTS, 2)), np.zeros((MAX_ROBOTS, 2)), [0] * MAX_ROBOTS, [], np.zeros((MAX_ROBOTS, 2))
    )
    assert len(encode(big)) < codec.DEFAULT_MAX_BYTES  # the largest telemetry frame fits
    control = Control("x", {f"k{i}": "y" * 4000 for i in range(256)})
    assert len(encode(control)) < codec.DEFAULT_MAX_BYTES
    with pytest.raises(ValueError):
        encode(Control("x", {f"k{i}": tuple("y" * 4000 for _ in range(5)) for i in range(256)}))


def test_peek_step_reads_only_the_step() -> None:
    assert peek_step(encode(Radio(42, (), ()))) == 42
    assert peek_step(encode(Control("start"))) is None
    assert peek_step(b"\xc1") is None
    assert peek_step(msgpack.packb({"step": True})) is None


# ---------------------------------------------------------------------------------------------- fast paths


def _slow_decode(payload: bytes) -> Message | str:
    """The reference decoder: the same payload through the full field checks only (fast paths disabled)."""
    with full_checks_only():
        try:
            return decode(payload)
        except DecodeError as exc:
            return exc.reason


def _fast_decode(payload: bytes) -> Message | str:
    try:
        return decode(payload)
    except DecodeError as exc:
        return exc.reason


@settings(max_examples=400)
@given(hot_messages, st.data())
def test_fast_paths_accept_and_reject_exactly_what_the_full_checks_do(msg: Message, data: st.DataObject) -> None:
    """ADMM and tree messages decode through a fast path; on valid and on mutated wire forms it must give the
    same message (bit for bit) or the same rejection reason as the full field checks."""
    wire: dict[str, Any] = {"type": msg.TYPE, "v": msg.VERSION, **msg.to_wire()}
    if data.draw(st.booleans()):  # mutate one value anywhere (a field, a row, a record entry)
        container: dict[str, Any] | list[Any] = wire
        while True:
            slot: Any = data.draw(st.sampled_from(sorted(container)) if isinstance(container, dict)
                                  else st.integers(0, len(container) - 1))
            inner = container[slot]
            if isinstance(inner, dict | list) and inner and data.draw(st.booleans()):
                container = inner
                continue
            container[slot] = data.draw(msgpack_values | st.floats(allow_nan=True) | st.integers(-5, 5))
            break
    payload = bytes(msgpack.packb(wire, use_bin_type=True))
    fast, slow = _fast_decode(payload), _slow_decode(payload)
    assert type(fast) is type(slow)
    assert fast == slow
    if isinstance(fast, Message):
        assert isinstance(slow, Message) and _array_bits(fast) == _array_bits(slow)
        assert all(not v.flags.writeable for v in (*fast.__dict__.get("copies", {}).values(),
                                                   *fast.__dict__.get("aux", {}).values()))


def _set_path(wire: dict[str, Any], path: tuple[Any, ...], value: object) -> None:
    target: Any = wire
    for p in path[:-1]:
        target = target[p]
    target[path[-1]] = value


_ADMM_BASE = AdmmMsg(3, 7, 2, [0.5, -0.25], {1: [1.0, 2.0], 4: [3.0, 4.0]}, {1: [0.1, 0.2]}, 1, False, 5, "exchange")
_TREE_BASE = TreeMsg(3, 7, 2, [NodeRecord(3, [1, 4], [0.5, 0.25], 0), NodeRecord(4, [3], [0.25], 1)],
                     [(1, 3)], False, [3, 4])
_ADMM_TREE = dataclasses.replace(_ADMM_BASE, tree=_TREE_BASE)
_NAN, _INF = float("nan"), float("inf")


@pytest.mark.parametrize(("base", "path", "value"), [
    *[(_ADMM_BASE, path, v) for path, v in [
        (("own", 0), _INF), (("own", 1), _NAN), (("own", 0), 1), (("own", 0), True), (("own",), [1.0]),
        (("copies", 0, 0), -1), (("copies", 0, 0), 1.0), (("copies", 0, 0), True), (("copies", 0, 0), 2**53 + 1),
        (("copies", 0, 0), 4), (("copies", 0, 1), _NAN), (("copies", 0, 2), 3), (("copies", 0), [1, 2.0]),
        (("copies",), {}), (("aux", 0, 2), -_INF), (("rid",), -1), (("rid",), True), (("step",), 2**63),
        (("iteration",), 1.0), (("streak",), -2), (("round",), None), (("done",), 1), (("phase",), ""),
        (("phase",), "x" * 65), (("phase",), 3), (("copies",), [[i, 0.0, 0.0] for i in range(10_001)]),
    ]],
    *[(_TREE_BASE, path, v) for path, v in [
        (("records", 0, "nbrs"), [1, 1]), (("records", 0, "nbrs"), [-1, 4]), (("records", 0, "nbrs"), [1.0, 4]),
        (("records", 0, "nbrs"), [True, 4]), (("records", 0, "weights"), [_NAN, 0.25]),
        (("records", 0, "weights"), [_INF, 0.25]), (("records", 0, "weights"), [-_INF, 0.25]),
        (("records", 0, "weights"), [1, 0.25]), (("records", 0, "weights"), [0.5]), (("records", 0, "node"), 4),
        (("records", 0, "group"), -1), (("records", 0, "extra"), 1), (("records", 1), [4, [3], [0.25], 1]),
        (("have",), [3, 3]), (("have",), [3.0]), (("complete",), 1), (("adopted",), [[1, 1]]),
        (("adopted",), [[1, -3]]), (("round",), -1), (("records",), {}),
    ]],
    *[(_ADMM_TREE, path, v) for path, v in [
        (("tree",), 3), (("tree",), []), (("tree", "rid"), 4), (("tree", "step"), 8), (("tree", "rid"), -1),
        (("tree", "records", 0, "nbrs"), [1, 1]), (("tree", "records", 0, "weights"), [_NAN, 0.25]),
        (("tree", "have"), [3, 3]), (("tree", "extra"), 1), (("tree", "complete"), 1), (("tree",), None),
    ]],
])
def test_fast_paths_treat_each_defect_like_the_full_checks(base: Message, path: tuple[Any, ...], value: object) -> None:
    wire: dict[str, Any] = {"type": base.TYPE, "v": base.VERSION, **base.to_wire()}
    _set_path(wire, path, value)
    payload = bytes(msgpack.packb(wire, use_bin_type=True))
    fast, slow = _fast_decode(payload), _slow_decode(payload)
    assert type(fast) is type(slow) and fast == slow  # a reason string, or (ints for floats) the same message
    if isinstance(fast, Message):
        assert isinstance(slow, Message) and _array_bits(fast) == _array_bits(slow)


def test_a_spoofed_sender_is_rejected_before_its_fields_are_validated(monkeypatch: pytest.MonkeyPatch) -> None:
    payload = encode(AdmmMsg(7, 1, 1, [0.0, 0.0], {j: [0.0, 0.0] for j in range(500)}))
    validated: list[str] = []
    monkeypatch.setattr(AdmmMsg, "from_wire", classmethod(lambda cls, w: validated.append("x")))  # type: ignore[misc]
    with pytest.raises(DecodeError) as exc:
        decode(payload, AdmmMsg, key_rid=3)
    assert exc.value.reason == "sender_mismatch" and not validated


def test_unpack_then_decode_wire_is_decode() -> None:
    msg = Beacon(4, 9, [1.0, 2.0], [[1.0, 0.0], [0.0, 1.0]], [0.5, 0.5], 2, [(1, 4)])
    payload = encode(msg)
    wire = codec.unpack(payload)
    assert codec.wire_step(wire) == 9 == peek_step(payload)
    assert codec.decode_wire(wire, Beacon, key_rid=4, step_window=(9, 9)) == msg == decode(payload, Beacon, 4)
    with pytest.raises(DecodeError) as exc:
        codec.unpack(msgpack.packb([1, 2]))
    assert exc.value.reason == "not_a_map"


def test_a_tree_message_inside_an_admm_message_round_trips_and_must_name_the_same_sender() -> None:
    got = decode(encode(_ADMM_TREE), AdmmMsg)
    assert got == _ADMM_TREE and got.tree == _TREE_BASE
    assert decode(encode(_ADMM_BASE), AdmmMsg).tree is None
    with pytest.raises(InvalidMessage) as exc:
        dataclasses.replace(_ADMM_BASE, tree=dataclasses.replace(_TREE_BASE, rid=4))
    assert exc.value.reason == "sender_mismatch"


def test_a_record_weight_of_plus_infinity_is_an_ineligible_edge_and_survives_the_wire() -> None:
    """+inf marks an edge the tree may not use (a blocked line of sight, docs/algorithms.md); -inf and nan stay
    invalid, on the fast path and the full checks alike."""
    msg = TreeMsg(3, 7, 2, [NodeRecord(3, [1, 4], [_INF, 0.25], 0)], [], False, [3])
    back = decode(encode(msg), TreeMsg, key_rid=3)
    assert back == msg and back.records[0].weights == (_INF, 0.25)
    for bad in (-_INF, _NAN):
        with pytest.raises(InvalidMessage):
            NodeRecord(3, [1, 4], [bad, 0.25], 0)
