"""The studies of ``anymal-lqr perf-report``: they must see the problems of the fast path they report on."""

from __future__ import annotations

import numpy as np

from anymal_lqr.control.controller import ControllerConfig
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
