"""Counting and logging of dropped bad input from the network.

Every message that fails validation is counted per reason and logged once per (key, reason), so a hostile or
broken peer cannot flood the log. Memory is bounded too: at most ``max_keys`` distinct (key, reason) pairs are
remembered for log-once (a sender spraying fresh keys would otherwise grow the set without bound); past the
cap, drops are still counted but a new pair is not logged, and one line per reason says that logging of new
keys stopped. The reasons are the validation's own codes (a fixed, small set), so ``by_reason`` is bounded.
Kept out: the validation itself (:mod:`codec`).
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Final

log = logging.getLogger("transport.drop")

DEFAULT_MAX_KEYS: Final = 1024
"""Distinct (key, reason) pairs a ``DropLog`` remembers for log-once."""


class DropLog:
    """Per-reason counters of dropped messages, with one log line per (key, reason) for the first
    ``max_keys`` pairs."""

    def __init__(self, owner: str, max_keys: int = DEFAULT_MAX_KEYS) -> None:
        if max_keys < 0:
            raise ValueError(f"max_keys must be >= 0, got {max_keys}")
        self.owner = owner
        self.max_keys = max_keys
        self.by_reason: Counter[str] = Counter()
        self.unlogged = 0
        """Drops of a new (key, reason) pair that went unlogged because the pair set was full."""
        self._seen: set[tuple[str, str]] = set()
        self._capped: set[str] = set()

    def drop(self, key: str, reason: str, detail: str = "") -> None:
        """Count one dropped message on ``key`` for ``reason``; log it if the pair is new (and fits)."""
        self.by_reason[reason] += 1
        pair = (key, reason)
        if pair in self._seen:
            return
        if len(self._seen) < self.max_keys:
            self._seen.add(pair)
            log.warning("%s: dropped message on %s: %s %s", self.owner, key, reason, detail)
            return
        self.unlogged += 1
        if reason not in self._capped:
            self._capped.add(reason)
            log.warning("%s: dropped message on %s: %s %s (%d distinct keys logged: new keys are counted, not "
                        "logged)", self.owner, key, reason, detail, self.max_keys)

    @property
    def remembered(self) -> int:
        """How many (key, reason) pairs are remembered for log-once (at most ``max_keys``)."""
        return len(self._seen)

    @property
    def total(self) -> int:
        """Every drop counted so far."""
        return sum(self.by_reason.values())

    def counts(self) -> dict[str, int]:
        """``{reason: count}`` of the reasons seen, sorted by reason."""
        return {r: int(self.by_reason[r]) for r in sorted(self.by_reason)}


def merge_counts(*parts: dict[str, int]) -> dict[str, int]:
    """Sum ``{reason: count}`` maps (sorted by reason, zero counts left out)."""
    total: Counter[str] = Counter()
    for part in parts:
        total.update({k: int(v) for k, v in part.items()})
    return {r: total[r] for r in sorted(total) if total[r]}
