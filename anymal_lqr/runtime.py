"""Process-level settings for real-time use of the core, and the timing statistics every layer reports."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_limited = False


def limit_blas_threads() -> None:
    """Run BLAS single-threaded.

    Every matrix in the control cycle is at most 36 x 18; OpenBLAS's thread start-up then costs
    more than the work (measured: the 12-state Riccati solve takes ~6 ms with 2 threads and ~1 ms
    with one). Called once by the closed loop and by every node.
    """
    global _limited
    if not _limited:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1, user_api="blas")
        _limited = True


@dataclass(frozen=True)
class Percentiles:
    """Median, 99th percentile and maximum of a series of timings (NaN for an empty series)."""

    median: float
    p99: float
    max: float

    @classmethod
    def of(cls, values: list[float]) -> Percentiles:
        if not values:
            return cls(math.nan, math.nan, math.nan)
        arr = np.asarray(values)
        return cls(float(np.median(arr)), float(np.percentile(arr, 99)), float(np.max(arr)))
