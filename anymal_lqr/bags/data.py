"""The time series of a recorded run, decoded from a bag with the layouts of ``msgs_schema/topics.yaml``.

One pass over the bag (``anymal_lqr.bags.storage.read_messages``) fills a ``BagRun``: measured states
(/odom + /joint_states of the same stamp), the MPC's command, pushes, footholds, ZMPs, swing references,
LQR gains and planned contact forces. Times are the messages' own stamps (simulated time) where they
have one, else the bag's log time. Used by the inspector's plots and video; no ROS import.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

import msgs_schema
from anymal_lqr.bags.storage import BagError, read_messages
from anymal_lqr.model import FOOT_FRAME_NAMES, JOINT_NAMES, NUM_JOINTS, RobotState
from anymal_lqr.planning.planner import orientation_rpy

FloatArray = NDArray[np.float64]
GAIN_SHAPE = (18, 12)
"""K of Eq. (23): generalized forces (base 6, joints 12) x base state error (12)."""


def _stamp_s(stamp: object) -> float:
    return (stamp.sec * 1_000_000_000 + stamp.nanosec) / 1e9  # type: ignore[attr-defined]


def _xyz(v: object) -> list[float]:
    return [v.x, v.y, v.z]  # type: ignore[attr-defined]


@dataclass
class StateSeries:
    """Measured states (n): base pose in odom, base twist in the base frame (REP-105), joints in JOINT_NAMES order."""

    time_s: FloatArray
    base_position_world: FloatArray
    base_quaternion_xyzw: FloatArray
    base_linear_velocity_body: FloatArray
    base_angular_velocity_body: FloatArray
    joint_position: FloatArray
    joint_velocity: FloatArray

    def __len__(self) -> int:
        return len(self.time_s)

    def robot_state(self, i: int) -> RobotState:
        """State ``i`` in the canonical conventions (linear velocity rotated to the world frame)."""
        x, y, z, w = self.base_quaternion_xyzw[i]
        rotation = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
        return RobotState(
            base_position_world=self.base_position_world[i],
            base_quaternion_xyzw=self.base_quaternion_xyzw[i],
            base_linear_velocity_world=rotation @ self.base_linear_velocity_body[i],
            base_angular_velocity_body=self.base_angular_velocity_body[i],
            joint_position=self.joint_position[i],
            joint_velocity=self.joint_velocity[i],
        )

    def heading_velocity(self) -> FloatArray:
        """(n, 3): vx, vy in the heading frame [m/s] and the yaw rate [rad/s], the command's frame."""
        return np.array([self.robot_state(i).heading_velocity() for i in range(len(self))]).reshape(-1, 3)

    def rpy(self) -> FloatArray:
        """(n, 3) ZYX Euler angles roll, pitch, yaw [rad]."""
        return np.array([orientation_rpy(q) for q in self.base_quaternion_xyzw]).reshape(-1, 3)


@dataclass
class BagRun:
    """Everything the inspector plots, as arrays in time order (empty arrays where a topic is absent)."""

    path: Path
    states: StateSeries
    command_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    command: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    """/footstep_mpc/command: the clamped, ramped (vx, vy, yaw rate) the MPC used."""
    cmd_vel_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    cmd_vel: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    """/cmd_vel as sent (log time)."""
    push_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    push_force_world_n: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    phase_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    stance: NDArray[np.bool_] = field(default_factory=lambda: np.zeros((0, 4), dtype=bool))
    foothold_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    footholds_world: FloatArray = field(default_factory=lambda: np.zeros((0, 4, 3)))
    zmp_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    current_zmp_world: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    zmp_plans_world: list[FloatArray] = field(default_factory=list)
    """Per /footstep_mpc/zmp_plan message: the optimal ZMPs p1..pN (N, 2) of Eqs. (5)-(9)."""
    swing_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    swing_leg: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    swing_position_world: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    """One row per swing foot per /trajectory_generator/reference message (its joints after the base)."""
    gain_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    last_gain: FloatArray | None = None
    force_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    contact_forces_world_n: FloatArray = field(default_factory=lambda: np.zeros((0, 4, 3)))
    """(n, 4, 3) planned stance forces, NaN rows for swing legs."""
    friction_coefficient: float = math.nan


def _joint_values(names: list[str], values: object, field_name: str, stamp_s: float) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in JOINT_NAMES if n not in index]
    if missing or arr.shape != (len(names),):
        raise BagError(
            f"/joint_states at t={stamp_s:.4f} s: {field_name} does not cover {JOINT_NAMES} "
            f"(names {names}, {arr.size} values)"
        )
    return arr[[index[n] for n in JOINT_NAMES]]


def load_run(path: str | Path, progress: bool = False) -> BagRun:
    """Decode a closed bag (``TruncatedBagError`` otherwise) into a ``BagRun``; raises ``BagError`` if it has
    no state (/odom and /joint_states of the same stamp). ``progress``: a tqdm bar on stderr."""
    odom: dict[int, tuple[list[float], ...]] = {}
    joints: dict[int, tuple[FloatArray, FloatArray]] = {}
    cols: dict[str, list] = {
        k: []
        for k in (
            "cmd_t",
            "cmd",
            "cmdvel_t",
            "cmdvel",
            "push_t",
            "push",
            "phase_t",
            "stance",
            "fh_t",
            "fh",
            "zmp_t",
            "zmp",
            "plans",
            "sw_t",
            "sw_leg",
            "sw_pos",
            "k_t",
            "f_t",
            "f",
        )
    }
    last_gain = None
    mu = math.nan
    messages = read_messages(path)
    if progress:
        import sys

        from tqdm import tqdm

        from anymal_lqr.bags.storage import summarize

        messages = tqdm(
            messages,
            total=summarize(path).message_count,
            desc="reading bag",
            unit="msg",
            file=sys.stderr,
            leave=False,
        )
    for m in messages:
        msg, topic = m.msg, m.topic
        if topic == msgs_schema.ODOM:
            p = msg.pose.pose
            key = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            odom[key] = (
                _xyz(p.position),
                [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w],
                _xyz(msg.twist.twist.linear),
                _xyz(msg.twist.twist.angular),
            )
        elif topic == msgs_schema.JOINT_STATES:
            key = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            t = key / 1e9
            joints[key] = (
                _joint_values(list(msg.name), msg.position, "position", t),
                _joint_values(list(msg.name), msg.velocity, "velocity", t),
            )
        elif topic == msgs_schema.MPC_COMMAND:
            cols["cmd_t"].append(_stamp_s(msg.header.stamp))
            cols["cmd"].append([msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z])
        elif topic == msgs_schema.CMD_VEL:
            cols["cmdvel_t"].append(m.log_time_ns / 1e9)
            cols["cmdvel"].append([msg.linear.x, msg.linear.y, msg.angular.z])
        elif topic == msgs_schema.PUSH:
            cols["push_t"].append(m.log_time_ns / 1e9)
            cols["push"].append(_xyz(msg.wrench.force))
        elif topic == msgs_schema.GAIT_PHASE:
            d = np.asarray(msg.data)
            cols["phase_t"].append(float(d[0]))
            cols["stance"].append(d[1:5] > 0.5)
        elif topic == msgs_schema.FOOTHOLDS:
            cols["fh_t"].append(_stamp_s(msg.header.stamp))
            cols["fh"].append([_xyz(pose.position) for pose in msg.poses])
        elif topic == msgs_schema.ZMP_PLAN:
            pts = np.array([_xyz(pose.position)[:2] for pose in msg.poses]).reshape(-1, 2)
            cols["zmp_t"].append(_stamp_s(msg.header.stamp))
            cols["zmp"].append(pts[0])
            cols["plans"].append(pts[1:])
        elif topic == msgs_schema.REFERENCE:
            t = _stamp_s(msg.header.stamp)
            transforms = msg.points[0].transforms if msg.points else []
            if len(transforms) != len(msg.joint_names):
                raise BagError(
                    f"{msgs_schema.REFERENCE} at t={t:.4f} s has "
                    f"{len(msg.joint_names)} joints but {len(transforms)} transforms"
                )
            for name, transform in zip(msg.joint_names, transforms, strict=True):
                if name not in FOOT_FRAME_NAMES:
                    continue  # the base
                cols["sw_t"].append(t)
                cols["sw_leg"].append(FOOT_FRAME_NAMES.index(name))
                cols["sw_pos"].append(_xyz(transform.translation))
        elif topic == msgs_schema.LQR_GAIN:
            d = np.asarray(msg.data)
            cols["k_t"].append(float(d[0]))
            rows, cols_k = (dim.size for dim in msg.layout.dim)
            if (rows, cols_k) != GAIN_SHAPE or d.size != msg.layout.data_offset + rows * cols_k:
                raise BagError(
                    f"/controller/lqr_gain at t={d[0]:.4f} s has layout {rows}x{cols_k}, expected {GAIN_SHAPE}"
                )
            last_gain = d[msg.layout.data_offset :].reshape(GAIN_SHAPE)
        elif topic == msgs_schema.CONTACT_FORCES:
            d = np.asarray(msg.data)
            cols["f_t"].append(float(d[0]))
            mu = float(d[1])
            cols["f"].append(d[msg.layout.data_offset :].reshape(4, 3))
    keys = sorted(set(odom) & set(joints))
    if not keys:
        raise BagError(
            f"bag {path} has no state: it needs /odom and /joint_states messages with the same stamps"
        )
    states = StateSeries(
        time_s=np.array(keys, dtype=np.float64) / 1e9,
        base_position_world=np.array([odom[k][0] for k in keys]),
        base_quaternion_xyzw=np.array([odom[k][1] for k in keys]),
        base_linear_velocity_body=np.array([odom[k][2] for k in keys]),
        base_angular_velocity_body=np.array([odom[k][3] for k in keys]),
        joint_position=np.array([joints[k][0] for k in keys]).reshape(-1, NUM_JOINTS),
        joint_velocity=np.array([joints[k][1] for k in keys]).reshape(-1, NUM_JOINTS),
    )

    def arr(name: str, shape: tuple[int, ...]) -> FloatArray:
        return np.array(cols[name], dtype=np.float64).reshape(-1, *shape)

    def sort_by(t_name: str, *names: str) -> None:
        order = np.argsort(np.asarray(cols[t_name]), kind="stable")
        for n in (t_name, *names):
            cols[n] = [cols[n][i] for i in order]

    for group in (
        ("cmd_t", "cmd"),
        ("phase_t", "stance"),
        ("fh_t", "fh"),
        ("zmp_t", "zmp", "plans"),
        ("sw_t", "sw_leg", "sw_pos"),
        ("f_t", "f"),
    ):
        sort_by(*group)
    return BagRun(
        path=Path(path),
        states=states,
        command_time_s=arr("cmd_t", ()),
        command=arr("cmd", (3,)),
        cmd_vel_time_s=arr("cmdvel_t", ()),
        cmd_vel=arr("cmdvel", (3,)),
        push_time_s=arr("push_t", ()),
        push_force_world_n=arr("push", (3,)),
        phase_time_s=arr("phase_t", ()),
        stance=np.array(cols["stance"], dtype=bool).reshape(-1, 4),
        foothold_time_s=arr("fh_t", ()),
        footholds_world=arr("fh", (4, 3)),
        zmp_time_s=arr("zmp_t", ()),
        current_zmp_world=arr("zmp", (2,)),
        zmp_plans_world=cols["plans"],
        swing_time_s=arr("sw_t", ()),
        swing_leg=np.array(cols["sw_leg"], dtype=np.int64),
        swing_position_world=arr("sw_pos", (3,)),
        gain_time_s=arr("k_t", ()),
        last_gain=last_gain,
        force_time_s=arr("f_t", ()),
        contact_forces_world_n=arr("f", (4, 3)),
        friction_coefficient=mu,
    )


def touchdowns(run: BagRun) -> list[tuple[int, float, FloatArray]]:
    """(leg, time_s, foothold (3,)) at each touchdown: the Eq. (10) foothold of the last swing cycle before a
    leg's stance flag turns on, read from /footstep_mpc/footholds at the same stamps as /footstep_mpc/gait_phase."""
    if len(run.phase_time_s) < 2 or len(run.foothold_time_s) == 0:
        return []
    index = {round(t * 1e9): i for i, t in enumerate(run.foothold_time_s)}
    out = []
    for k in range(1, len(run.phase_time_s)):
        for leg in range(4):
            if run.stance[k, leg] and not run.stance[k - 1, leg]:
                i = index.get(round(run.phase_time_s[k - 1] * 1e9))
                if i is not None:
                    out.append((leg, float(run.phase_time_s[k]), run.footholds_world[i, leg].copy()))
    return out
