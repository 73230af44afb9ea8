"""A fixed yardstick of this machine's speed, timed beside a benchmark.

Absolute times on a shared machine drift within the hour: the emulator's step, the same work in every
realtime run, took 0.48-0.83 ms of CPU across one day's runs, and ``anymal-lqr bench``'s fast cycle
687-1126 us. Two fixed pieces of work, timed just before and just after a benchmark, say how fast the
machine was while it ran, so that the absolute times of two reports can be compared (scale by the
yardstick's ratio) and a drift during the run shows:

* a pure-Python loop: the interpreter, which the node shells and the controller's glue run on;
* SciPy's real Schur form of a fixed 12 x 12 matrix: LAPACK at the size of the LQR (Eq. (22)).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from anymal_lqr.errors import ConfigError

_SCHUR_MATRIX = np.random.default_rng(0).normal(size=(12, 12))


@dataclass(frozen=True)
class MachineSpeed:
    """Median wall times of the two fixed pieces of work [us] (lower: a faster machine)."""

    python_loop_us: float
    """``sum(i * i for i in range(1000))``."""
    schur_12x12_us: float
    """``scipy.linalg.schur`` of a fixed 12 x 12 matrix (seed 0)."""


def _python_loop() -> int:
    return sum(i * i for i in range(1000))


def _schur() -> None:
    scipy.linalg.schur(_SCHUR_MATRIX)


def _median_us(work: Callable[[], object], repeats: int) -> float:
    times = np.empty(repeats)
    for k in range(repeats):
        start = time.perf_counter()
        work()
        times[k] = time.perf_counter() - start
    return float(np.median(times)) * 1e6


def measure_machine_speed(repeats: int = 300) -> MachineSpeed:
    """Time each piece ``repeats`` times (after one untimed call) and return the medians; about 30 ms in all."""
    if repeats < 1:
        raise ConfigError(f"repeats={repeats} must be >= 1")
    _python_loop()
    _schur()
    return MachineSpeed(_median_us(_python_loop, repeats), _median_us(_schur, repeats))
