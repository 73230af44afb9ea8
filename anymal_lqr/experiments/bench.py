"""``anymal-lqr bench``: the control cycle's cost, reference path against fast path, in one run.

The robot trots in MuJoCo driven by the fast path. Every cycle, the same (time, state, command) is
also given to a second planner + controller built with the paper's reference numerics (central
differences at 1e-5, a fresh CARE); its torques are discarded. Both pipelines see identical inputs,
so their stage times are measured on the same states, interleaved (the order alternates every
cycle), and their outputs can be compared: the gain difference is reported next to the speed-up.
The state estimator's update is timed the same way, Python filter against the compiled one
(``numerics``), on the emulator's measurements and the scheduled stance of each cycle.
Absolute times on a shared 2-core machine are noisy; the ratios measured in the same run are the
headline figures. ``machine_speed`` times a fixed yardstick just before and after the run
(``anymal_lqr.experiments.machine_speed``), so that absolute times of two runs can be compared.
"""

from __future__ import annotations

import collections
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, replace
from typing import Any

import mujoco
import numpy as np
import pinocchio as pin
import proxsuite
import scipy

from anymal_lqr.control.cycle import STAGE_NAMES, ControlCycle, StageTimes, stage_percentiles
from anymal_lqr.errors import ConfigError
from anymal_lqr.estimation.state_estimator import EstimatorInput, StateEstimator
from anymal_lqr.experiments.machine_speed import machine_speed_entry, measure_machine_speed
from anymal_lqr.model import Numerics
from anymal_lqr.runtime import Percentiles
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig

# The whole 400 Hz cycle near the hardware limit, with K still recomputed every cycle.
TARGET_MEDIAN_US = 350.0
TARGET_P99_US = 800.0
TARGET_SPEEDUP = 10.0
TARGET_MPC_MEDIAN_US = 50.0


@dataclass(frozen=True)
class BenchConfig:
    """Attributes:
    simulation: the trot that is timed (its controller config is the fast path).
    warmup_s: cycles before this time are run but not timed (standing start, first steps).
    """

    simulation: SimulationConfig
    warmup_s: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.warmup_s) and 0.0 <= self.warmup_s < self.simulation.duration_s):
            raise ConfigError(
                f"warmup_s={self.warmup_s} must be >= 0 and below the duration {self.simulation.duration_s} s"
            )
        if self.simulation.controller.is_reference_path:
            raise ConfigError("the benchmark's controller must use the fast path (analytic, newton_kleinman)")


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    scale = float(np.max(np.abs(b)))
    return float(np.max(np.abs(a - b))) / scale if scale > 0.0 else float(np.max(np.abs(a - b)))


def _machine() -> dict[str, object]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pinocchio": pin.__version__,
        "proxsuite": getattr(proxsuite, "__version__", "unknown"),
        "mujoco": mujoco.__version__,
    }


def run_bench(config: BenchConfig, progress: bool = False) -> dict[str, Any]:
    """Run the benchmark and return its JSON-ready report (see the module docstring)."""
    sim = config.simulation
    speed_before = measure_machine_speed()
    loop = LocomotionLoop(sim)
    reference = ControlCycle(sim.planner, sim.controller.reference_path(), loop.robot)
    fast = loop.cycle_compute
    cycles = int(round(sim.duration_s / loop.dt))
    times: dict[str, list[StageTimes]] = {"reference": [], "fast": []}
    gain_error = torque_error = 0.0
    iterations: collections.Counter[int] = collections.Counter()
    estimators = {n: StateEstimator(replace(sim.estimator, numerics=n), loop.robot, loop.dt) for n in Numerics}
    estimator_s: dict[Numerics, list[float]] = {n: [] for n in Numerics}
    estimator_error = 0.0
    stance = np.ones(4, dtype=bool)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cycles, unit="cycle", desc="bench", leave=False)
    try:
        for _ in range(cycles):
            time_s = loop.next_time_s()
            pair = (fast, reference) if loop.cycle % 2 == 0 else (reference, fast)
            results = {id(c): c.run(time_s, loop.state, loop.command) for c in pair}
            fast_result, ref_result = results[id(fast)], results[id(reference)]
            measured = loop.emulator.measure()
            measurement = EstimatorInput(time_s, measured.imu, measured.joints, stance)
            update_s = {}
            for numerics in (tuple(Numerics) if loop.cycle % 2 == 0 else tuple(reversed(Numerics))):
                start = time.perf_counter()
                estimators[numerics].update(measurement)
                update_s[numerics] = time.perf_counter() - start
            stance = fast_result.reference.phase.stance
            record = loop.apply(time_s, fast_result)
            if bar is not None:
                bar.update(1)
            if time_s < config.warmup_s:
                continue
            for numerics, seconds in update_s.items():
                estimator_s[numerics].append(seconds)
            compiled, python = (estimators[n].filter for n in (Numerics.COMPILED, Numerics.PYTHON))
            if compiled is not None and python is not None:
                estimator_error = max(estimator_error, _relative(compiled.x, python.x), _relative(compiled.p, python.p))
            times["fast"].append(fast_result.times)
            times["reference"].append(ref_result.times)
            gain_error = max(gain_error, _relative(fast_result.output.gain, ref_result.output.gain))
            torque_error = max(
                torque_error, float(np.max(np.abs(fast_result.output.joint_torque - ref_result.output.joint_torque)))
            )
            iterations[fast.controller.lqr.last_iterations] += 1
            if record.state.base_position_world[2] < 0.25:
                raise ConfigError(f"the robot fell at t={time_s:.2f} s; the benchmark needs a steady trot")
    finally:
        if bar is not None:
            bar.close()
    speed_after = measure_machine_speed()
    stats = {path: stage_percentiles(samples) for path, samples in times.items()}
    ratio = {
        kind: {
            name: getattr(stats["reference"][name], kind) / getattr(stats["fast"][name], kind)
            if getattr(stats["fast"][name], kind) > 0.0 else math.nan
            for name in STAGE_NAMES
        }
        for kind in ("median", "p99")
    }
    total = stats["fast"]["total_us"]
    mpc = stats["fast"]["mpc_us"]
    speedup = ratio["median"]["total_us"]
    return {
        "machine": _machine(),
        "machine_speed": machine_speed_entry(speed_before, speed_after),
        "scenario": {
            "gait": sim.planner.gait.gait.value,
            "command": asdict(sim.command),
            "duration_s": sim.duration_s,
            "warmup_s": config.warmup_s,
            "timed_cycles": len(times["fast"]),
            "seed": sim.seed,
        },
        "headline": {
            "speedup_median": speedup,
            "speedup_p99": ratio["p99"]["total_us"],
            "fast_total_median_us": total.median,
            "fast_total_p99_us": total.p99,
            "reference_total_median_us": stats["reference"]["total_us"].median,
            "fast_mpc_median_us": mpc.median,
        },
        "targets": {
            f"fast total median <= {TARGET_MEDIAN_US:g} us": total.median <= TARGET_MEDIAN_US,
            f"fast total p99 <= {TARGET_P99_US:g} us": total.p99 <= TARGET_P99_US,
            f"speed-up >= {TARGET_SPEEDUP:g}x": speedup >= TARGET_SPEEDUP,
            f"MPC median <= {TARGET_MPC_MEDIAN_US:g} us": mpc.median <= TARGET_MPC_MEDIAN_US,
        },
        "equality": {
            "max_gain_relative_difference": gain_error,
            "max_joint_torque_difference_nm": torque_error,
        },
        "riccati": {
            "newton_kleinman_iterations": {str(k): v for k, v in sorted(iterations.items())},
            "care_fallbacks": fast.controller.lqr.fallbacks,
        },
        "stages_us": {path: {name: asdict(p) for name, p in s.items()} for path, s in stats.items()},
        "ratio_reference_over_fast": ratio,
        "estimator": {
            "update_us": {n.value: asdict(Percentiles.of([s * 1e6 for s in estimator_s[n]])) for n in Numerics},
            "ratio_python_over_compiled_median": float(np.median(estimator_s[Numerics.PYTHON])
                                                       / np.median(estimator_s[Numerics.COMPILED])),
            "max_relative_difference": estimator_error,
        },
    }

