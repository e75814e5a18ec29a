"""What every runtime process shares: its Zenoh endpoints, robot id lists, and a supervised asyncio main.

One process plays one role (``swarm sim``, ``swarm agent``, ``swarm planner``, ``swarm router``); the launcher
(:mod:`launcher`) starts them as children, a user can start them by hand on several machines. Here:

- :class:`NetOptions`: mode and explicit endpoints (multicast scouting is always off: every process names
  where it connects), turned into :class:`transport.zenoh_transport.ZenohSettings` by :func:`open_zenoh`,
  which also waits for the first connection so that a wrong ``--connect`` is a one-line error, not a hang;
- :func:`parse_ids`: ``"0-11"``, ``"0,1,2"``, ``"0-3,8"`` -> robot ids;
- :func:`run_main`: runs a role's coroutine, turning SIGINT/SIGTERM into cancellation (the coroutine's
  ``finally`` blocks close sessions and undeclare tokens) and returning an exit code.

Kept out: what a role does (:mod:`sim_node`, :mod:`agent_node`) and process spawning (:mod:`launcher`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Coroutine, Iterator
from dataclasses import dataclass
from typing import Any, Literal

from transport.base import TransportError
from transport.zenoh_transport import ZenohSettings, ZenohTransport, open_router

from .logs import LOG_FORMAT
from .run import RunError

Mode = Literal["peer", "client"]
CHILD_ENV = {"OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
             "PYTHONUNBUFFERED": "1"}
"""Set in every child process: two BLAS threads per process oversubscribe a small machine badly."""
TRAFFIC: dict[str, Any] = {"queue_batches": 16, "block_timeout_ms": 60_000, "shared_memory": False}
"""Zenoh transport settings of every runtime session and router: a step's burst of protocol messages fanned
out to every process must wait for slow subscribers, never make Zenoh close the link (which loses messages);
no shared-memory transport (its watchdog misses its period under load and messages were lost)."""
HARD_EXIT_S = 10.0
"""After SIGINT/SIGTERM, a role process exits at the latest this long after the signal."""
SWITCH_INTERVAL_S = 0.0005
"""GIL switch interval of a runtime process (Python's default is 0.005 s)."""


@dataclass(frozen=True)
class NetOptions:
    """Where one process's Zenoh session listens and connects.

    ``mode``: ``peer`` (meshes with the other peers through gossip) or ``client`` (talks only through the
    router it connects to). ``lease_ms``: a hung process is declared gone after this long. ``connect_wait_s``:
    how long to wait for the first connection before giving up with an error. ``config_file``: a Zenoh JSON5
    file loaded first (credentials, TLS: deploy/zenoh/); the options above are set over it.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    lease_ms: int = 10000
    connect_wait_s: float = 60.0
    config_file: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client"):
            raise RunError(f"--mode: must be peer or client, got {self.mode!r}")
        if self.mode == "client" and not self.connect:
            raise RunError("--mode client needs --connect ENDPOINT (the router to talk through)")
        if not self.connect_wait_s > 0:
            raise RunError(f"connect wait must be > 0 s, got {self.connect_wait_s}")
        try:
            settings = self.settings()
            if self.config_file is not None:
                settings.to_config()  # a bad --config file is a one-line error, not a traceback
        except ValueError as exc:
            raise RunError(" ".join(str(exc).split())) from None  # Zenoh's parse errors span lines

    def settings(self) -> ZenohSettings:
        """The Zenoh session settings (clients wait for their router instead of failing at once)."""
        return ZenohSettings(mode=self.mode, listen=self.listen, connect=self.connect, lease_ms=self.lease_ms,
                             connect_timeout_ms=-1 if self.mode == "client" else None,
                             open_timeout_s=self.connect_wait_s, config_file=self.config_file, **TRAFFIC)

    def argv(self) -> list[str]:
        """These options as command-line arguments of a role command."""
        out = ["--mode", self.mode, "--lease-ms", str(self.lease_ms), "--connect-wait-s", str(self.connect_wait_s)]
        for e in self.listen:
            out += ["--listen", e]
        for e in self.connect:
            out += ["--connect", e]
        if self.config_file is not None:
            out += ["--config", self.config_file]
        return out


async def open_zenoh(net: NetOptions) -> ZenohTransport:
    """Open the session; with ``connect`` endpoints, wait until one of them answers (else ``RunError``)."""
    where = ", ".join(net.connect)
    try:
        transport = await ZenohTransport.open(net.settings())
    except TransportError as exc:
        if net.connect:
            raise RunError(f"could not reach {where} within {net.connect_wait_s:g} s: is the router or sim "
                           f"running there? ({exc})") from None
        raise RunError(f"could not open a Zenoh session: {exc}") from None
    if net.connect and not await transport.wait_for_peers(1, net.connect_wait_s):
        await transport.close()
        raise RunError(f"could not reach {where} within {net.connect_wait_s:g} s: is the router or sim running "
                       "there, and is the endpoint right?")
    return transport


def parse_ids(text: str, n_robots: int | None = None) -> tuple[int, ...]:
    """Robot ids from ``"3"``, ``"0-11"``, ``"0,1,2"`` or ``"0-3,8,10-11"`` (sorted, unique).

    Raises ``RunError`` on bad syntax or (with ``n_robots``) on an id outside ``0..n_robots-1``.
    """
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise RunError(f"--ids: expected like 0-11 or 0,1,2, got {text!r}") from None
        if a < 0 or b < a:
            raise RunError(f"--ids: bad range {part!r} in {text!r}")
        ids.update(range(a, b + 1))
    if n_robots is not None:
        bad = sorted(i for i in ids if i >= n_robots)
        if bad:
            raise RunError(f"--ids: robots {bad} do not exist (the scenario has robots 0-{n_robots - 1})")
    return tuple(sorted(ids))


def format_ids(ids: tuple[int, ...] | list[int]) -> str:
    """The inverse of :func:`parse_ids`: ``[0, 1, 2, 5]`` -> ``"0-2,5"``."""
    parts: list[str] = []
    s = sorted(ids)
    i = 0
    while i < len(s):
        j = i
        while j + 1 < len(s) and s[j + 1] == s[j] + 1:
            j += 1
        parts.append(str(s[i]) if i == j else f"{s[i]}-{s[j]}")
        i = j + 1
    return ",".join(parts)


def run_main(coro: Coroutine[Any, Any, int], role: str) -> int:
    """Run a role's coroutine; SIGINT/SIGTERM cancel it (exit 130/143); ``RunError`` is one line, exit 2."""
    got: list[int] = []
    # Zenoh's callback threads need the GIL to hand a sample to the loop; with the default 5 ms switch
    # interval each of them can wait that long behind a busy loop thread, which throttles delivery.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    # the level is the process's: warnings, or what ``swarm -v`` set (:mod:`.logs`)
    logging.basicConfig(format=LOG_FORMAT.format(role=role), stream=sys.stderr)

    async def supervised() -> int:
        loop = asyncio.get_running_loop()
        task = asyncio.ensure_future(coro)  # bare: the role's whole program, which a signal cancels

        def on_signal(sig: int) -> None:
            got.append(sig)
            task.cancel()
            # the coroutine's finally blocks close the session; if anything there hangs, go anyway
            loop.call_later(HARD_EXIT_S, _hard_exit, 128 + sig)

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig)
        try:
            return await task
        except asyncio.CancelledError:
            return 128 + (got[0] if got else signal.SIGINT)

    try:
        with _profiled(role):
            return asyncio.run(supervised())
    except RunError as exc:
        print(f"swarm {role}: error: {exc}", file=sys.stderr, flush=True)
        return 2


PROFILE_ENV = "SWARM_PROFILE_DIR"
"""Developer switch: when set, every role run by :func:`run_main` runs under cProfile and writes
``<dir>/<role>-<pid>.prof`` on exit (read it with ``python -m pstats`` or snakeviz)."""


@contextlib.contextmanager
def _profiled(role: str) -> Iterator[None]:
    where = os.environ.get(PROFILE_ENV)
    if not where:
        yield
        return
    import cProfile

    prof = cProfile.Profile()
    prof.enable()
    try:
        yield
    finally:
        prof.disable()
        os.makedirs(where, exist_ok=True)
        prof.dump_stats(os.path.join(where, f"{role}-{os.getpid()}.prof"))


def _hard_exit(code: int) -> None:
    sys.stderr.write(f"swarm: shutdown did not finish within {HARD_EXIT_S:g} s; exiting\n")
    sys.stderr.flush()
    os._exit(code)


def set_parent_death_signal() -> None:
    """Linux: have the kernel send SIGTERM to this process when its parent dies (used as ``preexec_fn``)."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
        if os.getppid() == 1:  # the parent already died before prctl took effect
            os.kill(os.getpid(), signal.SIGTERM)


def serve_router(listen: tuple[str, ...], connect: tuple[str, ...], lease_ms: int,
                 config_file: str | None = None) -> int:
    """``swarm router``: a Zenoh router (a Python session in router mode) until SIGINT/SIGTERM."""
    try:
        settings = ZenohSettings(mode="router", listen=listen, connect=connect, lease_ms=lease_ms,
                                 config_file=config_file, **TRAFFIC)
        settings.to_config()  # a bad --config file is one line here, not a traceback
    except ValueError as exc:
        print(f"swarm router: error: {' '.join(str(exc).split())}", file=sys.stderr)  # one line
        return 2
    signals = {signal.SIGINT, signal.SIGTERM}
    signal.pthread_sigmask(signal.SIG_BLOCK, signals)  # before Zenoh starts its threads: they inherit the mask
    try:
        router = open_router(settings)
    except TransportError as exc:
        print(f"swarm router: error: {exc} (is the port already in use?)", file=sys.stderr)
        return 2
    with router:
        where = ", ".join(listen) or f"the endpoints of {config_file}"
        print(f"swarm router: {router.zid} listening on {where}", file=sys.stderr, flush=True)
        sig = signal.sigwait(signals)
    return 128 + int(sig)
