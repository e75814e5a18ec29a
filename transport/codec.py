"""msgpack codec for the wire messages: ``encode(msg) -> bytes`` and a validating ``decode``.

Wire form: one msgpack map ``{"type": <tag>, "v": 4, <field>: <value>, ...}`` (see ``messages`` for the field
representation; docs/wire.md, "Encoding"). Floats are packed as float64, so a decoded message is bit-identical
to the encoded one.

``decode`` is the receive-side gate: whatever the bytes, it returns a valid message or raises
``DecodeError(reason)`` with ``reason`` in ``messages.REASONS``; it never raises anything else. Checks, in
order: size (``too_large``), msgpack with strict limits (``not_msgpack``), envelope (``not_a_map``,
``bad_version``, ``unknown_type``, ``unexpected_type``), fields (``missing_field``, ``unknown_field``,
``bad_type``, ``bad_shape``, ``not_finite``, ``out_of_range``, ``duplicate_id``, ``not_symmetric``,
``not_psd``), then the caller's context: the sender id named by the key (``sender_mismatch``) and the
accepted step window (``stale_step``). Context checks fail closed: asking for a sender or step check on a
message that has no ``rid`` or ``step`` field rejects it.

Kept out: keys (``keyexpr``), transports.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final, TypeVar, overload

import msgpack

from transport.messages import MAX_EDGES, MESSAGE_TYPES, REASONS, InvalidMessage, Message

__all__ = ["DEFAULT_MAX_BYTES", "DecodeError", "decode", "decode_wire", "encode", "peek_step", "unpack", "wire_step"]

DEFAULT_MAX_BYTES: Final = 4 * 1024 * 1024
"""Largest payload ``decode`` accepts by default (and ``encode`` produces)."""
_MAX_ARRAY_LEN: Final = MAX_EDGES
_MAX_MAP_LEN: Final = 16_384
_MAX_STR_LEN: Final = 4096
_WIRE_VERSION: Final = 5

M = TypeVar("M", bound=Message)


class DecodeError(ValueError):
    """A received payload is not a valid message; ``reason`` is a short code from ``messages.REASONS``."""

    def __init__(self, reason: str, detail: str = "") -> None:
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


def encode(msg: Message) -> bytes:
    """The msgpack bytes of ``msg``; raises ``ValueError`` if they exceed ``DEFAULT_MAX_BYTES``."""
    wire: dict[str, Any] = {"type": msg.TYPE, "v": msg.VERSION}
    wire.update(msg.to_wire())
    payload: bytes = msgpack.packb(wire, use_bin_type=True, use_single_float=False)
    if len(payload) > DEFAULT_MAX_BYTES:
        raise ValueError(f"{msg.TYPE} message is {len(payload)} bytes, above the {DEFAULT_MAX_BYTES} limit")
    return payload


def _unpack(payload: bytes | bytearray | memoryview, max_bytes: int) -> object:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise DecodeError("not_msgpack", f"payload is {type(payload).__name__}, not bytes")
    if len(payload) > max_bytes:
        raise DecodeError("too_large", f"{len(payload)} bytes > {max_bytes}")
    try:
        return msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=_MAX_STR_LEN,
            max_bin_len=max_bytes,
            max_array_len=_MAX_ARRAY_LEN,
            max_map_len=_MAX_MAP_LEN,
            max_ext_len=max_bytes,
        )
    # msgpack raises ExtraData, FormatError, StackError, OutOfData, ValueError (limits, bad UTF-8, non-str
    # map keys), TypeError (unhashable keys) and RecursionError: all of them mean "not our msgpack".
    except Exception as exc:
        raise DecodeError("not_msgpack", type(exc).__name__) from None


def unpack(payload: bytes | bytearray | memoryview, max_bytes: int = DEFAULT_MAX_BYTES) -> dict[str, Any]:
    """The envelope of ``payload`` (size limit, msgpack with strict limits, a map), not yet validated.

    For receivers that look at the step before paying for validation (see :func:`wire_step`); pass the
    result to :func:`decode_wire`. Raises ``DecodeError``."""
    wire = _unpack(payload, max_bytes)
    if not isinstance(wire, dict):
        raise DecodeError("not_a_map", type(wire).__name__)
    return wire


def wire_step(wire: Mapping[str, Any]) -> int | None:
    """The integer ``step`` field of an unpacked envelope, or None; never raises."""
    step = wire.get("step")
    return step if type(step) is int else None


@overload
def decode(
    payload: bytes | bytearray | memoryview,
    expected_type: type[M],
    key_rid: int | None = None,
    step_window: tuple[int, int] | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> M: ...


@overload
def decode(
    payload: bytes | bytearray | memoryview,
    expected_type: None = None,
    key_rid: int | None = None,
    step_window: tuple[int, int] | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> Message: ...


def decode(
    payload: bytes | bytearray | memoryview,
    expected_type: type[Message] | None = None,
    key_rid: int | None = None,
    step_window: tuple[int, int] | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> Message:
    """The valid message in ``payload``, or ``DecodeError``.

    ``expected_type``: the only acceptable message class. ``key_rid``: the sender id the key names; it must
    equal ``msg.rid``. ``step_window=(lo, hi)``: ``lo <= msg.step <= hi`` is required.
    """
    return decode_wire(unpack(payload, max_bytes), expected_type, key_rid, step_window)


@overload
def decode_wire(wire: dict[str, Any], expected_type: type[M], key_rid: int | None = None,
                step_window: tuple[int, int] | None = None) -> M: ...


@overload
def decode_wire(wire: dict[str, Any], expected_type: None = None, key_rid: int | None = None,
                step_window: tuple[int, int] | None = None) -> Message: ...


def decode_wire(wire: dict[str, Any], expected_type: type[Message] | None = None, key_rid: int | None = None,
                step_window: tuple[int, int] | None = None) -> Message:
    """:func:`decode` of an envelope from :func:`unpack` (which it consumes: the dict is modified).

    A sender id that differs from the key's is rejected before the fields are validated (a spoofed message
    costs no more than its unpacking); the reason is the same as after validation."""
    version = wire.pop("v", None)
    if type(version) is not int or version != _WIRE_VERSION:
        raise DecodeError("bad_version", repr(version)[:40])
    tag = wire.pop("type", None)
    cls = MESSAGE_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise DecodeError("unknown_type", repr(tag)[:40])
    if expected_type is not None and cls is not expected_type:
        raise DecodeError("unexpected_type", f"{tag}, expected {expected_type.TYPE}")
    if key_rid is not None:
        claimed = wire.get("rid")
        if type(claimed) is int and claimed != key_rid:  # malformed ids are left to the field checks
            raise DecodeError("sender_mismatch", f"key names {key_rid}, payload says {claimed}")
    try:
        msg = cls.from_wire(wire)
    except InvalidMessage as exc:
        raise DecodeError(exc.reason, exc.detail) from None
    if key_rid is not None and getattr(msg, "rid", None) != key_rid:
        raise DecodeError("sender_mismatch", f"key names {key_rid}, payload says {getattr(msg, 'rid', None)}")
    if step_window is not None:
        step = getattr(msg, "step", None)
        lo, hi = step_window
        if not isinstance(step, int) or not lo <= step <= hi:
            raise DecodeError("stale_step", f"step {step} outside [{lo}, {hi}]")
    return msg


def peek_step(payload: bytes | bytearray | memoryview, max_bytes: int = DEFAULT_MAX_BYTES) -> int | None:
    """The integer ``step`` field of a msgpack-map payload without validating the rest, or None.

    Used by the fault layer to place a message in a partition's step window; never raises.
    """
    try:
        wire = _unpack(payload, max_bytes)
    except DecodeError:
        return None
    return wire_step(wire) if isinstance(wire, Mapping) else None
