"""controller: LQR in projected inverse dynamics + swing impedance + constraint QP
(anymal_lqr.control.controller.WholeBodyController) as a node.

Inputs of one cycle (same stamp): /joint_states, /odom, the gait phase and the whole-body reference (base and
swing feet, /trajectory_generator/reference). Outputs: the joint torque command (stamped with the state's time), the
gain K and
the contact forces the constraint QP plans, and diagnostics (timing, QP and LQR failures, max planned
friction ratio, safe mode).

* lockstep: one control step per cycle, once the state, the gait phase and the reference of that stamp are in.
* realtime: one control step per new state (its later message: /joint_states, or with ``state_source:
  estimator`` the estimator's /odom), with the newest complete set of references carried
  forward to the state's time (``anymal_lqr.planning.planner.hold_reference``); the planner stages may run
  slower and later than the controller. Their age is in diagnostics (``reference_age_ms_*``).
  Each such message starts a cycle in the node's trigger thread (``GraphNode.start_trigger_loop``,
  no executor dispatch) and /odom (published just before it) is taken then (``nodes.wire.sampling.TopicSampler``);
  each reference likewise brings in the gait phase of its stamp (same thread,
  handled before a state that waits with it). K and
  the contact forces are published every ``realtime_gain_period_s`` (the torques every cycle).

Safe mode (``anymal_lqr.control.safe_mode.SafeStand``): when the references stop coming (the planner nodes
died or hang), or the state estimator marks its orientation as not measured (a stale IMU,
``conversions.UNMEASURED_VARIANCE``), the controller lowers the swing feet and stands. It engages in realtime when the
newest
references are older than ``reference_timeout_s`` of simulated time, in lockstep when a state's
references have not come within ``reference_wait_s`` of wall time (then each further state is
controlled as it comes). It is left as soon as references within ``reference_timeout_s`` of the
newest state are back. Every transition is logged and published at once in /diagnostics (level
WARN while active).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType

import msgs_schema
from anymal_lqr.control.controller import WholeBodyController
from anymal_lqr.control.safe_mode import SafeStand, SafeStandConfig
from anymal_lqr.model import RobotModel
from anymal_lqr.planning.planner import LocomotionReference, com_state, hold_reference
from nodes.shells.base import RECENT_SAMPLES, GraphNode, NodeStartupError
from nodes.shells.recent_samples import RecentSamples
from nodes.wire import conversions as cv
from nodes.wire import plan_messages as pm
from nodes.wire.sampling import cycle_key

STATE_INPUTS = (msgs_schema.JOINT_STATES, msgs_schema.ODOM)
REFERENCE_INPUTS = (msgs_schema.GAIT_PHASE, msgs_schema.REFERENCE)
INPUTS = STATE_INPUTS + REFERENCE_INPUTS
STALE_CHECK_PERIOD_S = 0.02
KEPT_REFERENCES = 64


@dataclass(frozen=True)
class _State:
    q: np.ndarray
    v: np.ndarray
    stamp: Any
    key: int
    received_wall_s: float


class ControllerNode(GraphNode):
    TRIGGER_RANK = 10  # in a container's trigger thread: the command waits for nothing but the state

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("controller", **kwargs)
        for pname, high in (("reference_timeout_s", 10.0), ("reference_wait_s", 600.0),
                            ("realtime_gain_period_s", 1.0)):
            value = float(self.extra[pname])
            if not (math.isfinite(value) and 0.0 < value <= high):
                raise NodeStartupError(f"node controller: parameter {pname}={value} must be in (0, {high:g}] s")
        self._gain_period_s = float(self.extra["realtime_gain_period_s"]) if self.mode == "realtime" else 0.0
        self._last_gain_s = -math.inf
        self.robot = RobotModel()
        self.controller = WholeBodyController(self.params.controller, self.robot)
        self.safe = SafeStand(SafeStandConfig())
        self._com_data = self.robot.create_data()
        self.qp_failures = 0
        self.max_friction_ratio = 0.0
        self.safe_mode_engagements = 0
        self.safe_mode_cycles = 0
        self.reference_ages_ms = RecentSamples(RECENT_SAMPLES)
        self.cycles_without_reference = 0
        self._latest: tuple[float, LocomotionReference] | None = None
        self._by_stamp: dict[int, LocomotionReference] = {}
        """Lockstep: complete references by stamp, until their state is controlled."""
        self._newest_state_s = -1.0
        self._pending: _State | None = None
        """The newest state not controlled yet (lockstep: waiting for its references; realtime: start-up)."""
        self._estimated = self.params.state_source == "estimator"
        """/odom is the state estimator's: an orientation it marks as not measured sends the robot to the safe stand."""
        self._torque_pub = self.publisher(msgs_schema.JOINT_COMMAND)
        self._gain_pub = self.publisher(msgs_schema.LQR_GAIN)
        self._forces_pub = self.publisher(msgs_schema.CONTACT_FORCES)
        if self.mode == "lockstep":
            self.subscribe_cycle(REFERENCE_INPUTS, self._on_reference, timed=False)
            self.subscribe_cycle(STATE_INPUTS, self._on_state, timed=False)
        else:
            # The trajectory generator's reference starts a reference cycle (the gait phase came before it).
            self.subscribe_sampled_cycle(msgs_schema.REFERENCE, (msgs_schema.GAIT_PHASE,), self._on_reference)
            self.add_state_trigger(self._on_state)  # a cycle per state, in the same thread
            self.start_trigger_loop()  # one thread: references first when both are waiting
        if self.mode == "lockstep":
            self.create_timer(STALE_CHECK_PERIOD_S, self._check_waiting, clock=Clock(clock_type=ClockType.STEADY_TIME))

    # --------------------------------------------------------------------------- inputs
    def _reference(self, msgs: dict[str, Any]) -> tuple[float, LocomotionReference] | None:
        """(stamp_s, reference) from the gait phase and the reference of one stamp, None if they are invalid."""
        try:
            stamp_s, phase = pm.gait_phase_from_msg(msgs[msgs_schema.GAIT_PHASE])
            whole_body = pm.reference_from_msg(msgs[msgs_schema.REFERENCE])
        except cv.MessageError as exc:
            self.reject("reference", f"skipping references: {exc}")
            return None
        swing = whole_body.swing
        missing = [leg.name for leg in phase.swing_legs if leg not in swing]
        if missing:
            self.reject("reference", f"skipping references: no swing reference for swing legs {missing}")
            return None
        # The controller reads phase, X_d, feed-forward and swing references; the plan fields are not used.
        return stamp_s, LocomotionReference(phase, whole_body.base_state, whole_body.base_acceleration, swing,
                                            np.zeros((4, 3)), np.zeros((0, 2)), np.zeros(2), None)

    def _on_reference(self, msgs: dict[str, Any]) -> None:
        reference = self._reference(msgs)
        if reference is None:
            return
        self._latest = reference
        if self.mode == "lockstep":
            self._by_stamp[cycle_key(msgs[msgs_schema.REFERENCE])] = reference[1]  # header-first, also as CDR bytes
            while len(self._by_stamp) > KEPT_REFERENCES:
                self._by_stamp.pop(min(self._by_stamp))
            if self._newest_state_s - reference[0] <= float(self.extra["reference_timeout_s"]):
                self._leave_safe_mode(reference[0])  # the planner keeps up again: wait for references
            self._control_pending_lockstep()
        elif self._pending is not None:  # realtime start-up: the first state came before any reference
            pending, self._pending = self._pending, None
            self.timed(lambda: self._control_held(pending))

    def _on_state(self, msgs: dict[str, Any]) -> None:
        joints, odom = msgs[msgs_schema.JOINT_STATES], msgs[msgs_schema.ODOM]
        try:  # realtime: taken as CDR bytes
            q, v = cv.pinocchio_from_state(self.robot, joints, odom)
            stamp = cv.header_stamp(odom)
        except cv.MessageError as exc:
            self.reject("state", f"skipping cycle (no command for this state): {exc}")
            return
        state = _State(q, v, stamp, cv.stamp_key(stamp), time.monotonic())
        self._newest_state_s = max(self._newest_state_s, cv.time_from_msg(stamp))
        if self._estimated and not cv.orientation_measured(odom):
            self.timed(lambda: self._control_safe(state, "the state estimate's orientation is not measured "
                                                         "(stale IMU)"))
            return
        if self.mode == "lockstep":
            self._pending = state
            self._control_pending_lockstep()
            if self.safe.active and self._pending is not None:  # no references for it: do not wait
                self._pending = None
                self.timed(lambda: self._control_safe(state, ""))
        elif self._latest is None:
            self.cycles_without_reference += 1
            self._pending = state
        else:
            self.timed(lambda: self._control_held(state))

    # --------------------------------------------------------------------------- lockstep
    def _control_pending_lockstep(self) -> None:
        """Control the waiting state once the references of its stamp are in (the lockstep contract)."""
        state = self._pending
        if state is None or state.key not in self._by_stamp:
            return
        reference = self._by_stamp[state.key]
        for key in [k for k in self._by_stamp if k <= state.key]:
            del self._by_stamp[key]
        self._pending = None
        self.timed(lambda: self._control(state.q, state.v, reference, state.stamp))

    def _check_waiting(self) -> None:
        """Lockstep: a state whose references do not come is controlled in the safe stand."""
        state = self._pending
        if state is None or self._latest is None:
            return  # before the first references there is nothing to stand from: keep waiting for them
        if time.monotonic() - state.received_wall_s > float(self.extra["reference_wait_s"]):
            self._pending = None
            self.timed(lambda: self._control_safe(state, "no references for the state at "
                                                         f"t={cv.time_from_msg(state.stamp):.4f} s within "
                                                         f"reference_wait_s"))

    # --------------------------------------------------------------------------- realtime
    def _control_held(self, state: _State) -> None:
        """Realtime: the newest references carried forward to the state's time, or the safe stand if stale."""
        assert self._latest is not None
        reference_s, reference = self._latest
        time_s = cv.time_from_msg(state.stamp)
        age_s = max(0.0, time_s - reference_s)
        self.reference_ages_ms.append(age_s * 1e3)
        if age_s > float(self.extra["reference_timeout_s"]):
            self._control_safe(state, f"references are {age_s * 1e3:.0f} ms old (reference_timeout_s)")
            return
        self._leave_safe_mode(time_s)
        self._control(state.q, state.v, hold_reference(reference, age_s), state.stamp)

    # --------------------------------------------------------------------------- safe mode
    def _control_safe(self, state: _State, why: str) -> None:
        if self._latest is None:
            self.cycles_without_reference += 1
            return  # never had references: nothing to stand from; the emulator's watchdog damps
        time_s = cv.time_from_msg(state.stamp)
        feet = self.controller.dynamics.compute(state.q, state.v, np.ones(4, dtype=bool)).foot_positions
        if not self.safe.active:
            self.safe.engage(time_s, self._latest[1], feet)
            self.safe_mode_engagements += 1
            self.get_logger().warning(f"safe mode: {why}; lowering the swing feet and standing")
            self.publish_diagnostics()
        com = com_state(self.robot, self._com_data, state.q, state.v).position
        self.safe_mode_cycles += 1
        self._control(state.q, state.v, self.safe.reference(time_s, state.q[0:3], com, feet), state.stamp)

    def _leave_safe_mode(self, time_s: float) -> None:
        if self.safe.active:
            self.safe.release()
            self.get_logger().info(f"safe mode: fresh references at t={time_s:.4f} s, back to the planner's")
            self.publish_diagnostics()

    # --------------------------------------------------------------------------- control
    def _control(self, q: np.ndarray, v: np.ndarray, reference: LocomotionReference, stamp: Any) -> None:
        self.skipped_states.note(cv.stamp_key(stamp))
        start = time.perf_counter()
        terms = self.controller.dynamics.compute(q, v, reference.phase.stance)
        dynamics_done = time.perf_counter()
        out = self.controller.step(q, v, reference, terms)
        # The command first: the emulator steps while this node does its bookkeeping (lockstep's chain).
        self._torque_pub.publish(cv.torque_to_cdr(out.joint_torque, stamp))  # serialised without rclpy
        self.record_stages({
            "dynamics_us": (dynamics_done - start) * 1e6,
            "linearization_us": out.linearization_time_us,
            "riccati_us": out.lqr_time_us,
            "constraint_qp_us": out.qp.solve_time_us,
            "controller_us": (time.perf_counter() - dynamics_done) * 1e6,
        })
        self.qp_failures += int(not out.qp.ok)
        self.max_friction_ratio = max(self.max_friction_ratio, out.qp.max_friction_ratio)
        stamp_s = cv.time_from_msg(stamp)
        if stamp_s - self._last_gain_s < self._gain_period_s - 1e-9:
            return
        self._last_gain_s = stamp_s
        # Read by the bridge and the viewer, not by the graph: built and sent only while somebody reads them.
        self._gain_pub.publish_if_read(lambda: pm.gain_to_cdr(out.gain, stamp_s))
        self._forces_pub.publish_if_read(lambda: pm.contact_forces_to_cdr(
            out.qp.contact_forces, reference.phase.stance, self.params.controller.qp.friction_coefficient, stamp_s))

    def diagnostic_level(self) -> bytes:
        return DiagnosticStatus.WARN if self.safe.active else super().diagnostic_level()

    def diagnostic_values(self) -> dict[str, float]:
        values = {"qp_failures": float(self.qp_failures), "lqr_failures": float(self.controller.lqr_failures),
                  "max_friction_ratio": self.max_friction_ratio, "safe_mode_active": float(self.safe.active),
                  "safe_mode_engagements": float(self.safe_mode_engagements),
                  "safe_mode_cycles": float(self.safe_mode_cycles),
                  "non_finite_torques": float(self.controller.non_finite_torques),
                  "clipped_torques": float(self.controller.clipped_torques),
                  "damped_leg_jacobians": float(self.controller.damped_leg_jacobians),
                  "cycles_without_reference": float(self.cycles_without_reference)}
        if self.mode == "realtime":
            (median,) = self.reference_ages_ms.percentiles(50)
            values.update(reference_age_ms_median=median, reference_age_ms_max=self.reference_ages_ms.max())
        return values
