"""``swarm bench wire`` measures the same payloads the runtime sends, and leaves the fast paths switched on."""

from __future__ import annotations

import transport.messages as messages
from swarm_agents.runtime.bench_wire import _samples, bench_wire


def test_the_table_has_one_row_per_hot_message_with_its_payload_size() -> None:
    table = bench_wire(batch=3, repeats=1).splitlines()
    assert messages._fast_paths  # switched back on after timing the full checks
    rows = [r.split(" | ") for r in table[2:]]
    sizes = {name: len(encode()) for name, (encode, _, _) in _samples().items()}
    assert [r[0].lstrip("| ") for r in rows] == list(sizes)
    assert [int(r[1]) for r in rows] == list(sizes.values())
    assert all(float(r[4]) > 0 and float(r[2]) > 0 for r in rows)
