"""The last N timings of a node (cycle wall and CPU times, stage times, reference ages) for its diagnostics."""

from __future__ import annotations

import numpy as np


class RecentSamples:
    """A ring buffer of the newest ``capacity`` floats, preallocated: ``append`` writes one element and the
    percentiles read a view of the buffer (no conversion of a deque of Python floats per diagnostics message)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity={capacity} must be >= 1")
        self._data = np.empty(capacity)
        self._count = 0

    def append(self, value: float) -> None:
        self._data[self._count % self._data.size] = value
        self._count += 1

    def __len__(self) -> int:
        return min(self._count, self._data.size)

    def values(self) -> np.ndarray:
        """The kept samples (in no particular order: the percentiles do not need it)."""
        return self._data[:len(self)]

    def percentiles(self, *q: float) -> tuple[float, ...]:
        """The ``q`` percentiles of the kept samples (NaN each while there are none)."""
        if not len(self):
            return tuple(float("nan") for _ in q)
        return tuple(float(v) for v in np.percentile(self.values(), q))

    def max(self) -> float:
        return float(np.max(self.values())) if len(self) else float("nan")
