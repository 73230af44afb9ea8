"""controller: LQR in projected inverse dynamics + swing impedance + constraint QP
(anymal_lqr.controller.WholeBodyController) as a node.

Inputs of one cycle (same stamp): /joint_states, /odom, gait phase, swing references, base reference,
base acceleration. Outputs: the joint torque command (stamped with the state's time), the gain K and
diagnostics (timing, QP and LQR failures, max planned friction ratio).

* lockstep: one control step per cycle, once the state and all four references of that stamp are in.
* realtime: one control step per new state, with the newest complete set of references carried
  forward to the state's time (``anymal_lqr.planner.hold_reference``); the planner stages may run
  slower and later than the controller. Their age is in diagnostics (``reference_age_ms_*``).
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

import msgs_schema
from anymal_lqr.controller import WholeBodyController
from anymal_lqr.model import RobotModel
from anymal_lqr.planner import LocomotionReference, hold_reference
from nodes import conversions as cv
from nodes.base import RECENT_SAMPLES, GraphNode

STATE_INPUTS = (msgs_schema.JOINT_STATES, msgs_schema.ODOM)
REFERENCE_INPUTS = (
    msgs_schema.GAIT_PHASE, msgs_schema.SWING_REFERENCES, msgs_schema.BASE_REFERENCE, msgs_schema.BASE_ACCELERATION,
)
INPUTS = STATE_INPUTS + REFERENCE_INPUTS


class ControllerNode(GraphNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("controller", **kwargs)
        self.robot = RobotModel()
        self.controller = WholeBodyController(self.params.controller, self.robot)
        self.qp_failures = 0
        self.max_friction_ratio = 0.0
        self._torque_pub = self.publisher(msgs_schema.JOINT_COMMAND)
        self._gain_pub = self.publisher(msgs_schema.LQR_GAIN)
        self.reference_ages_ms: deque[float] = deque(maxlen=RECENT_SAMPLES)
        self.cycles_without_reference = 0
        self._latest: tuple[float, LocomotionReference] | None = None
        self._waiting_state: tuple[np.ndarray, np.ndarray, Any] | None = None
        """Realtime: a state that came before any reference (start-up); controlled once one arrives."""
        if self.mode == "lockstep":
            self.subscribe_cycle(INPUTS, self._control_cycle)
        else:
            self.subscribe_cycle(REFERENCE_INPUTS, self._store_reference, timed=False)
            self.subscribe_cycle(STATE_INPUTS, self._control_newest)

    def _reference(self, msgs: dict[str, Any]) -> tuple[float, LocomotionReference] | None:
        """(stamp_s, reference) from the four reference messages of one stamp, None if they are invalid."""
        try:
            stamp_s, phase = cv.gait_phase_from_msg(msgs[msgs_schema.GAIT_PHASE])
            swing = cv.swing_from_msg(msgs[msgs_schema.SWING_REFERENCES])
            x_d, acc_d = cv.base_reference_from_msgs(msgs[msgs_schema.BASE_REFERENCE],
                                                     msgs[msgs_schema.BASE_ACCELERATION])
        except cv.MessageError as exc:
            self.reject("reference", f"skipping references: {exc}")
            return None
        missing = [leg.name for leg in phase.swing_legs if leg not in swing]
        if missing:
            self.reject("reference", f"skipping references: no swing reference for swing legs {missing}")
            return None
        # The controller reads phase, X_d, feed-forward and swing references; the plan fields are not used.
        return stamp_s, LocomotionReference(phase, x_d, acc_d, swing, np.zeros((4, 3)), np.zeros((0, 2)),
                                            np.zeros(2), None)

    def _state(self, msgs: dict[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
        try:
            return cv.pinocchio_from_msgs(self.robot, msgs[msgs_schema.JOINT_STATES], msgs[msgs_schema.ODOM])
        except cv.MessageError as exc:
            self.reject("state", f"skipping cycle (no command for this state): {exc}")
            return None

    def _control_cycle(self, msgs: dict[str, Any]) -> None:
        """Lockstep: state and references of the same stamp."""
        state, reference = self._state(msgs), self._reference(msgs)
        if state is not None and reference is not None:
            self._control(*state, reference[1], msgs[msgs_schema.ODOM].header.stamp)

    def _store_reference(self, msgs: dict[str, Any]) -> None:
        reference = self._reference(msgs)
        if reference is None:
            return
        self._latest = reference
        if self._waiting_state is not None:
            q, v, stamp = self._waiting_state
            self._waiting_state = None
            self.timed(lambda: self._control_held(q, v, stamp))

    def _control_newest(self, msgs: dict[str, Any]) -> None:
        """Realtime: the newest state with the newest references, carried forward to the state's time."""
        state = self._state(msgs)
        if state is None:
            return
        stamp = msgs[msgs_schema.ODOM].header.stamp
        if self._latest is None:
            self.cycles_without_reference += 1
            self._waiting_state = (*state, stamp)
            return
        self._control_held(*state, stamp)

    def _control_held(self, q: np.ndarray, v: np.ndarray, stamp: Any) -> None:
        assert self._latest is not None
        reference_s, reference = self._latest
        age_s = max(0.0, cv.time_from_msg(stamp) - reference_s)
        self.reference_ages_ms.append(age_s * 1e3)
        self._control(q, v, hold_reference(reference, age_s), stamp)

    def _control(self, q: np.ndarray, v: np.ndarray, reference: LocomotionReference, stamp: Any) -> None:
        start = time.perf_counter()
        terms = self.controller.dynamics.compute(q, v, reference.phase.stance)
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
        self._gain_pub.publish(cv.gain_to_msg(out.gain, cv.time_from_msg(stamp)))

    def diagnostic_values(self) -> dict[str, float]:
        values = {"qp_failures": float(self.qp_failures), "lqr_failures": float(self.controller.lqr_failures),
                  "max_friction_ratio": self.max_friction_ratio,
                  "non_finite_torques": float(self.controller.non_finite_torques),
                  "clipped_torques": float(self.controller.clipped_torques),
                  "damped_leg_jacobians": float(self.controller.damped_leg_jacobians)}
        if self.mode == "realtime":
            ages = np.asarray(self.reference_ages_ms) if self.reference_ages_ms else np.full(1, np.nan)
            values.update(reference_age_ms_median=float(np.median(ages)), reference_age_ms_max=float(np.max(ages)),
                          cycles_without_reference=float(self.cycles_without_reference))
        return values
