"""The transport conformance suite over two real Zenoh sessions on loopback (explicit endpoints, multicast
scouting off), plus the Zenoh-specific parts: settings, config, router mode."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from swarm_agents.runtime.launcher import free_port
from transport import keyexpr as kx
from transport.base import QoS, Transport
from transport.testing import CHECKS, FAULT_CHECKS, Check, await_route, receive
from transport.zenoh_transport import ZenohSettings, ZenohTransport, open_router

pytestmark = pytest.mark.system



def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


async def zenoh_pair() -> tuple[Transport, Transport]:
    port_a, port_b = free_port(), free_port()
    a = await ZenohTransport.open(ZenohSettings(listen=(endpoint(port_a),), lease_ms=1000))
    b = await ZenohTransport.open(ZenohSettings(listen=(endpoint(port_b),), connect=(endpoint(port_a),), lease_ms=1000))
    connected = await a.wait_for_peers(1, 10.0) and await b.wait_for_peers(1, 10.0)
    if not connected:
        await asyncio.gather(a.close(), b.close())
        raise AssertionError("the two Zenoh sessions did not connect within 10 s")
    return a, b


@pytest.mark.asyncio
@pytest.mark.parametrize("check", list(CHECKS.values()), ids=list(CHECKS))
async def test_zenoh_transport_conforms(check: Check) -> None:
    await check(zenoh_pair)


@pytest.mark.asyncio
@pytest.mark.parametrize("name", ["fault_drop_fraction", "fault_partition"])
async def test_fault_layer_over_zenoh(name: str) -> None:
    await FAULT_CHECKS[name](zenoh_pair)


def test_settings_config_entries() -> None:
    settings = ZenohSettings(
        mode="client",
        connect=("tcp/127.0.0.1:7447",),
        lease_ms=1000,
        connect_timeout_ms=-1,
        namespace="swarm/run-1",
        timestamping=True,
    )
    assert settings.config_entries() == {
        "mode": "client",
        "scouting/multicast/enabled": False,
        "connect/endpoints": ["tcp/127.0.0.1:7447"],
        "transport/link/tx/lease": 1000,
        "connect/timeout_ms": -1,
        "namespace": "swarm/run-1",
        "timestamping/enabled": True,
    }
    config = settings.to_config()
    assert config.get_json("mode") == '"client"'
    assert config.get_json("scouting/multicast/enabled") == "false"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mode": "broker"},
        {"listen": ("127.0.0.1:7447",)},
        {"lease_ms": 0},
        {"connect_timeout_ms": -2},
        {"namespace": "a//b"},
    ],
)
def test_settings_reject_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        ZenohSettings(**kwargs)  # type: ignore[arg-type]


DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"


@pytest.mark.parametrize("name", ["peer", "router", "client"])
def test_example_configs_load_with_multicast_off(name: str) -> None:
    config = ZenohSettings(mode=name, config_file=str(DEPLOY / f"{name}.json5")).to_config()  # type: ignore[arg-type]
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("mode") == f'"{name}"'
    endpoints = config.get_json("connect/endpoints" if name == "client" else "listen/endpoints")
    assert "127.0.0.1" in endpoints


@pytest.mark.asyncio
async def test_two_clients_talk_through_a_python_router() -> None:
    port = free_port()
    with open_router(ZenohSettings(listen=(endpoint(port),), lease_ms=1000)) as router:
        settings = ZenohSettings(mode="client", connect=(endpoint(port),), lease_ms=1000)
        a = await ZenohTransport.open(settings)
        b = await ZenohTransport.open(settings)
        try:
            assert await a.wait_for_peers(1, 10.0) and await b.wait_for_peers(1, 10.0)
            ns = kx.fresh_namespace()
            sub = await b.subscribe(kx.all_cmds(ns))
            await await_route(a, kx.cmd(ns, 1), sub)
            await a.publish(kx.cmd(ns, 1), b"via router", QoS.PROTOCOL)
            assert (await receive(sub)).payload == b"via router"
            assert len(router.connected_ids()) == 2
        finally:
            await asyncio.gather(a.close(), b.close())
