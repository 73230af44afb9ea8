"""A fixed yardstick of this machine's speed, timed beside a benchmark.

Absolute times on a shared machine drift from hour to hour. Two fixed pieces of work, timed just before
and just after a benchmark or a graph run, say how fast the machine was then, so that the absolute times
of two reports can be compared (scale by the yardstick's ratio) and a drift during the run shows:

* a pure-Python loop: the interpreter, which the node shells and the controller's glue run on;
* SciPy's real Schur form of a fixed 12 x 12 matrix: LAPACK at the size of the LQR (Eq. (22)).

Reports carry it as ``machine_speed``: ``{"before": {...}, "after": {...}}``, each with the fields of
``MachineSpeed`` (``machine_speed_entry``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import numpy as np
import scipy.linalg

from anymal_lqr.errors import ConfigError
from anymal_lqr.runtime import Percentiles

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


def _wall_us(work: Callable[[], object]) -> float:
    start = time.perf_counter()
    work()
    return (time.perf_counter() - start) * 1e6


def measure_machine_speed(repeats: int = 300) -> MachineSpeed:
    """Time each piece ``repeats`` times (after one untimed call) and return the medians; about 30 ms in all."""
    if repeats < 1:
        raise ConfigError(f"repeats={repeats} must be >= 1")
    _python_loop()
    _schur()
    return MachineSpeed(Percentiles.of([_wall_us(_python_loop) for _ in range(repeats)]).median,
                        Percentiles.of([_wall_us(_schur) for _ in range(repeats)]).median)


def machine_speed_entry(before: MachineSpeed, after: MachineSpeed) -> dict[str, dict[str, float]]:
    """A report's ``machine_speed``."""
    return {"before": asdict(before), "after": asdict(after)}


def speed_cells(entry: dict[str, dict[str, float]] | None) -> list[str]:
    """A report's ``machine_speed`` as one "before / after" text [us] per ``MachineSpeed`` field, in field order
    ("-" each for a report written before it existed)."""
    names = [f.name for f in fields(MachineSpeed)]
    if entry is None:
        return ["-"] * len(names)
    return [f"{entry['before'][n]:.0f} / {entry['after'][n]:.0f}" for n in names]
