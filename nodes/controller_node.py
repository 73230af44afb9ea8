"""controller: LQR in projected inverse dynamics + swing impedance + constraint QP
(anymal_lqr.controller.WholeBodyController) as a node.

Inputs of one cycle (same stamp): /joint_states, /odom, gait phase, swing references, base reference,
base acceleration. Outputs: the joint torque command (stamped with the state's time), the gain K, the
contact forces the constraint QP plans, and diagnostics (timing, QP and LQR failures, max planned friction
ratio).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

import msgs_schema
from anymal_lqr.controller import WholeBodyController
from anymal_lqr.model import RobotModel
from anymal_lqr.planner import LocomotionReference
from nodes import conversions as cv
from nodes.base import GraphNode

INPUTS = (
    msgs_schema.JOINT_STATES, msgs_schema.ODOM, msgs_schema.GAIT_PHASE, msgs_schema.SWING_REFERENCES,
    msgs_schema.BASE_REFERENCE, msgs_schema.BASE_ACCELERATION,
)


class ControllerNode(GraphNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("controller", **kwargs)
        self.robot = RobotModel()
        self.controller = WholeBodyController(self.params.controller, self.robot)
        self.qp_failures = 0
        self.max_friction_ratio = 0.0
        self._torque_pub = self.publisher(msgs_schema.JOINT_COMMAND)
        self._gain_pub = self.publisher(msgs_schema.LQR_GAIN)
        self._forces_pub = self.publisher(msgs_schema.CONTACT_FORCES)
        self.subscribe_cycle(INPUTS, self._control)

    def _control(self, msgs: dict[str, Any]) -> None:
        try:
            q, v = cv.pinocchio_from_msgs(self.robot, msgs[msgs_schema.JOINT_STATES], msgs[msgs_schema.ODOM])
            stamp_s, phase = cv.gait_phase_from_msg(msgs[msgs_schema.GAIT_PHASE])
            swing = cv.swing_from_msg(msgs[msgs_schema.SWING_REFERENCES])
            x_d, acc_d = cv.base_reference_from_msgs(msgs[msgs_schema.BASE_REFERENCE],
                                                     msgs[msgs_schema.BASE_ACCELERATION])
        except cv.MessageError as exc:
            self.get_logger().error(f"skipping cycle: {exc}")
            return
        missing = [leg.name for leg in phase.swing_legs if leg not in swing]
        if missing:
            self.get_logger().error(f"skipping cycle: no swing reference for swing legs {missing}")
            return
        stamp = msgs[msgs_schema.ODOM].header.stamp
        # The controller reads phase, X_d, feed-forward and swing references; the plan fields are not used.
        reference = LocomotionReference(phase, x_d, acc_d, swing, np.zeros((4, 3)), np.zeros((0, 2)), np.zeros(2), None)
        start = time.perf_counter()
        terms = self.controller.dynamics.compute(q, v, phase.stance)
        dynamics_done = time.perf_counter()
        out = self.controller.step(q, v, reference, terms)
        self.record_stages({
            "dynamics_us": (dynamics_done - start) * 1e6,
            "linearization_us": out.linearization_time_us,
            "riccati_us": out.lqr_time_us,
            "constraint_qp_us": out.qp.solve_time_us,
            "controller_us": (time.perf_counter() - dynamics_done) * 1e6,
        })
        self.qp_failures += int(not out.qp.ok)
        self.max_friction_ratio = max(self.max_friction_ratio, out.qp.max_friction_ratio)
        self._torque_pub.publish(cv.torque_to_msg(out.joint_torque, stamp))
        self._gain_pub.publish(cv.gain_to_msg(out.gain, stamp_s))
        self._forces_pub.publish(cv.contact_forces_to_msg(
            out.qp.contact_forces, phase.stance, self.params.controller.qp.friction_coefficient, stamp_s))

    def diagnostic_values(self) -> dict[str, float]:
        return {"qp_failures": float(self.qp_failures), "lqr_failures": float(self.controller.lqr_failures),
                "max_friction_ratio": self.max_friction_ratio}
