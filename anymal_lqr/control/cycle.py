"""One 400 Hz control cycle (planner + controller) with the wall time of each stage.

This is the computation that must fit the paper's 2.5 ms cycle (Fig. 2): footstep MPC (Sec. II.A),
footholds and references (Eq. (10), Eq. (2), splines), the projected dynamics (Eqs. (11)-(14)),
the linearisation (Eqs. (17)-(21)), the Riccati solve (Eq. (22)) and the constraint QP. The
in-process loop, the benchmark and (stage by stage) the ROS nodes time it the same way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields

from anymal_lqr.control.controller import ControllerConfig, ControllerOutput, WholeBodyController
from anymal_lqr.model import Numerics, RobotModel, RobotState
from anymal_lqr.planning.planner import LocomotionPlanner, LocomotionReference, PlannerConfig, VelocityCommand
from anymal_lqr.runtime import Percentiles


@dataclass(frozen=True)
class StageTimes:
    """Wall time of each stage of one control cycle [us] (``time.perf_counter``).

    Attributes:
        footstep_plan_us: gait phase, CoM state, MPC and Eq. (10) footholds (the footstep_mpc node).
        mpc_us: the two MPC QP solves alone (part of ``footstep_plan_us``).
        references_us: swing splines and base reference (the trajectory_generator node).
        dynamics_us: the projected-dynamics terms at the measured state.
        linearization_us: A, B of Eq. (18) (with the gravity-compensation torques they are taken at).
        riccati_us: K from A, B, Q, R.
        constraint_qp_us: the constraint-space QP (including its force map).
        controller_us: the whole controller step (contains the three stages above).
        total_us: the whole cycle: footstep plan + references + dynamics + controller.
    """

    footstep_plan_us: float
    mpc_us: float
    references_us: float
    dynamics_us: float
    linearization_us: float
    riccati_us: float
    constraint_qp_us: float
    controller_us: float
    total_us: float


STAGE_NAMES: tuple[str, ...] = tuple(f.name for f in fields(StageTimes))


def stage_percentiles(samples: list[StageTimes]) -> dict[str, Percentiles]:
    """Median, p99 and max of every stage over ``samples``."""
    return {name: Percentiles.of([getattr(s, name) for s in samples]) for name in STAGE_NAMES}


@dataclass(frozen=True)
class CycleOutput:
    reference: LocomotionReference
    output: ControllerOutput
    times: StageTimes


class ControlCycle:
    """Planner + controller for one cycle: the work of the footstep_mpc, trajectory_generator and
    controller nodes, in-process."""

    def __init__(self, planner: PlannerConfig, controller: ControllerConfig, robot: RobotModel) -> None:
        self.robot = robot
        # The planner's MPC follows the controller's numerics: the reference path is Python throughout.
        self.planner = LocomotionPlanner(planner, robot, compiled=controller.numerics is Numerics.COMPILED)
        self.controller = WholeBodyController(controller, robot)

    def run(self, time_s: float, state: RobotState, command: VelocityCommand) -> CycleOutput:
        clock = time.perf_counter
        t0 = clock()
        q, v = self.robot.to_pinocchio(state)
        footsteps = self.planner.footsteps
        phase = footsteps.phase(time_s)
        t1 = clock()
        terms = self.controller.dynamics.compute(q, v, phase.stance)
        t2 = clock()
        plan = footsteps.plan(time_s, q, v, terms.foot_positions, command)
        t3 = clock()
        reference = self.planner.references.update(plan, q, v, terms.foot_positions)
        t4 = clock()
        output = self.controller.step(q, v, reference, terms)
        t5 = clock()
        times = StageTimes(
            footstep_plan_us=((t1 - t0) + (t3 - t2)) * 1e6,
            mpc_us=plan.mpc.solve_time_us if plan.mpc is not None else 0.0,
            references_us=(t4 - t3) * 1e6,
            dynamics_us=(t2 - t1) * 1e6,
            linearization_us=output.linearization_time_us,
            riccati_us=output.lqr_time_us,
            constraint_qp_us=output.qp.solve_time_us,
            controller_us=(t5 - t4) * 1e6,
            total_us=(t5 - t0) * 1e6,
        )
        return CycleOutput(reference, output, times)

