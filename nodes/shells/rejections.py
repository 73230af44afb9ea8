"""Rejected inputs of a node: counted per kind, logged at most once a second per kind (``GraphNode.reject``)."""

from __future__ import annotations

import time
from collections.abc import Callable

REJECTION_LOG_PERIOD_S = 1.0
"""At most one log line per kind of rejected input per second of wall time (the rest are counted)."""


class RejectionLog:
    """Counts rejected inputs per kind and logs each kind at most every ``period_s`` (wall time).

    A suppressed line is counted and summarised in the next line of its kind. ``counts`` go to the
    node's /diagnostics as ``rejected_<kind>``.
    """

    def __init__(self, log: Callable[[str], None], period_s: float = REJECTION_LOG_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._log = log
        self._period_s = period_s
        self._clock = clock
        self._last_logged: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def reject(self, kind: str, text: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        now = self._clock()
        last = self._last_logged.get(kind)
        if last is not None and now - last < self._period_s:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return
        self._last_logged[kind] = now
        suppressed = self._suppressed.pop(kind, 0)
        more = f" ({suppressed} more since the last report)" if suppressed else ""
        self._log(f"rejected {kind} (total {self.counts[kind]}){more}: {text}")

    def diagnostic_values(self) -> dict[str, float]:
        return {f"rejected_{kind}": float(n) for kind, n in self.counts.items()}
