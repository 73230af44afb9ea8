"""The studies of ``anymal-lqr perf-report``: they must see the problems of the fast path they report on."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from anymal_lqr.control.controller import ControllerConfig
from anymal_lqr.errors import ConfigError
from anymal_lqr.experiments import machine_speed
from anymal_lqr.experiments.performance import mpc_inputs_along_trot
from anymal_lqr.planning.footstep_mpc import FootstepMpc
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.sim.loop import SimulationConfig


def test_the_horizon_study_records_the_mpc_problems_of_a_compiled_trot() -> None:
    """The compiled footstep plan solves its MPC in C++, out of reach of the study's recorder; the study
    records through the Python walking plan (the compiled one's oracle) instead. Before that, a fast-path
    trot recorded no problem at all. Every recorded problem is one a fresh MPC solves."""
    base = SimulationConfig(duration_s=2.0, command=VelocityCommand(0.5, 0.0, 0.0),
                            controller=ControllerConfig().fast_path())
    inputs = mpc_inputs_along_trot(base, duration_s=1.5, warmup_s=0.5)
    assert len(inputs) > 20
    fresh = FootstepMpc(base.planner.mpc)
    for x in inputs:
        sol = fresh.solve(x.com_xy, x.vcom_xy, x.zmp_xy, x.remaining_swing_s, x.desired_velocity_xy, x.support_sign)
        assert sol.status_ok and np.all(np.isfinite(sol.zmp_plan_xy))


def test_the_machine_yardstick_does_its_fixed_work_and_refuses_no_repeats() -> None:
    """The yardstick's two pieces: the loop's sum against its closed form, the Schur form against its definition
    (Z T Z^T = M, Z orthogonal); and a median of at least one sample."""
    n = 1000
    assert machine_speed._python_loop() == (n - 1) * n * (2 * n - 1) // 6
    t, z = scipy.linalg.schur(machine_speed._SCHUR_MATRIX)
    np.testing.assert_allclose(z @ t @ z.T, machine_speed._SCHUR_MATRIX, atol=1e-12)
    np.testing.assert_allclose(z.T @ z, np.eye(12), atol=1e-12)
    speed = machine_speed.measure_machine_speed(repeats=5)
    assert math.isfinite(speed.python_loop_us) and speed.python_loop_us > 0.0
    assert math.isfinite(speed.schur_12x12_us) and speed.schur_12x12_us > 0.0
    with pytest.raises(ConfigError, match="repeats=0"):
        machine_speed.measure_machine_speed(repeats=0)


def test_the_horizon_study_refuses_an_empty_recording() -> None:
    """A trot that records no MPC problem (here: its warm-up outlasts it; once: a walking plan that solved its
    MPC out of the recorder's reach) stops perf-report with an error that says so, not a table of NaN."""
    base = SimulationConfig(duration_s=1.0, command=VelocityCommand(0.5, 0.0, 0.0),
                            controller=ControllerConfig().fast_path())
    with pytest.raises(ConfigError, match="recorded no MPC problem in 0.5 s after a 1 s warm-up"):
        mpc_inputs_along_trot(base, duration_s=0.5, warmup_s=1.0)
