"""state_estimator: the contact-aided Kalman filter (anymal_lqr.estimation.state_estimator) as a node.

Inputs: /imu/data and /joint_states of one cycle, and the gait phase (its stance set are the feet in contact).
Output: /odom (nav_msgs/Odometry, odom -> base, REP-105), stamped with the state's time, 400 Hz. It runs
with ``state_source: estimator``, when the emulator publishes its exact state on /emulator/ground_truth/odom
instead of /odom.

The feet in contact for the state of cycle k are the stance set of the gait phase of cycle k-1 (the phase of
k is planned from this node's estimate of k), as in ``anymal-lqr run``; the first state uses all four feet.

* lockstep: a state is estimated once its IMU and joint messages are in and the phase of the previous cycle
  has come (deterministic, bit-identical to the in-process loop).
* realtime: each /joint_states starts an estimate in the node's trigger thread with the newest IMU reading
  (``nodes.wire.sampling``; the estimator checks its age) and the newest gait phase's contact set.

Bad input (non-finite, wrong length, non-unit quaternion, a stamp that does not advance, a jump) is counted
(``rejected_estimator_<kind>`` in /diagnostics, rate-limited warning) and the last good estimate is published
again with the new stamp, so the controller keeps a state. /odom's covariance diagonals carry the estimate's
position and velocity variances. An IMU reading older than ``imu_timeout_s`` (realtime: the IMU stopped while
joint states come) is stale: the held estimate is published with its orientation variances -1 ("not
measured", ``conversions.UNMEASURED_VARIANCE``), and the controller stands in its safe mode until the IMU is
back (``anymal_lqr.control.safe_mode``). Lockstep waits for the IMU message of every state.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

import msgs_schema
from anymal_lqr.estimation.kalman import EstimationError
from anymal_lqr.estimation.measurements import JointReading
from anymal_lqr.estimation.state_estimator import Estimate, EstimatorInput, StateEstimator
from anymal_lqr.model import JOINT_NAMES, RobotModel
from nodes.shells.base import GraphNode
from nodes.wire import cdr, cdr_read
from nodes.wire import conversions as cv
from nodes.wire import plan_messages as pm
from nodes.wire.sampling import array_cycle_key, cycle_key

KEPT_PHASES = 64
"""Lockstep: gait phases kept by stamp, to find the previous cycle's (bounded memory)."""


class StateEstimatorNode(GraphNode):
    TRIGGER_RANK = 0  # in a container's trigger thread: its /odom is the others' state

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("state_estimator", **kwargs)
        self.robot = RobotModel()
        self.dt = self.params.planner.control_period_s
        self.period_ns = int(round(self.dt * 1e9))
        self.estimator = StateEstimator(self.params.estimator, self.robot, self.dt)
        self._odom_pub = self.publisher(msgs_schema.ODOM)
        self._phases: dict[int, np.ndarray] = {}
        self._first_key: int | None = None
        self._waiting: tuple[int, dict[str, Any]] | None = None
        self._latest_stance = np.ones(4, dtype=bool)
        if self.mode == "lockstep":
            self.subscribe_cycle((msgs_schema.IMU, msgs_schema.JOINT_STATES), self._on_state)
            self.subscription(msgs_schema.GAIT_PHASE, self._on_phase,
                              raw=True)  # CDR bytes (nodes.shells.base.LOCKSTEP_RAW_ARRAYS)
        else:
            # CDR bytes: rclpy's conversion of an Imu took 28-31 us, its decode 4-5 us.
            self._phase = self.sampler(msgs_schema.GAIT_PHASE, raw=True)
            self._imu = self.sampler(msgs_schema.IMU, raw=True)
            self._last_key = -1
            self.add_trigger(self.sampler(msgs_schema.JOINT_STATES, raw=True), self._on_joints_realtime)
            self.start_trigger_loop()

    # ------------------------------------------------------------------ inputs
    def _on_phase(self, msg: Any) -> None:
        try:
            key = array_cycle_key(msg)
            _, phase = pm.gait_phase_from_msg(msg)
        except cv.MessageError as exc:
            self.reject("phase", f"gait phase ignored: {exc}")
            return
        self._phases[key] = np.asarray(phase.stance, dtype=bool)
        while len(self._phases) > KEPT_PHASES:
            self._phases.pop(min(self._phases))
        if self._waiting is not None and self._waiting[0] - self.period_ns == key:
            _, msgs = self._waiting
            self._waiting = None
            self.timed(lambda: self._estimate(msgs, self._phases[key]))

    def _on_joints_realtime(self, joints: bytes) -> None:
        """Realtime: each new joint state with the newest IMU reading (its own stamp: the estimator judges if it
        is stale) and the newest gait phase's stance set."""
        key = cycle_key(joints)
        if not self.accept_newer(msgs_schema.JOINT_STATES, key, self._last_key):
            return
        self._last_key = key
        phase = self._phase.take()
        if phase is not None:
            try:
                self._latest_stance = np.asarray(pm.gait_phase_from_msg(phase)[1].stance, dtype=bool)
            except cv.MessageError as exc:
                self.reject("phase", f"gait phase ignored: {exc}")
        self._imu.take()
        imu = self._imu.latest
        if imu is None:
            self.reject("estimator_no_imu", "no /imu/data yet: no estimate")
            return
        self.timed(lambda: self._estimate({msgs_schema.JOINT_STATES: joints, msgs_schema.IMU: imu},
                                          self._latest_stance))

    def _on_state(self, msgs: dict[str, Any]) -> None:
        """Lockstep: the IMU and joint state of one stamp, estimated once the previous cycle's phase is in."""
        key = cycle_key(msgs[msgs_schema.JOINT_STATES])
        if self._first_key is None:
            self._first_key = key
        if key == self._first_key:
            self._estimate(msgs, np.ones(4, dtype=bool))
            return
        stance = self._phases.get(key - self.period_ns)
        if stance is None:  # the previous cycle's phase is still on its way
            self._waiting = (key, msgs)
            return
        self._estimate(msgs, stance)

    # ------------------------------------------------------------------ the estimate
    def _estimate(self, msgs: dict[str, Any], stance: np.ndarray) -> None:
        stamp_ns = cycle_key(msgs[msgs_schema.JOINT_STATES])
        self.skipped_states.note(stamp_ns)
        try:
            joints = _joint_reading(msgs[msgs_schema.JOINT_STATES])
        except (cv.MessageError, cdr.CdrError) as exc:
            self._hold(stamp_ns, "estimator_joint_names", f"holding the last estimate: {exc}")
            return
        imu_msg = msgs[msgs_schema.IMU]
        try:
            imu = cv.imu_from_msg(imu_msg, checked=False)
        except cv.MessageError as exc:  # bytes that are not an Imu (another writer's encoding)
            self._hold(stamp_ns, "estimator_imu_message", f"holding the last estimate: {exc}")
            return
        start = time.perf_counter()
        try:
            estimate = self.estimator.update(EstimatorInput(stamp_ns / 1e9, imu, joints, stance,
                                                            cycle_key(imu_msg) / 1e9))
        except EstimationError as exc:  # the very first input is invalid: nothing to hold yet
            self.reject("estimator_first_input", f"no estimate yet: {exc}")
            return
        self.record_stages({"estimator_us": (time.perf_counter() - start) * 1e6})
        rejection = estimate.rejection
        if rejection is not None:
            self.reject(f"estimator_{rejection.kind}", f"holding the last estimate: {rejection.message}")
        self._publish(stamp_ns, estimate, orientation_measured=rejection is None or rejection.kind != "stale_imu")

    def _hold(self, stamp_ns: int, kind: str, text: str) -> None:
        self.reject(kind, text)
        last = self.estimator.last
        if last is not None:
            self._publish(stamp_ns, last, orientation_measured=True)

    def _publish(self, stamp_ns: int, estimate: Estimate, orientation_measured: bool) -> None:
        self._odom_pub.publish(cv.estimate_to_cdr(estimate.state, stamp_ns / 1e9, estimate.position_std_m,
                                                  estimate.velocity_std_mps, orientation_measured))

    def diagnostic_values(self) -> dict[str, float]:
        return {"estimator_rejected_contacts": float(self.estimator.rejected_contacts)}


def _joint_reading(data: bytes) -> JointReading:
    """Positions and velocities of a raw /joint_states in canonical order, not checked for finiteness or length
    (the estimator checks them and counts what it rejects). Names that are not ``JOINT_NAMES`` raise MessageError."""
    j = cdr_read.decode_joint_state(data)
    if j.names == JOINT_NAMES:
        return JointReading(j.position, j.velocity)
    if sorted(j.names) != sorted(JOINT_NAMES) or not len(j.position) == len(j.velocity) == len(JOINT_NAMES):
        raise cv.MessageError(f"JointState names {list(j.names)} are not the joints {list(JOINT_NAMES)}")
    order = [j.names.index(n) for n in JOINT_NAMES]
    return JointReading(j.position[order], j.velocity[order])
