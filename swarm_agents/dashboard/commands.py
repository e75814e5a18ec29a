"""The ``swarm dashboard`` and ``swarm replay`` subcommands: argument parsing, validation, exit codes.

``swarm_agents.cli`` calls ``add_parsers(sub)``; both parsers bind ``main(args)`` as their ``func``. Bad input is
one line on stderr and exit code 2; Ctrl-C or SIGTERM ends the command cleanly (exit 130 / 143).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys
from collections.abc import Coroutine
from dataclasses import replace
from pathlib import Path
from typing import Any, Final

__all__ = ["COMMANDS", "add_parsers", "main"]

COMMANDS: Final = ("dashboard", "replay")


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``dashboard`` and ``replay`` to the ``swarm`` subcommands."""
    from .replay_cli import DEFAULT_ENDPOINT

    dash = sub.add_parser(
        "dashboard", help="live web view of a running or replayed swarm (http://127.0.0.1:8050)",
        description="Subscribe to a run's telemetry over Zenoh and serve a live page: the arena, robots by "
        "subgroup with measured positions and uncertainty ellipses, the enforced tree, targets, and the Fig. 3 "
        f"metrics. With RUN_DIR the namespace and endpoints come from its run.json (endpoint {DEFAULT_ENDPOINT} "
        "when it names none, e.g. for `swarm replay`).")
    dash.add_argument("run_dir", nargs="?", type=Path, default=None, metavar="RUN_DIR",
                      help="a run directory (its run.json says where to connect)")
    dash.add_argument("--namespace", default=None, help="the run's key namespace (instead of RUN_DIR's)")
    dash.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                      help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; default: run.json's)")
    dash.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                      help="Zenoh endpoint this session listens on (default tcp/127.0.0.1:0)")
    dash.add_argument("--scenario", default=None,
                      help="scenario name or TOML: obstacles, group names, sensor covariance (default: the run's)")
    dash.add_argument("--host", default="127.0.0.1", help="address the web page is served on (default 127.0.0.1)")
    dash.add_argument("--port", type=int, default=8050, help="port of the web page (default 8050; 0: any free port)")
    dash.add_argument("--idle-s", type=float, default=3.0,
                      help="telemetry silent this long (or 8 step periods, if longer) means the run ended (default 3)")
    dash.add_argument("--foxglove", action="store_true",
                      help="also serve the telemetry to the Foxglove app over WebSocket (needs foxglove-sdk)")
    dash.add_argument("--foxglove-port", type=int, default=8765, help="Foxglove WebSocket port (default 8765)")
    dash.add_argument("--wait-run-s", type=float, default=None, metavar="S",
                      help="RUN_DIR is a run that is starting: wait up to S seconds for its run.json (written when "
                      "the swarm is up) instead of failing at once (what `swarm run --dashboard` uses)")

    rep = sub.add_parser(
        "replay", help="republish a recorded run's telemetry over Zenoh (for the dashboard and Foxglove)",
        description="Republish RUN_DIR/recording.mcap's step telemetry, byte for byte, on <ns>/telemetry/step at "
        f"RATE times the recorded pace. Listens on {DEFAULT_ENDPOINT} unless --connect/--listen say otherwise, "
        "and waits until a dashboard or router is linked before step 0.")
    rep.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory holding recording.mcap")
    rep.add_argument("--rate", type=float, default=1.0,
                     help="speed-up over the recorded step period (default 1; 0 or inf: as fast as possible)")
    rep.add_argument("--namespace", default=None, help="publish under this namespace (default: run.json's)")
    where = rep.add_mutually_exclusive_group()
    where.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="connect to a router or a dashboard at ENDPOINT (repeatable)")
    where.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       help=f"listen on ENDPOINT (repeatable; default {DEFAULT_ENDPOINT})")
    rep.add_argument("--wait-s", type=float, default=None,
                     help="give up if no dashboard or router is linked within this many seconds (default: wait)")
    rep.add_argument("--quiet", action="store_true", help="no progress output")
    for parser in (dash, rep):
        parser.set_defaults(func=main)


class UsageError(ValueError):
    """A bad argument; the message is the one line the user sees."""


def main(args: argparse.Namespace) -> int:
    """Run ``swarm dashboard`` or ``swarm replay``; returns the exit code."""
    try:
        coro = _dashboard(args) if args.cmd == "dashboard" else _replay(args)
    except UsageError as exc:
        print(f"swarm {args.cmd}: error: {exc}", file=sys.stderr)
        return 2
    return _run(coro, args.cmd)


def _run(coro: Coroutine[Any, Any, int], cmd: str) -> int:
    """Run ``coro``; SIGINT/SIGTERM cancel it; user-facing failures are one line with exit 2."""
    from sim_server.replay import ReplayError
    from transport.base import TransportError

    from .foxglove_bridge import FoxgloveUnavailable

    stopped: list[int] = []

    async def supervised() -> int:
        task = asyncio.current_task()
        assert task is not None
        loop = asyncio.get_running_loop()

        def stop(code: int) -> None:
            stopped.append(code)
            task.cancel()

        for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
            loop.add_signal_handler(sig, stop, code)
        return await coro

    try:
        return asyncio.run(supervised())
    except asyncio.CancelledError:
        return stopped[0] if stopped else 130
    except (ReplayError, TransportError, FoxgloveUnavailable, UsageError) as exc:
        print(f"swarm {cmd}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the web port is taken or the host is not ours
        print(f"swarm {cmd}: error: cannot serve the page ({exc.strerror or exc}); pass --port P or --host H",
              file=sys.stderr)
        return 2


def _endpoints(values: list[str], flag: str) -> tuple[str, ...]:
    from transport.zenoh_transport import ZenohSettings

    for e in values:
        try:
            ZenohSettings(connect=(e,))
        except ValueError:
            raise UsageError(f"{flag} {e!r}: expected an endpoint like tcp/127.0.0.1:7447") from None
    return tuple(values)


def _namespace(ns: str) -> str:
    from transport.keyexpr import validate_namespace

    try:
        return validate_namespace(ns)
    except ValueError as exc:
        raise UsageError(f"--namespace: {exc}") from None


def _dashboard(args: argparse.Namespace) -> Coroutine[Any, Any, int]:
    from .service import run_dashboard

    if args.run_dir is None and args.namespace is None:
        raise UsageError("pass a run directory (RUN_DIR) or --namespace NS with --connect ENDPOINT")
    if not 0 <= args.port <= 65535 or not 0 <= args.foxglove_port <= 65535:
        raise UsageError("--port and --foxglove-port: must be 0..65535")
    if not (math.isfinite(args.idle_s) and args.idle_s > 0):
        raise UsageError(f"--idle-s: must be a positive number of seconds, got {args.idle_s}")
    wait_s = args.wait_run_s
    if wait_s is not None and not (wait_s > 0 and args.run_dir is not None):
        raise UsageError(f"--wait-run-s: needs RUN_DIR and a positive number of seconds, got {wait_s}")
    _endpoints(args.connect, "--connect")
    _endpoints(args.listen, "--listen")
    if wait_s is not None and args.run_dir.is_dir() and not (args.run_dir / "run.json").is_file():
        async def wait_then_go() -> int:
            run_json = args.run_dir / "run.json"
            loop = asyncio.get_running_loop()
            deadline = loop.time() + wait_s
            while not run_json.is_file():
                if loop.time() > deadline:
                    raise UsageError(f"{run_json}: not written within --wait-run-s {wait_s:g}; did the run start?")
                await asyncio.sleep(0.1)
            await run_dashboard(_dashboard_options(args))
            return 0

        return wait_then_go()
    options = _dashboard_options(args)

    async def go() -> int:
        await run_dashboard(options)
        return 0

    return go()


def _dashboard_options(args: argparse.Namespace) -> Any:
    """The validated ``DashboardOptions`` of ``swarm dashboard`` (``UsageError`` for bad input)."""
    from transport.zenoh_transport import ZenohSettings

    from .replay_cli import DEFAULT_ENDPOINT
    from .scene import RunDirError, SceneInfo, load_run_info, scene_from_scenario, scene_of_run
    from .service import DashboardOptions
    from .state import StateLimits
    from .web import WebSettings

    connect = _endpoints(args.connect, "--connect")
    listen = _endpoints(args.listen, "--listen") or ("tcp/127.0.0.1:0",)
    if args.run_dir is not None:
        try:
            run = load_run_info(args.run_dir)
        except RunDirError as exc:
            raise UsageError(str(exc)) from None
        ns = _namespace(args.namespace or run.namespace)
        scene = scene_of_run(run, args.scenario)
        connect = connect or tuple(e for e in run.endpoints if "/" in e) or (DEFAULT_ENDPOINT,)
    else:
        ns = _namespace(args.namespace)
        scene = SceneInfo(namespace=ns)
        if args.scenario:
            scene = scene_from_scenario(scene, args.scenario)
        if not connect:
            raise UsageError("--namespace without RUN_DIR needs --connect ENDPOINT (the router or sim to join)")
    scene = replace(scene, namespace=ns)
    return DashboardOptions(
        namespace=ns, scene=scene, zenoh=ZenohSettings(mode="peer", listen=listen, connect=connect),
        web=WebSettings(host=args.host, port=args.port), limits=StateLimits(idle_s=args.idle_s),
        foxglove_port=args.foxglove_port if args.foxglove else None)


def _replay(args: argparse.Namespace) -> Coroutine[Any, Any, int]:
    from sim_server.recording import recording_path
    from transport.zenoh_transport import ZenohSettings

    from .replay_cli import DEFAULT_ENDPOINT, ReplayOptions, run_replay
    from .scene import RunDirError, load_run_info

    if math.isnan(args.rate) or args.rate < 0:
        raise UsageError(f"--rate: must be >= 0 (0 or inf: as fast as possible), got {args.rate}")
    if args.wait_s is not None and not args.wait_s > 0:
        raise UsageError(f"--wait-s: must be > 0, got {args.wait_s}")
    rec = recording_path(args.run_dir)
    if not rec.is_file():
        raise UsageError(f"{rec}: no recording; pass a run directory written by `swarm run --out DIR`")
    if args.namespace is not None:
        ns = _namespace(args.namespace)
    else:
        try:
            ns = _namespace(load_run_info(args.run_dir).namespace)
        except RunDirError as exc:
            raise UsageError(f"{exc} (or pass --namespace NS)") from None
    connect = _endpoints(args.connect, "--connect")
    listen = _endpoints(args.listen, "--listen") or (() if connect else (DEFAULT_ENDPOINT,))
    options = ReplayOptions(run_dir=args.run_dir, namespace=ns,
                            zenoh=ZenohSettings(mode="peer", listen=listen, connect=connect),
                            rate=args.rate, wait_s=args.wait_s, quiet=args.quiet)

    async def go() -> int:
        await run_replay(options)
        return 0

    return go()
