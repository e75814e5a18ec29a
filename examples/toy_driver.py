"""A toy robot driver: what stands between `swarm agent --pose-key ... --cmd-key ...` and real robots.

It is deliberately *not* the sim server: plain ``zenoh`` and ``msgpack``, no radio model, no links, no
telemetry. It owns the true positions of N point robots, and every step it

1. publishes each robot's noisy pose (truth + Gaussian noise with the scenario's sensor covariance) on that
   robot's pose key only, as a ``pose`` message ``{type: "pose", v: 5, rid, step, x_hat: [x, y], cov}``;
2. waits for each robot's command ``{rid, step, u: [ux, uy], ...}`` on its command key (re-sending the poses
   of robots that have not answered every ``--resend-s``, as a localization stream would), up to
   ``--step-deadline-s``; a missing command is counted and that robot stands still;
3. integrates x <- x + dt * u and goes on.

At the end it writes ``--out`` (JSON): the true positions of every step, the subgroups, obstacles, radio range
and robot diameter, and the commands it missed, so a test can judge collisions and connectivity from the
driver's own truth. The scenario file gives the initial positions, dt, noise and obstacles (read with the
project's scenario loader; a real driver would have its robots instead).

Run (a Zenoh router on 127.0.0.1:7447, agents started with the same keys)::

    python examples/toy_driver.py --scenario small8 --connect tcp/127.0.0.1:7447 \\
        --pose-key 'robot/{id}/pose' --cmd-key 'robot/{id}/cmd' --steps 100 --out truth.json
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from sim_server.scenario import group_of, initial_positions, load_scenario


def _config(connect: list[str]) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", default="small8", help="scenario name in deploy/scenarios or a TOML path")
    ap.add_argument("--connect", action="append", required=True, metavar="ENDPOINT", help="Zenoh router endpoint")
    ap.add_argument("--pose-key", default="robot/{id}/pose", help="pose key template ({id}: robot id)")
    ap.add_argument("--cmd-key", default="robot/{id}/cmd", help="command key template ({id}: robot id)")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="seed of the pose noise")
    ap.add_argument("--resend-s", type=float, default=1.0)
    ap.add_argument("--step-deadline-s", type=float, default=30.0)
    ap.add_argument("--out", type=Path, required=True, help="where to write the truth (JSON)")
    args = ap.parse_args(argv)

    scenario = load_scenario(args.scenario)
    n = scenario.n_robots
    x = np.asarray(initial_positions(scenario), dtype=np.float64).copy()
    dt = scenario.world.dt_s
    sensor_cov = np.asarray(scenario.noise.sensor_matrix, dtype=np.float64)
    chol = np.linalg.cholesky(sensor_cov)
    rng = np.random.default_rng(args.seed)
    inbox: queue.Queue[bytes] = queue.Queue()
    session = zenoh.open(_config(args.connect))
    try:
        pubs = [session.declare_publisher(args.pose_key.replace("{id}", str(i)),
                                          congestion_control=zenoh.CongestionControl.BLOCK) for i in range(n)]
        subs = [session.declare_subscriber(args.cmd_key.replace("{id}", str(i)),
                                           lambda s: inbox.put(s.payload.to_bytes())) for i in range(n)]
        truth = [x.tolist()]
        missing: list[list[int]] = []
        t0 = time.monotonic()
        for k in range(args.steps):
            meas = x + rng.standard_normal((n, 2)) @ chol.T
            poses = [msgpack.packb({"type": "pose", "v": 5, "rid": i, "step": k, "x_hat": meas[i].tolist(),
                                    "cov": sensor_cov.tolist()}) for i in range(n)]
            u = np.zeros((n, 2))
            got: set[int] = set()
            deadline = time.monotonic() + args.step_deadline_s
            resend = 0.0
            while len(got) < n and time.monotonic() < deadline:
                if time.monotonic() >= resend:
                    for i in range(n):
                        if i not in got:
                            pubs[i].put(poses[i])
                    resend = time.monotonic() + args.resend_s
                try:
                    msg: Any = msgpack.unpackb(inbox.get(timeout=0.05))
                except queue.Empty:
                    continue
                except ValueError:
                    continue  # not msgpack: ignored
                if not isinstance(msg, dict) or msg.get("step") != k or msg.get("rid") not in range(n):
                    continue  # an old step's command, or garbage
                ux, uy = msg.get("u", (0.0, 0.0))
                if np.isfinite(ux) and np.isfinite(uy):
                    u[msg["rid"]] = (ux, uy)
                    got.add(msg["rid"])
            missing.append(sorted(set(range(n)) - got))
            x = x + dt * u
            truth.append(x.tolist())
            if k % 10 == 0 or k == args.steps - 1:
                print(f"toy driver: step {k + 1}/{args.steps} ({(k + 1) / (time.monotonic() - t0):.2f} steps/s, "
                      f"{sum(map(len, missing))} commands missed)", file=sys.stderr, flush=True)
        for s in subs:
            s.undeclare()
    finally:
        session.close()
    args.out.write_text(json.dumps({
        "scenario": scenario.name, "dt_s": dt, "truth": truth, "missing": missing,
        "groups": [int(g) for g in group_of(scenario)], "obstacles": [list(o) for o in scenario.world.obstacles],
        "obstacle_radius_m": scenario.world.obstacle_radius_m, "robot_diameter_m": scenario.world.robot_diameter_m,
        "range_m": scenario.radio.range_m}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
