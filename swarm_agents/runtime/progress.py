"""Progress of long runs on stderr (rich when it is a terminal, one line per 10 % otherwise)."""

from __future__ import annotations

import sys
import time
from typing import Any


class Progress:
    """``update(record)`` once per finished step; ``close()`` at the end."""

    def __init__(self, total: int, label: str, enabled: bool = True) -> None:
        self.total = total
        self.label = label
        self.enabled = enabled
        self.done = 0
        self.t0 = time.perf_counter()
        self._next_pct = 10
        self._rich: Any = None
        if enabled and sys.stderr.isatty():
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn
            from rich.progress import Progress as RichProgress

            self._rich = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                      TextColumn("{task.fields[info]}"), TimeRemainingColumn(), transient=True)
            self._rich.start()
            self._task = self._rich.add_task(label, total=total, info="")

    def update(self, record: Any) -> None:
        self.done += 1
        if not self.enabled:
            return
        m = getattr(record, "metrics", None)
        info = "" if m is None else f"margin {m.safety_margin:+.3f} lambda2 {m.lambda2:.3f}"
        if self._rich is not None:
            self._rich.update(self._task, advance=1, info=info)
            return
        pct = 100 * self.done // max(1, self.total)
        if pct >= self._next_pct or self.done == self.total:
            self._next_pct = pct + 10
            rate = self.done / max(1e-9, time.perf_counter() - self.t0)
            print(f"{self.label}: step {self.done}/{self.total} ({rate:.1f} steps/s) {info}", file=sys.stderr,
                  flush=True)

    def close(self) -> None:
        if self._rich is not None:
            self._rich.stop()
            self._rich = None
