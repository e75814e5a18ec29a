"""The secured Zenoh configurations of deploy/zenoh/ do what their README says, on loopback.

User/password + ACL (``router-acl.json5`` as a Python router, with a generated dictionary file): a session
without credentials, or with a wrong password, cannot open as a client, and a peer without credentials never
gets a link, so nothing it publishes reaches the run; robot1 publishes its own command but its put on robot2's
command key, its forged observation, its forged radio model (``sim/radio``, which the agent hosts' channel
follows) and robot2's liveliness token are not delivered; the sim cannot publish a robot's command; valid sim
and robot credentials carry the radio model, observations and commands both ways. ``swarm router
--config`` loads the same files. TLS (``router-tls.json5`` / ``client-tls.json5`` with certificates from
``make-test-certs.sh``): a client with the root CA connects and delivers, one without it is refused.

"Not delivered" is shown without waiting for a timeout: the denied message is published first, then an
allowed one on the same session and QoS, and the allowed one is awaited; messages of one session arrive in
order, so a denied message that had been forwarded would have arrived first.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import signal
import subprocess
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

import pytest

from swarm_agents.runtime.launcher import free_port
from transport import keyexpr
from transport.base import LivelinessSubscription, Subscription, TransportError
from transport.zenoh_transport import ZenohRouter, ZenohSettings, ZenohTransport, open_router

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy" / "zenoh"
NS = "swarm/secure"  # the namespace router-acl.json5 is written for
USERS = {"sim": "sim-secret", "dashboard": "dash-secret", **{f"robot{i}": f"robot{i}-secret" for i in range(8)}}
WAIT_S = 10.0



def deploy_copy(name: str, out: Path, replace: dict[str, str]) -> str:
    """``deploy/zenoh/<name>`` with some of its strings replaced (paths, credentials), written to ``out``."""
    text = (DEPLOY / name).read_text()
    for old, new in replace.items():
        assert old in text, f"{name} no longer contains {old!r}: update this test with the file"
        text = text.replace(old, new)
    out.write_text(text)
    return str(out)


@pytest.fixture
def acl_files(tmp_path: Path) -> dict[str, str]:
    """The secured router's config and a client config per identity, with a generated dictionary file."""
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{user}:{password}\n" for user, password in USERS.items()))
    users.chmod(0o600)
    files = {"router": deploy_copy("router-acl.json5", tmp_path / "router.json5",
                                   {'"deploy/zenoh/users.txt"': f'"{users}"'})}
    for user, password in {**USERS, "intruder": "guess"}.items():
        files[user] = deploy_copy("client-usrpwd.json5", tmp_path / f"client-{user}.json5",
                                  {'user: "robot1"': f'user: "{user}"',
                                   'password: "change-me-robot1"': f'password: "{password}"'})
    return files


def client(endpoint: str, config_file: str | None = None, peer: bool = False) -> ZenohSettings:
    """A client (or peer) session of ``endpoint`` that gives up within a second when the router refuses it
    (the deploy files' clients wait forever)."""
    return ZenohSettings(mode="peer" if peer else "client", connect=(endpoint,), config_file=config_file,
                         connect_timeout_ms=1000, open_timeout_s=WAIT_S)


@asynccontextmanager
async def sessions(*settings: ZenohSettings) -> AsyncIterator[list[ZenohTransport]]:
    opened: list[ZenohTransport] = []
    try:
        for s in settings:
            opened.append(await ZenohTransport.open(s))
        yield opened
    finally:
        await asyncio.gather(*(t.close() for t in opened))


@asynccontextmanager
async def router(config_file: str, endpoint: str) -> AsyncIterator[ZenohRouter]:
    r = open_router(ZenohSettings(config_file=config_file, listen=(endpoint,)))
    try:
        yield r
    finally:
        r.close()


async def next_payload(sub: Subscription) -> tuple[str, bytes]:
    sample = await asyncio.wait_for(sub.get(), WAIT_S)
    return sample.key, sample.payload


def drained(sub: Subscription) -> list[tuple[str, bytes]]:
    """What is already in the inbox (nothing is awaited)."""
    out = []
    while (sample := sub.get_nowait()) is not None:
        out.append((sample.key, sample.payload))
    return out


async def await_routes(pub: ZenohTransport, key: str, *subs: Subscription) -> None:
    """Publish on ``key`` until every one of ``subs`` receives it (the routes exist), then flush: publish a
    marker and take everything up to it from each (one publisher's samples arrive in order), so that each of
    ``subs`` is empty afterwards."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + WAIT_S
    waiting = list(subs)
    while waiting:
        await pub.publish(key, b"ping")
        try:
            await asyncio.wait_for(waiting[0].get(), 0.1)
            waiting.pop(0)
        except TimeoutError:
            assert loop.time() < deadline, f"{key} never arrived"
    await pub.publish(key, b"flush")
    for sub in subs:
        while await next_payload(sub) != (key, b"flush"):
            pass
        assert drained(sub) == []


# ---------------------------------------------------------------------------------------------- user/password + ACL


@pytest.mark.asyncio
async def test_without_credentials_nothing_gets_into_the_secured_run(acl_files: dict[str, str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with router(acl_files["router"], endpoint) as r:
        for settings in (client(endpoint), client(endpoint, acl_files["intruder"])):
            with pytest.raises(TransportError):
                await ZenohTransport.open(settings)
        async with sessions(client(endpoint, acl_files["sim"]), client(endpoint, acl_files["robot1"]),
                            client(endpoint, peer=True)) as (sim, robot1, stranger):
            cmds = await sim.subscribe(keyexpr.all_cmds(NS))
            await await_routes(robot1, keyexpr.cmd(NS, 1), cmds)
            for rid in (1, 2):  # a peer opens without a router; it never gets a link to the run
                await stranger.publish(keyexpr.cmd(NS, rid), b"forged")
            await robot1.publish(keyexpr.cmd(NS, 1), b"after the forgery")
            assert await next_payload(cmds) == (keyexpr.cmd(NS, 1), b"after the forgery")
            assert drained(cmds) == []
            assert stranger.peer_ids() == () and stranger.zid not in r.connected_ids()
            assert sorted(r.connected_ids()) == sorted([sim.zid, robot1.zid])


@pytest.mark.asyncio
async def test_a_robot_publishes_only_on_its_own_keys(acl_files: dict[str, str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with router(acl_files["router"], endpoint), sessions(
        client(endpoint, acl_files["sim"]), client(endpoint, acl_files["robot1"]), client(endpoint, acl_files["robot2"])
    ) as (sim, robot1, robot2):
        cmds = await sim.subscribe(keyexpr.all_cmds(NS))
        heard = await robot2.subscribe(keyexpr.everything(NS))  # one subscriber: one ordered stream
        await await_routes(robot1, keyexpr.cmd(NS, 1), cmds, heard)
        await await_routes(sim, keyexpr.obs(NS, 2), heard)

        for key in (keyexpr.cmd(NS, 2), keyexpr.beacon(NS, 2), keyexpr.obs(NS, 2), keyexpr.radio(NS),
                    keyexpr.ctl(NS, "stop"), keyexpr.telemetry_step(NS)):
            await robot1.publish(key, b"forged by robot1")
        await robot1.publish(keyexpr.cmd(NS, 1), b"own command")
        assert await next_payload(cmds) == (keyexpr.cmd(NS, 1), b"own command")
        assert await next_payload(heard) == (keyexpr.cmd(NS, 1), b"own command")
        assert drained(cmds) == [] and drained(heard) == []

        await sim.publish(keyexpr.cmd(NS, 2), b"the sim posing as robot2")
        await sim.publish(keyexpr.obs(NS, 2), b"observation")
        assert await next_payload(heard) == (keyexpr.obs(NS, 2), b"observation")
        assert drained(heard) == []


@pytest.mark.asyncio
async def test_a_robot_declares_only_its_own_liveliness_token(acl_files: dict[str, str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with router(acl_files["router"], endpoint), sessions(
        client(endpoint, acl_files["sim"]), client(endpoint, acl_files["robot1"])
    ) as (sim, robot1):
        alive: LivelinessSubscription = await sim.subscribe_liveliness(keyexpr.all_alive(NS), history=True)
        cmds = await sim.subscribe(keyexpr.all_cmds(NS))
        await await_routes(robot1, keyexpr.cmd(NS, 1), cmds)  # the sim's declarations reached the router
        await robot1.declare_token(keyexpr.alive(NS, 2))  # robot1 pretending robot2 is up
        await robot1.declare_token(keyexpr.alive(NS, 1))
        event = await asyncio.wait_for(alive.get(), WAIT_S)
        assert (event.key, event.alive) == (keyexpr.alive(NS, 1), True)
        assert len(alive) == 0


@pytest.mark.asyncio
async def test_valid_sim_and_robot_credentials_carry_a_step(acl_files: dict[str, str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with router(acl_files["router"], endpoint), sessions(
        client(endpoint, acl_files["sim"]), client(endpoint, acl_files["robot1"]),
        client(endpoint, acl_files["dashboard"])
    ) as (sim, robot1, dashboard):
        cmds = await sim.subscribe(keyexpr.all_cmds(NS))
        radio = await robot1.subscribe(keyexpr.radio(NS))
        obs = await robot1.subscribe(keyexpr.obs(NS, 1))
        telemetry = await dashboard.subscribe(keyexpr.all_telemetry(NS))
        await await_routes(sim, keyexpr.radio(NS), radio)
        await await_routes(sim, keyexpr.obs(NS, 1), obs)
        await await_routes(sim, keyexpr.telemetry_step(NS), telemetry)
        await await_routes(robot1, keyexpr.cmd(NS, 1), cmds)
        await sim.publish(keyexpr.radio(NS), b"radio k")
        assert await next_payload(radio) == (keyexpr.radio(NS), b"radio k")
        await sim.publish(keyexpr.obs(NS, 1), b"obs k")
        assert await next_payload(obs) == (keyexpr.obs(NS, 1), b"obs k")
        await robot1.publish(keyexpr.cmd(NS, 1), b"cmd k")
        assert await next_payload(cmds) == (keyexpr.cmd(NS, 1), b"cmd k")
        await sim.publish(keyexpr.telemetry_step(NS), b"telemetry k")
        assert await next_payload(telemetry) == (keyexpr.telemetry_step(NS), b"telemetry k")


@pytest.mark.asyncio
async def test_swarm_router_loads_the_secured_config(acl_files: dict[str, str], tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    argv = [sys.executable, "-m", "swarm_agents.cli", "router", "--lease-ms", "1000"]
    out = subprocess.run([*argv, "--config", str(bad)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "configuration" in out.stderr, out
    with open(tmp_path / "router.log", "wb") as log:
        proc = subprocess.Popen([*argv, "--config", acl_files["router"], "--listen", endpoint], cwd=ROOT,
                                stdout=log, stderr=subprocess.STDOUT)
    try:
        waiting = ZenohSettings(mode="client", connect=(endpoint,), config_file=acl_files["robot1"],
                                open_timeout_s=60.0)  # the file's connect timeout -1: waits for the router
        async with sessions(waiting):
            with pytest.raises(TransportError):
                await ZenohTransport.open(client(endpoint))
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 128 + signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_a_secured_run_completes_with_one_identity_per_process(acl_files: dict[str, str], tmp_path: Path) -> None:
    """The ACL allows everything the runtime does: router, sim and eight agents, each with its own
    credentials (``--config``), run small8 to the end, and the agents exit on the sim's stop."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    swarm = [sys.executable, "-m", "swarm_agents.cli"]
    common = ["--scenario", "small8", "--steps", "5", "--seed", "0", "--namespace", NS, "--mode", "client",
              "--connect", endpoint, "--connect-wait-s", "60"]
    procs: list[subprocess.Popen[bytes]] = []

    def start(name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        with open(tmp_path / f"{name}.log", "wb") as log:
            proc = subprocess.Popen([*swarm, *argv], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        procs.append(proc)
        return proc

    try:
        router_proc = start("router", ["router", "--config", acl_files["router"], "--listen", endpoint])
        agents = [start(f"robot{i}", ["agent", "--id", str(i), *common, "--config", acl_files[f"robot{i}"]])
                  for i in range(8)]
        sim = start("sim", ["sim", *common, "--config", acl_files["sim"], "--out", str(tmp_path / "run"),
                            "--quiet", "--wait-agents-s", "120"])
        assert sim.wait(180) == 0, (tmp_path / "sim.log").read_text()[-2000:]
        for i, agent in enumerate(agents):
            assert agent.wait(60) == 0, (tmp_path / f"robot{i}.log").read_text()[-2000:]
        router_proc.send_signal(signal.SIGTERM)
        assert router_proc.wait(20) == 128 + signal.SIGTERM
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["steps_completed"] == 5 and summary["missing_commands"] == 0
    assert summary["bad_messages_dropped"] == 0


# ---------------------------------------------------------------------------------------------- TLS


@pytest.fixture
def tls_files(tmp_path: Path) -> dict[str, str]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: make-test-certs.sh needs it to make the throwaway CA")
    certs = tmp_path / "certs"
    subprocess.run(["sh", str(DEPLOY / "make-test-certs.sh"), str(certs)], check=True, capture_output=True,
                   timeout=60)
    paths = {f'"deploy/zenoh/certs/{name}"': f'"{certs / name}"' for name in ("ca.pem", "server.pem",
                                                                              "server-key.pem")}
    return {
        "router": deploy_copy("router-tls.json5", tmp_path / "router-tls.json5", paths),
        "client": deploy_copy("client-tls.json5", tmp_path / "client-tls.json5",
                              {k: v for k, v in paths.items() if "ca.pem" in k}),
    }


@pytest.mark.asyncio
async def test_tls_client_with_the_root_ca_connects_and_one_without_is_refused(tls_files: dict[str, str]) -> None:
    port = free_port()
    async with router(tls_files["router"], f"tls/localhost:{port}"):
        endpoint = f"tls/localhost:{port}"
        async with sessions(client(endpoint, tls_files["client"]), client(endpoint, tls_files["client"])) as (a, b):
            sub = await b.subscribe(keyexpr.all_cmds(NS))
            await await_routes(a, keyexpr.cmd(NS, 1), sub)
            await a.publish(keyexpr.cmd(NS, 1), b"over tls")
            assert await next_payload(sub) == (keyexpr.cmd(NS, 1), b"over tls")
        with pytest.raises(TransportError):
            await ZenohTransport.open(client(endpoint))  # no root CA: the router's certificate is not trusted
        with pytest.raises(TransportError):
            await ZenohTransport.open(client(f"tcp/127.0.0.1:{port}"))  # plain TCP on the TLS port
