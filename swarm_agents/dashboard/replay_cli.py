"""``swarm replay RUN_DIR``: republish a recording's step telemetry over Zenoh, for the dashboard and Foxglove.

The shell around ``sim_server.replay.replay``: open a Zenoh peer (listening on ``--listen``, by default
``DEFAULT_ENDPOINT`` where ``swarm dashboard`` looks when a run directory names no endpoint, or connecting to
``--connect``), wait until some node is linked (a dashboard, or the router), give its subscriptions a moment to
arrive, then publish every recorded payload on ``<ns>/telemetry/step`` at ``rate`` times the recorded pace.
The namespace is the run's own (``run.json``) unless ``--namespace`` says otherwise.

Kept out: reading the recording (``sim_server.recording``), pacing (``sim_server.replay``).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from sim_server.replay import replay
from transport.base import TransportError
from transport.zenoh_transport import ZenohSettings, ZenohTransport

__all__ = ["DEFAULT_ENDPOINT", "ReplayOptions", "run_replay"]

DEFAULT_ENDPOINT: Final = "tcp/127.0.0.1:7447"
"""Where ``swarm replay`` listens and ``swarm dashboard RUN_DIR`` connects when nothing else is said."""


@dataclass(frozen=True)
class ReplayOptions:
    """``swarm replay`` options, validated by the CLI. ``wait_s``: how long to wait for a linked node
    (None: for ever); ``settle_s``: the pause after the first link for remote subscriptions to arrive."""

    run_dir: Path
    namespace: str
    zenoh: ZenohSettings
    rate: float = 1.0
    wait_s: float | None = None
    settle_s: float = 0.5
    quiet: bool = False


async def run_replay(options: ReplayOptions) -> int:
    """Replay once; returns the number of steps published. Raises ``ReplayError`` / ``TransportError``."""
    transport = await ZenohTransport.open(options.zenoh)
    try:
        where = ", ".join((*options.zenoh.listen, *options.zenoh.connect)) or "default endpoints"
        if not transport.peer_ids():
            if not options.quiet:
                print(f"replay: waiting for a dashboard or router on {where} ...", flush=True)
            if not await transport.wait_for_peers(1, options.wait_s if options.wait_s is not None else 1e9):
                raise TransportError(f"no dashboard or router linked on {where} within {options.wait_s} s")
        await asyncio.sleep(options.settle_s)  # the peer's subscriber declarations follow its link
        t0 = time.perf_counter()
        last = [-1]

        def on_step(step: int, _payload: bytes) -> None:
            last[0] = step

        count = await replay(options.run_dir, transport, options.namespace, rate=options.rate, on_step=on_step)
        if not options.quiet:
            print(f"replay: published {count} steps (last step {last[0]}) on {options.namespace} in "
                  f"{time.perf_counter() - t0:.1f} s", flush=True)
        await asyncio.sleep(0.2)  # let the last samples leave before the session closes
        return count
    finally:
        with contextlib.suppress(TransportError):
            await transport.close()
