"""An outside telemetry subscriber: plain zenoh + msgpack, nothing imported from this project (docs/wire.md).

It reads the namespace and the Zenoh endpoints from a run's ``run.json`` (waiting for it if the run is still
starting), subscribes to ``<ns>/telemetry/step`` and prints one line per step, ``step=K`` and then
``name=value`` for the metrics below (full precision), until ``--steps`` steps or the run's ``<ns>/ctl/stop``::

    python examples/telemetry_subscriber.py runs/small8-dec-lct-s0-20270101-120000 [--steps 50]
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from pathlib import Path

import msgpack
import zenoh

WIRE_VERSION = 5  # the version this example was written for; a run's own is in run.json ("wire_version")
METRICS = ("lambda2", "lambda2_min_subgroup", "safety_margin", "task_distance", "collisions")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="run directory or its run.json")
    ap.add_argument("--steps", type=int, default=None, help="exit after this many steps (default: at ctl/stop)")
    ap.add_argument("--wait-s", type=float, default=120.0, help="how long to wait for run.json")
    args = ap.parse_args(argv)
    path, deadline = args.run if args.run.suffix == ".json" else args.run / "run.json", time.monotonic() + args.wait_s
    while not path.exists():  # the sim writes it (atomically) once every robot is up, right before step 0
        if time.monotonic() > deadline:
            sys.exit(f"{path}: not there after {args.wait_s:g} s")
        time.sleep(0.1)
    info = json.loads(path.read_text())
    ns, endpoints = info["namespace"], info.get("endpoints") or []
    version = int(info.get("wire_version", WIRE_VERSION))
    if not endpoints:
        sys.exit(f"run.json: no endpoints (a {info.get('transport')} run is on no network)")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
    seen, bad, last, stop_steps, stop_at = 0, 0, -1, None, 0.0
    with zenoh.open(conf) as session:
        subs = [session.declare_subscriber(f"{ns}/{what}", lambda s, w=what: inbox.put((w, s.payload.to_bytes())))
                for what in ("telemetry/step", "ctl/stop")]
        while (args.steps is None or seen < args.steps) and (stop_steps is None or last + 1 < stop_steps):
            try:
                what, payload = inbox.get(timeout=0.2)
            except queue.Empty:
                if stop_steps is not None and time.monotonic() > stop_at:
                    break  # stopped, and the last steps did not follow within a second
                continue
            try:
                msg = msgpack.unpackb(payload, raw=False)
                if msg["v"] != version or msg["type"] != {"ctl/stop": "ctl"}.get(what, "telemetry_step"):
                    raise ValueError("another version or message type")
                if what == "ctl/stop" and msg["kind"] == "stop":
                    # the stop can overtake the last telemetry (a lower priority): wait a second for the steps it names
                    stop_steps, stop_at = int(msg["body"]["steps"]), time.monotonic() + 1.0
                elif what == "telemetry/step":
                    step, m = int(msg["step"]), msg["metrics"]
                    print(f"step={step}", *(f"{k}={m[k]!r}" for k in METRICS if k in m), flush=True)
                    seen, last = seen + 1, step
            except Exception:  # not msgpack, another version, a field missing or of the wrong kind: count, drop
                bad += 1
        for sub in subs:
            sub.undeclare()
    print(f"telemetry subscriber: {seen} steps from {ns} via {', '.join(endpoints)}, {bad} bad messages",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
