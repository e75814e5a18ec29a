"""Counting and logging of dropped bad input from the network.

Every message that fails validation is counted per reason and logged once per (sender, reason), so a
hostile or broken peer cannot flood the log. Kept out: the validation itself (:mod:`codec`).
"""

from __future__ import annotations

import logging
from collections import Counter

log = logging.getLogger("transport.drop")


class DropLog:
    """Per-reason counters of dropped messages, with one log line per (sender, reason)."""

    def __init__(self, owner: str) -> None:
        self.owner = owner
        self.by_reason: Counter[str] = Counter()
        self._seen: set[tuple[str, str]] = set()

    def drop(self, key: str, reason: str, detail: str = "") -> None:
        self.by_reason[reason] += 1
        if (key, reason) not in self._seen:
            self._seen.add((key, reason))
            log.warning("%s: dropped message on %s: %s %s", self.owner, key, reason, detail)

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())
