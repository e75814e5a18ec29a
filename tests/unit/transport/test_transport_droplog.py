"""DropLog: every drop counted per reason, one log line per (key, reason), bounded memory under key spraying."""

from __future__ import annotations

import logging

import pytest

from transport.droplog import DropLog, merge_counts


def test_counts_every_drop_per_reason_and_logs_each_key_and_reason_once(caplog: pytest.LogCaptureFixture) -> None:
    d = DropLog("t")
    with caplog.at_level(logging.WARNING, logger="transport.drop"):
        for _ in range(5):
            d.drop("ns/agent/1/tree", "not_msgpack", "x")
        d.drop("ns/agent/1/tree", "bad_version")
        d.drop("ns/agent/2/tree", "not_msgpack")
    assert d.counts() == {"bad_version": 1, "not_msgpack": 6}
    assert d.total == 7
    assert len(caplog.records) == 3 and d.remembered == 3 and d.unlogged == 0


def test_a_key_spraying_sender_cannot_grow_the_log_once_set(caplog: pytest.LogCaptureFixture) -> None:
    d = DropLog("t", max_keys=16)
    with caplog.at_level(logging.WARNING, logger="transport.drop"):
        for i in range(10_000):
            d.drop(f"ns/agent/{i}/beacon", "sender_mismatch")
            d.drop(f"ns/agent/{i}/x", "bad_key")
    assert d.remembered == 16  # the cap, not 20 000
    assert d.counts() == {"bad_key": 10_000, "sender_mismatch": 10_000}  # still counted, all of them
    assert d.unlogged == 20_000 - 16
    # the 16 remembered pairs plus one "logging of new keys stopped" line per reason
    assert len(caplog.records) == 16 + 2
    assert "counted, not logged" in caplog.records[-1].getMessage()
    d.drop("ns/agent/0/beacon", "sender_mismatch")  # a remembered pair stays log-once
    assert len(caplog.records) == 18


def test_max_keys_zero_logs_one_line_per_reason_and_negative_is_refused() -> None:
    d = DropLog("t", max_keys=0)
    d.drop("k", "too_large")
    d.drop("k", "too_large")
    assert d.remembered == 0 and d.total == 2 and d.unlogged == 2
    with pytest.raises(ValueError, match="max_keys"):
        DropLog("t", max_keys=-1)


def test_merge_counts_sums_sorts_and_leaves_out_zeros() -> None:
    assert merge_counts({"b": 1, "a": 2}, {"b": 3, "z": 0}, {}) == {"a": 2, "b": 4}
    assert list(merge_counts({"b": 1}, {"a": 1})) == ["a", "b"]
