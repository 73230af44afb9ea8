"""emulator: the MuJoCo hardware emulator (anymal_lqr.sim.emulator) as a node.

Publishes /clock, /joint_states, /imu/data, /odom; applies /controller/joint_command and pushes.

The emulator core's hardware model (``hardware_profile``, ``anymal_lqr.sim.hardware``) makes /imu/data and,
with ``state_source: estimator``, /joint_states what the robot's sensors report; the exact base state then
goes to /emulator/ground_truth/odom and the state_estimator node publishes /odom.

* lockstep: publishes the state of step k, waits for the command stamped k, then advances one
  control period. Deterministic; sim time only advances with commands.
* realtime: a 400 Hz wall-clock loop (a thread of its own) steps the physics with the newest command,
  like hardware (``real_time_factor`` < 1 slows that clock, e.g. 0.25 steps at 100 Hz of wall time).
  A step whose command was not computed from the previous state is a deadline miss. The command is
  sampled at each step (``nodes.wire.sampling.TopicSampler``, no dispatch per message) and /clock is published
  every ``clock_period_s`` of simulated time (both modes).

Watchdog: if the newest command is older than ``watchdog_timeout_s`` of simulated time (in lockstep:
no command arrived within ``lockstep_wait_s`` of wall time, so the emulator holds the last command
and lets simulated time run), the joints are switched to damping (tau = -d qd).

Fault injection (``fault_*`` parameters, ``anymal_lqr.sim.faults``; off by default): a lost state is not
published and the emulator applies the last command and advances (lockstep: at once, since it knows the
state was lost); a delayed controller has its command applied ``fault_command_delay_cycles`` late;
sensor noise is added to the published /joint_states, /odom and /imu/data (never to the physics).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType

import msgs_schema
from anymal_lqr.model import NUM_JOINTS, RobotModel
from anymal_lqr.sim.emulator import MujocoEmulator
from anymal_lqr.sim.faults import FaultInjector
from anymal_lqr.sim.loop import SlipMeter, cycle_time_s, initial_state
from nodes.shells.base import GraphNode, NodeStartupError
from nodes.wire import conversions as cv
from nodes.wire import plan_messages as pm

LOCKSTEP_TIMER_S = 0.02
LOCKSTEP_TIMEOUTS_BEFORE_FREE_RUN = 2
"""Lockstep: timed-out waits in a row after which the controller is taken as gone and the emulator free-runs."""


class EmulatorNode(GraphNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("emulator", **kwargs)
        rtf = float(self.extra["real_time_factor"])
        if not (math.isfinite(rtf) and 0.01 <= rtf <= 1.0):
            raise NodeStartupError(f"node emulator: parameter real_time_factor={rtf} must be in [0.01, 1]")
        catch_up = float(self.extra["realtime_max_catch_up_s"])
        if not (math.isfinite(catch_up) and 0.0 <= catch_up <= 1.0):
            raise NodeStartupError(f"node emulator: parameter realtime_max_catch_up_s={catch_up} must be in [0, 1] s")
        clock_period = float(self.extra["clock_period_s"])
        if not (math.isfinite(clock_period) and 0.0 <= clock_period <= 0.1):
            raise NodeStartupError(f"node emulator: parameter clock_period_s={clock_period} must be in [0, 0.1] s")
        self.robot = RobotModel()
        config = self.params.emulator
        self.sim = MujocoEmulator(replace(config, hardware=config.hardware.with_seed(int(self.extra["seed"]))),
                                  self.robot)
        self.estimating = self.params.state_source == "estimator"
        """state_source estimator: /odom is the state_estimator's; the exact state goes to the ground-truth topic,
        /joint_states carries the encoders' readings."""
        self.dt = self.params.emulator.control_period_s
        self.period_ns = int(round(self.dt * 1e9))
        self.state = self.sim.reset(
            initial_state(self.robot, int(self.extra["seed"]), float(self.extra["initial_joint_noise_rad"]))
        )
        self.slip = SlipMeter(self.sim)
        self.faults = FaultInjector(self.params.faults)
        self.stance = np.ones(4, dtype=bool)
        self.command = np.zeros(NUM_JOINTS)
        self.command_time_s = 0.0
        self.applied = np.zeros(NUM_JOINTS)
        self.step_index = 0
        self.deadline_misses = 0
        self.lockstep_timeouts = 0
        self.watchdog_active = False
        self.watchdog_engaged_at_s: float | None = None
        self._started = False
        self._wall_start = 0.0
        self._waiting_since = 0.0
        self._timeouts_in_a_row = 0
        self._received_any = False
        self.step_gate: Callable[[], bool] | None = None
        """Lockstep, set by a host that steps the robot itself (``nodes.launch.harness``, a test's graph): asked
        before each step; False holds the step (``held``) until ``release_step``. None: step at each command."""
        self.held = False
        """Lockstep: the command of the newest state is in and its step is held by ``step_gate``."""
        self._clock_pub = self.publisher(msgs_schema.CLOCK)
        self._joint_pub = self.publisher(msgs_schema.JOINT_STATES)
        self._imu_pub = self.publisher(msgs_schema.IMU)
        self._odom_pub = self.publisher(msgs_schema.GROUND_TRUTH_ODOM if self.estimating else msgs_schema.ODOM)
        if self.mode == "lockstep":
            self.subscription(msgs_schema.JOINT_COMMAND, self._on_command, raw=True)  # CDR bytes, as realtime's
        else:
            self._command = self.sampler(msgs_schema.JOINT_COMMAND, raw=True)
        self._clock_every = max(1, int(round(clock_period / self.dt)))
        self.subscription(msgs_schema.PUSH, self._on_push)
        if self.mode == "lockstep":
            self.subscription(msgs_schema.GAIT_PHASE, self._on_phase, raw=True)
        else:
            # Sampled by the physics thread (CDR bytes): dispatching every 400 Hz phase through the executor
            # cost the emulator's main thread some 19 % of a core.
            self._phase = self.sampler(msgs_schema.GAIT_PHASE, raw=True)
        self._created = time.monotonic()
        if self.mode == "realtime":
            # The 400 Hz physics clock: a thread of its own (no executor dispatch per step).
            self.start_realtime_loop("physics", lambda stop: self.periodic_loop(self.dt / rtf, self._on_timer, stop,
                                                                                catch_up))
        else:
            # Lockstep: a timer for start-up and the no-command fault path. Steady clock: under use_sim_time
            # the node clock would wait for the /clock this timer publishes.
            self._timer = self.create_timer(LOCKSTEP_TIMER_S, self._on_timer,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def now_s(self) -> float:
        """Simulated time of the current state, from the step count (as the stamps)."""
        return cycle_time_s(self.step_index, self.period_ns)

    # --------------------------------------------------------------------------- inputs
    def _on_command(self, msg: Any) -> None:
        """A joint command: its CDR bytes (lockstep subscription, realtime sampler) or a message."""
        try:
            if isinstance(msg, bytes):
                key, torque = cv.joints_from_cdr(msg, "effort")
            else:
                key, torque = cv.stamp_key(msg.header.stamp), cv.joints_from_msg(msg, "effort")
        except cv.MessageError as exc:
            self.reject("joint_command", f"joint command ignored, the last valid one stays in force: {exc}")
            return
        now_key = self.step_index * self.period_ns
        if key > now_key:
            self.reject("future_stamp", f"joint command stamped {key * 1e-9:.4f} s is later than the newest state "
                                        f"{now_key * 1e-9:.4f} s: ignored")
            return
        if self._received_any and key < cv.time_to_key(self.command_time_s):
            self.reject("stale_stamp", f"joint command stamped {key * 1e-9:.4f} s is older than the one in force "
                                       f"({self.command_time_s:.4f} s): ignored")
            return
        self.command = self.faults.delayed_command(torque)
        self._received_any = True
        self.command_time_s = key / 1e9
        if self.mode != "lockstep":
            return
        if key == now_key:
            self._timeouts_in_a_row = 0
            if self.step_gate is not None and not self.step_gate():
                self.held = True
                return
            self._advance()
        elif self._timeouts_in_a_row:
            # A command for an older state after a timeout: the controller is back but behind. Resynchronise:
            # wait (again up to lockstep_wait_s) for the command of the newest state instead of free-running,
            # where a slow controller would never catch up.
            self._timeouts_in_a_row = 0
            self._waiting_since = time.monotonic()

    def _on_push(self, msg: Any) -> None:
        force = np.array([msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z])
        if not np.all(np.isfinite(force)):
            self.reject("push", f"push ignored: non-finite force {force}")
            return
        with self.lock:  # realtime: the physics thread steps the simulation
            self.sim.schedule_push(self.now_s, force, float(self.extra["push_duration_s"]))
        self.get_logger().info(f"push {force.tolist()} N at t={self.now_s:.3f} s")

    def _on_phase(self, msg: Any) -> None:
        """The gait phase's stance set, for the stance-foot slip metric (a message or its CDR bytes)."""
        try:
            _, phase = pm.gait_phase_from_msg(msg)
        except cv.MessageError:
            return
        self.stance = phase.stance

    # --------------------------------------------------------------------------- stepping
    def _graph_ready(self) -> bool:
        """The state's readers matched by its writers, not only seen in the graph: a reader discovered but not yet
        matched would miss the first state (a bag's first /joint_states, and so its first /tf)."""
        min_state = int(self.extra["min_state_subscribers"])
        min_odom = int(self.extra["min_odom_subscribers"])
        min_odom = min_odom if min_odom >= 0 else min_state
        for publisher, needed in ((self._joint_pub, min_state), (self._odom_pub, min_odom)):
            if publisher.get_subscription_count() < needed:
                return False
        return self.count_publishers(msgs_schema.JOINT_COMMAND) >= 1

    def _on_timer(self) -> None:
        if not self._started:
            waited = time.monotonic() - self._created
            if self._graph_ready() or waited > float(self.extra["start_wait_s"]):
                self._started = True
                self._wall_start = time.monotonic()
                self._publish_state()
            return
        if self.held:
            return  # the held step waits for release_step, not for lockstep_wait_s
        if self.mode == "realtime" and not self._received_any:
            self._take_command()
        if not self._received_any:
            # Nothing heard yet: late discovery may have lost the first state; send it again (the nodes
            # ignore a stamp they already processed), never advance without a first command.
            if time.monotonic() - self._waiting_since > float(self.extra["lockstep_wait_s"]):
                self._publish_state()
        elif self.mode == "realtime":
            self._take_command()
            phase = self._phase.take()
            if phase is not None:
                self._on_phase(phase)
            if self.command_time_s < self.now_s - self.dt - 1e-9:  # not computed from the previous state
                self.deadline_misses += 1
            self._advance()
        else:
            # Lockstep and no command for this state within lockstep_wait_s: hold the last one (the watchdog
            # decides) and go on. The next state is waited for again (a lost or rejected state costs one
            # held step); after LOCKSTEP_TIMEOUTS_BEFORE_FREE_RUN timeouts in a row (the controller is gone)
            # the emulator steps once per timer tick until commands come back.
            free_running = self._timeouts_in_a_row >= LOCKSTEP_TIMEOUTS_BEFORE_FREE_RUN
            if not free_running and time.monotonic() - self._waiting_since <= float(self.extra["lockstep_wait_s"]):
                return
            if not free_running:
                self.lockstep_timeouts += 1
                self._timeouts_in_a_row += 1
                self.get_logger().warning(
                    f"lockstep: no command for the state at t={self.now_s:.4f} s within lockstep_wait_s; "
                    "holding the last command (the run is no longer deterministic)"
                )
            self._advance()

    def release_step(self) -> None:
        """Lockstep: take the step ``step_gate`` held (nothing if none is held)."""
        if self.held:
            self.held = False
            self._advance()

    def _take_command(self) -> None:
        msg = self._command.take()
        if msg is not None:
            self._on_command(msg)

    def _torque(self) -> np.ndarray:
        age = self.now_s - self.command_time_s
        active = age > float(self.extra["watchdog_timeout_s"]) + 1e-9
        if active and not self.watchdog_active:
            self.watchdog_engaged_at_s = self.now_s
            self.get_logger().warning(
                f"watchdog: no command for {age * 1e3:.1f} ms of simulated time, joints switched to damping"
            )
        self.watchdog_active = active
        if active:
            return -float(self.extra["watchdog_damping_nms"]) * self.state.joint_velocity
        return self.command

    def _advance(self) -> None:
        def work() -> None:
            while True:
                self.applied = np.clip(self._torque(), -self.params.emulator.torque_limit_nm,
                                       self.params.emulator.torque_limit_nm)
                self.state = self.sim.step(self.applied)
                self.step_index += 1
                dropped = self.faults.drop_state()
                if not dropped:
                    self._publish_state()
                # After the state is out: the graph computes the next command meanwhile (lockstep's chain).
                self.slip.update(self.stance, self.dt)
                if not dropped:
                    return
                if self.mode == "realtime":
                    return  # the next timer tick steps with the last command
                # Lockstep: the state is lost and no command can come for it; step again with the last one.

        self.timed(work)

    def _publish_state(self) -> None:
        t = self.now_s
        # Serialised here (nodes.wire.cdr): the same messages for every reader, without rclpy's conversion.
        publish_imu = self._imu_pub.get_subscription_count() > 0  # the estimator's input: sent while read
        # The sensor model runs when its output is read (realtime without the estimator reads neither).
        measured = self.sim.measure() if publish_imu or self.estimating else None
        state = self.state
        if self.estimating:  # the robot reports its encoders; the exact base goes to the ground-truth topic only
            state = replace(state, joint_position=measured.joints.position_rad,
                            joint_velocity=measured.joints.velocity_radps)
        applied = self.sim.applied_torque  # what acts on the joints: the SEA model's lagged torque, if on
        joints, odom = cv.state_to_cdr(self.faults.measured_state(state), t, applied)
        if self.estimating:
            odom = cv.state_to_cdr(self.state, t, applied)[1]
        if self.step_index % self._clock_every == 0:
            self._clock_pub.publish(cv.clock_to_cdr(t))
        if publish_imu:
            imu = self.faults.measured_imu(measured.imu)
            self._imu_pub.publish(cv.imu_to_cdr(imu.orientation_xyzw, imu.angular_velocity_body,
                                                imu.linear_acceleration_body, t))
        self._odom_pub.publish(odom)
        self._joint_pub.publish(joints)
        self._waiting_since = time.monotonic()

    def diagnostic_values(self) -> dict[str, float]:
        wall = max(time.monotonic() - self._wall_start, 1e-9) if self._started else float("nan")
        steps = max(self.step_index, 1)
        return {
            "sim_time_s": self.now_s,
            "real_time_factor": self.now_s / wall,
            "deadline_misses": float(self.deadline_misses),
            "lockstep_timeouts": float(self.lockstep_timeouts),
            "deadline_miss_rate": self.deadline_misses / steps,
            "watchdog_active": float(self.watchdog_active),
            "watchdog_engaged_at_s": float("nan") if self.watchdog_engaged_at_s is None else self.watchdog_engaged_at_s,
            "max_stance_slip_m": self.slip.max_slip_m,
            "max_torque_envelope_ratio": self.sim.max_torque_envelope_ratio,
            "dropped_states": float(self.faults.dropped_states),
        }
