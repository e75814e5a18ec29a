"""Replay a recorded run: republish its ``/telemetry/step`` payloads, byte for byte, on a transport.

``replay(path, transport, ns)`` reads ``recording.mcap`` (a closed one, or the finished steps of a killed run)
and publishes every recorded ``StepTelemetry`` payload on ``<ns>/telemetry/step`` with ``QoS.TELEMETRY``, in
step order, step k at ``t0 + (k - k_first) * dt_s / rate`` on the event-loop clock (``rate <= 0`` or ``inf``:
as fast as possible, yielding to the loop between payloads). A dashboard cannot tell a replay from the run.

Kept out: decoding the payloads (they are opaque bytes here), the other channels of the recording.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path

from transport import keyexpr
from transport.base import QoS, Transport

from .recording import RecordingError, read_recording

__all__ = ["ReplayError", "replay"]


class ReplayError(RuntimeError):
    """The recording cannot be replayed; the message says what to do instead."""


async def replay(path: Path | str, transport: Transport, ns: str, rate: float = 1.0, dt_s: float | None = None,
                 on_step: Callable[[int, bytes], None] | None = None) -> int:
    """Publish the recorded telemetry of ``path`` (a ``.mcap`` or a run directory) on ``transport``.

    ``rate``: speed-up over the recorded step period (``dt_s``, default: the recording's ``/meta``);
    ``on_step(step, payload)`` runs after each publication. Returns the number of payloads published.
    Raises ``ReplayError`` for a missing, unreadable or empty recording.
    """
    if math.isnan(rate):
        raise ValueError("rate: must be a number (<= 0 or inf for as fast as possible), got nan")
    key = keyexpr.telemetry_step(ns)
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        raise ReplayError(f"{exc}; pass a run directory written by `swarm run --out DIR` or its "
                          "recording.mcap") from None
    frames = [(s["step"], payload) for s in rec.steps if (payload := s["telemetry"]) is not None]
    if not frames:
        what = "no finished step" if not rec.steps else "steps but no /telemetry/step payloads"
        raise ReplayError(f"{rec.path}: the recording holds {what}; replay a run that completed a step with "
                          "telemetry recorded")
    paced = rate > 0 and not math.isinf(rate)
    period_s = dt_s if dt_s is not None else rec.dt_s
    if paced and (period_s is None or not (math.isfinite(period_s) and period_s > 0)):
        raise ReplayError(f"{rec.path}: no valid step period (dt_s={period_s!r}); pass dt_s=SECONDS or "
                          "rate=inf")
    pace_s = period_s / rate if paced and period_s is not None else 0.0
    loop = asyncio.get_running_loop()
    t0, first = loop.time(), frames[0][0]
    for step, payload in frames:
        delay = t0 + (step - first) * pace_s - loop.time()
        await asyncio.sleep(delay if delay > 0 else 0)
        await transport.publish(key, payload, QoS.TELEMETRY)
        if on_step is not None:
            on_step(step, payload)
    return len(frames)
