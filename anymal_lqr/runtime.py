"""Process-level settings for real-time use of the core, and the timing statistics every layer reports."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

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


def json_safe(value: Any) -> Any:
    """``value`` with every NaN and inf float replaced by None, so that it dumps as strict JSON (RFC 8259 has no
    NaN or Infinity; jq and most parsers outside Python refuse them). Dicts, lists and tuples are walked;
    NumPy arrays and scalars become lists and Python numbers first."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def strict_json(value: Any, indent: int | None = 2) -> str:
    """``json.dumps`` of ``json_safe(value)``: the one writer of every JSON report and summary we print or save."""
    return json.dumps(json_safe(value), indent=indent, allow_nan=False)
