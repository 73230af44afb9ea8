"""trajectory_generator: swing splines and the base reference (anymal_lqr.planning.planner.ReferenceGenerator) as a
node.

Inputs of one cycle (same stamp): /joint_states, /odom, gait phase, command, footholds.
Output, stamped with the state's time: the whole-body reference /trajectory_generator/reference (base reference
X_d with its feed-forward acceleration, and the swing-foot references).
In realtime mode the plans may come less often than every cycle; the desired yaw then integrates the
commanded yaw rate over the simulated time since the previous plan. There a cycle is one plan (its three
messages) with the state the plan was made from: the node keeps the last ``PLAN_STATE_HISTORY`` states as
CDR bytes (``nodes.wire.sampling.TopicSampler``, raw: no dispatch and no deserialisation per 400 Hz message) and
reads the pair of the plan's stamp (``nodes.wire.cdr``). The outputs carry that stamp, whose gait phase they follow.
References computed from a newer state than the plan's but stamped with the plan's time were carried
forward twice by the controller's hold (``hold_reference``): in-process replays of that lag ran away in
speed (4 cycles: 0.68 m/s for a 0.5 command; 8 cycles: a fall).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

import msgs_schema
from anymal_lqr.errors import ConfigError
from anymal_lqr.model import Numerics, RobotModel
from anymal_lqr.planning.planner import FootstepPlan, ReferenceGenerator, support_centre
from anymal_lqr.projected_dynamics import ProjectedDynamics
from nodes.shells.base import GraphNode
from nodes.wire import conversions as cv
from nodes.wire import plan_messages as pm
from nodes.wire.sampling import cycle_key

STATE_INPUTS = (msgs_schema.JOINT_STATES, msgs_schema.ODOM)
PLAN_INPUTS = (msgs_schema.GAIT_PHASE, msgs_schema.MPC_COMMAND, msgs_schema.FOOTHOLDS)
"""In footstep_mpc's publishing order. The ZMP plan is not among them: the references need only its p0 and
ground height, the middle and mean height of the stance feet, whose positions are the footholds' stance rows
(``planner.support_centre``); a delivery fewer per cycle."""
INPUTS = STATE_INPUTS + PLAN_INPUTS
PLAN_STATE_HISTORY = 32
"""Realtime: states kept to find the one a plan was made from (80 ms at 400 Hz; the planner's p99 latency
here is some 25 ms)."""


class TrajectoryGeneratorNode(GraphNode):
    TRIGGER_RANK = 30  # in a container's trigger thread: after the plan it follows

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("trajectory_generator", **kwargs)
        self.robot = RobotModel()
        compiled = self.params.controller.numerics is Numerics.COMPILED
        self.generator = ReferenceGenerator(self.params.planner, self.robot, compiled=compiled)
        self.dynamics = ProjectedDynamics(self.robot, compiled=compiled)
        self.dt = self.params.planner.control_period_s
        self._reference_pub = self.publisher(msgs_schema.REFERENCE)
        self._last_s: float | None = None
        if self.mode == "lockstep":
            self.subscribe_cycle(INPUTS, self._generate)
        else:
            self._joints = self.sampler(msgs_schema.JOINT_STATES, PLAN_STATE_HISTORY, raw=True)
            self._odom = self.sampler(msgs_schema.ODOM, PLAN_STATE_HISTORY, raw=True)
            # footstep_mpc publishes the footholds last: they start the cycle, the other plan topics are taken.
            self.subscribe_sampled_cycle(msgs_schema.FOOTHOLDS, PLAN_INPUTS[:-1], self._on_plan)
            self.start_trigger_loop()

    def _on_plan(self, msgs: dict[str, Any]) -> bool | None:
        """Realtime: one plan, with the state it was made from (the pair of its stamp). False when that state is
        not here (``subscribe_sampled_cycle`` then handles the plan again if it is re-sent)."""
        key = cycle_key(msgs[msgs_schema.FOOTHOLDS])
        self._joints.take()
        self._odom.take()
        joints, odom = self._joints.with_key(key), self._odom.with_key(key)
        if joints is None or odom is None:
            kept = [cycle_key(m) * 1e-9 for m in self._odom.recent]
            span = f"{min(kept):.4f}..{max(kept):.4f} s" if kept else "none"
            self.reject("plan_state", f"the state of the plan stamped {key * 1e-9:.4f} s is not among the kept "
                                      f"ones ({span}): plan skipped")
            return False
        self.timed(lambda: self._generate({**msgs, msgs_schema.JOINT_STATES: joints, msgs_schema.ODOM: odom}))

    def _generate(self, msgs: dict[str, Any]) -> None:
        try:
            q, v = cv.pinocchio_from_state(self.robot, msgs[msgs_schema.JOINT_STATES], msgs[msgs_schema.ODOM])
            _, phase = pm.gait_phase_from_msg(msgs[msgs_schema.GAIT_PHASE])
            footholds = pm.footholds_from_msg(msgs[msgs_schema.FOOTHOLDS])
            command = cv.command_from_stamped(msgs[msgs_schema.MPC_COMMAND])
            support = support_centre(footholds, phase.stance)
        except (cv.MessageError, ConfigError) as exc:
            self.reject("cycle_input", f"skipping cycle (no references for this stamp): {exc}")
            return
        # Lockstep: the state's stamp (= the plan's); realtime: the plan's (its gait phase).
        stamp = cv.header_stamp(msgs[msgs_schema.FOOTHOLDS])
        time_s = cv.time_from_msg(stamp)
        elapsed_s = None if self.mode == "lockstep" or self._last_s is None else time_s - self._last_s
        self._last_s = time_s
        self.skipped_states.note(cv.stamp_key(cv.header_stamp(msgs[msgs_schema.ODOM])))
        start = time.perf_counter()
        feet = self.dynamics.foot_positions(q)
        plan = FootstepPlan(phase, footholds, np.zeros((0, 2)), support.zmp_world, support.ground_height_m, command,
                            None)
        reference = self.generator.update(plan, q, v, feet, elapsed_s)
        self.record_stages({"references_us": (time.perf_counter() - start) * 1e6})
        self._reference_pub.publish(pm.reference_to_cdr(reference.base_state_desired,
                                                        reference.base_acceleration_desired,
                                                        reference.swing_references, stamp, self.dt))
