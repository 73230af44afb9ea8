"""footstep_mpc: gait phase, the foothold MPC and Eq. (10) (anymal_lqr.planning.planner.FootstepPlanner) as a node.

Inputs: /joint_states + /odom of one cycle, /cmd_vel (Twist, heading frame), /gait.
Outputs, stamped with the state's time: gait phase, the command used, ZMP plan, footholds.

The velocity command is validated (non-finite: rejected with a warning), clamped to the documented
limits (one warning per kind), ramped exactly as in ``anymal-lqr run``, and falls back to zero when
the last /cmd_vel is older than ``cmd_timeout_s`` (lockstep: of simulated time, so that a run is the same
however fast it goes and however long a test pauses it; realtime: of wall time). The parameter ``command`` ([vx, vy,
yaw_rate])
gives a fixed command, as ``anymal-lqr run --vx ...`` does.

In realtime mode the node plans from each state as it arrives (``GraphNode.add_state_trigger``: its trigger
thread, no executor dispatch), or, with ``realtime_plan_period_s`` above the control period, from the first
state that much simulated time after the last plan (the controller carries the references forward in
between). A state that arrives while the node is still planning is passed over for the newest one.
Lockstep plans every cycle.
"""

from __future__ import annotations

import math
import time
from typing import Any

import msgs_schema
from anymal_lqr.errors import ConfigError
from anymal_lqr.model import Numerics, RobotModel
from anymal_lqr.params import locomotion_parameters
from anymal_lqr.planning.gait import GaitName
from anymal_lqr.planning.planner import FootstepPlanner, VelocityCommand
from anymal_lqr.projected_dynamics import ProjectedDynamics
from anymal_lqr.sim.loop import CommandLimits
from nodes.shells.base import GraphNode, NodeStartupError
from nodes.wire import conversions as cv
from nodes.wire import plan_messages as pm


class FootstepMpcNode(GraphNode):
    TRIGGER_RANK = 20  # in a container's trigger thread: after the command: its plan is the next cycle's

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("footstep_mpc", **kwargs)
        self.limits = CommandLimits()
        fixed = list(self.extra["command"])
        try:
            if len(fixed) != 3:
                raise ConfigError(f"parameter command={fixed} must be [vx, vy, yaw_rate]")
            self.fixed_command = VelocityCommand(*(float(x) for x in fixed))
            self.limits.check(self.fixed_command)
            plan_period = float(self.extra["realtime_plan_period_s"])
            if not (math.isfinite(plan_period) and 0.0 <= plan_period <= 0.1):
                raise ConfigError(f"parameter realtime_plan_period_s={plan_period} must be in [0, 0.1] s")
        except ConfigError as exc:
            raise NodeStartupError(f"node footstep_mpc: {exc}") from exc
        self.plan_period_s = plan_period if self.mode == "realtime" else 0.0
        self._last_plan_s: float | None = None
        self.robot = RobotModel()
        gait_configs = {g: locomotion_parameters(self.parameter_file, g).planner for g in GaitName}
        compiled = self.params.controller.numerics is Numerics.COMPILED
        self.planner = FootstepPlanner(self.params.planner, self.robot, gait_configs, compiled=compiled)
        self.dynamics = ProjectedDynamics(self.robot, compiled=compiled)
        self.command = VelocityCommand()
        self._twist: VelocityCommand | None = None
        self._twist_wall = 0.0
        self._twist_time_s = 0.0
        """Simulated time of the newest state planned when the last /cmd_vel came (its age in lockstep)."""
        self._warned: set[str] = set()
        self.dt = self.params.planner.control_period_s
        self._phase_pub = self.publisher(msgs_schema.GAIT_PHASE)
        self._cmd_pub = self.publisher(msgs_schema.MPC_COMMAND)
        self._zmp_pub = self.publisher(msgs_schema.ZMP_PLAN)
        self._foothold_pub = self.publisher(msgs_schema.FOOTHOLDS)
        if self.mode == "lockstep":
            self.subscribe_cycle((msgs_schema.JOINT_STATES, msgs_schema.ODOM), self._on_state, timed=False)
        else:
            # A plan per state (or per realtime_plan_period_s of stamps), in the trigger thread as the state is in.
            self.add_state_trigger(self._on_state_realtime)
            self.start_trigger_loop()
        self.subscription(msgs_schema.CMD_VEL, self._on_cmd_vel)
        self.subscription(msgs_schema.GAIT, self._on_gait)

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def _on_cmd_vel(self, msg: Any) -> None:
        with self.lock:  # realtime: the plan thread reads the command
            self._take_twist(msg)

    def _take_twist(self, msg: Any) -> None:
        try:
            command = cv.command_from_twist(msg)
        except cv.MessageError as exc:
            self.reject("cmd_vel", f"/cmd_vel ignored, the previous command stays in force: {exc}")
            return
        clamped = self.limits.clamp(command)
        if clamped != command:
            self._warn_once("clamp", f"/cmd_vel {command} clamped to the limits: {clamped}")
        self._twist = clamped
        self._twist_wall = time.monotonic()
        self._twist_time_s = self._last_plan_s if self._last_plan_s is not None else 0.0

    def _on_gait(self, msg: Any) -> None:
        with self.lock:  # realtime: the plan thread reads the requested gait
            self._take_gait(msg)

    def _take_gait(self, msg: Any) -> None:
        try:
            gait = GaitName.parse(msg.data)
        except ConfigError as exc:
            self.reject("gait", f"/gait ignored, gait stays {self.planner.requested_gait.value}: {exc}")
            return
        if gait is not self.planner.requested_gait:
            self.get_logger().info(f"/gait: switching to {gait.value} at the next support-phase boundary")
            self.planner.request_gait(gait)

    def _target(self, time_s: float) -> VelocityCommand:
        """The command to ramp to at the state of ``time_s`` [s]: the last /cmd_vel, zero once it is stale, or the
        fixed ``command`` parameter if none came."""
        if self._twist is None:
            return self.fixed_command
        age_s = time_s - self._twist_time_s if self.mode == "lockstep" else time.monotonic() - self._twist_wall
        if age_s > float(self.extra["cmd_timeout_s"]):
            self._warn_once("stale", "/cmd_vel is older than cmd_timeout_s: ramping to zero")
            return VelocityCommand()
        return self._twist

    def _on_state(self, msgs: dict[str, Any]) -> None:
        """Lockstep: plan from every state (a timed cycle)."""
        self.timed(lambda: self._plan(msgs))

    def _on_state_realtime(self, msgs: dict[str, Any]) -> None:
        """Realtime: plan from this state unless the last plan is less than ``realtime_plan_period_s`` older."""
        time_s = cv.time_from_msg(cv.header_stamp(msgs[msgs_schema.ODOM]))
        if self._last_plan_s is not None and time_s - self._last_plan_s < self.plan_period_s - 0.5 * self.dt:
            return
        self.timed(lambda: self._plan(msgs))

    def _plan(self, msgs: dict[str, Any]) -> None:
        joints, odom = msgs[msgs_schema.JOINT_STATES], msgs[msgs_schema.ODOM]
        try:
            q, v = cv.pinocchio_from_state(self.robot, joints, odom)  # realtime: CDR bytes
        except cv.MessageError as exc:
            self.reject("state", f"skipping cycle (no plan for this state): {exc}")
            return
        stamp = cv.header_stamp(odom)
        self.skipped_states.note(cv.stamp_key(stamp))
        time_s = cv.time_from_msg(stamp)
        # The command ramps over the simulated time since the last plan (one cycle in lockstep).
        elapsed_s = self.dt if self._last_plan_s is None or self.mode == "lockstep" else time_s - self._last_plan_s
        target = self._target(time_s)
        self._last_plan_s = time_s
        self.command = self.limits.ramp(self.command, target, elapsed_s)
        start = time.perf_counter()
        self.planner.phase(time_s)  # as ControlCycle.run does before plan(), which reads the phase again
        feet = self.dynamics.foot_positions(q)
        plan = self.planner.plan(time_s, q, v, feet, self.command)
        self.record_stages({
            "footstep_plan_us": (time.perf_counter() - start) * 1e6,
            "mpc_us": plan.mpc.solve_time_us if plan.mpc is not None else 0.0,
        })
        self._phase_pub.publish(pm.gait_phase_to_cdr(plan.phase, time_s))
        self._cmd_pub.publish(cv.command_to_cdr(plan.command, stamp))
        self._zmp_pub.publish_if_read(lambda: pm.zmp_plan_to_cdr(plan.current_zmp_world, plan.zmp_plan_world,
                                                                 plan.ground_height_m, stamp))
        self._foothold_pub.publish(pm.footholds_to_cdr(plan.footholds_world, stamp))
        self.last_mpc_us = plan.mpc.solve_time_us if plan.mpc is not None else float("nan")

    def diagnostic_values(self) -> dict[str, float]:
        return {"mpc_solve_us_last": getattr(self, "last_mpc_us", float("nan")),
                "mpc_failures": float(self.planner.mpc_failures),
                "unmatched_state_samples": float(self.unmatched_state_samples),
                "cmd_vx": self.command.vx, "cmd_vy": self.command.vy, "cmd_yaw_rate": self.command.yaw_rate}
