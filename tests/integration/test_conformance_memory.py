"""The transport conformance suite over the in-memory bus, bare and wrapped in a no-op ``FaultyTransport``,
and the fault checks over the in-memory bus."""

from __future__ import annotations

import pytest

from transport.base import Transport
from transport.fault import FaultPlan, FaultyTransport
from transport.memory import MemoryBus, MemoryTransport
from transport.testing import CHECKS, FAULT_CHECKS, Check


async def memory_pair() -> tuple[Transport, Transport]:
    bus = MemoryBus()
    return MemoryTransport(bus, "a"), MemoryTransport(bus, "b")


async def noop_faulty_pair() -> tuple[Transport, Transport]:
    bus = MemoryBus()
    return (
        FaultyTransport(MemoryTransport(bus, "a"), FaultPlan(), seed=1, receiver_rid=0),
        FaultyTransport(MemoryTransport(bus, "b"), FaultPlan(), seed=2, receiver_rid=1),
    )


@pytest.mark.asyncio
@pytest.mark.parametrize("check", list(CHECKS.values()), ids=list(CHECKS))
async def test_memory_transport_conforms(check: Check) -> None:
    await check(memory_pair)


@pytest.mark.asyncio
@pytest.mark.parametrize("check", list(CHECKS.values()), ids=list(CHECKS))
async def test_noop_faulty_transport_conforms(check: Check) -> None:
    await check(noop_faulty_pair)


@pytest.mark.asyncio
@pytest.mark.parametrize("check", list(FAULT_CHECKS.values()), ids=list(FAULT_CHECKS))
async def test_fault_layer_over_memory(check: Check) -> None:
    await check(memory_pair)
