"""Message <-> core-type conversions of time, the robot state, the velocity command and the IMU; with
``nodes.wire.plan_messages`` (the plan and reference topics) the only place that knows both ROS messages and
anymal_lqr types.

Layouts follow ``msgs_schema/topics.yaml``. Every ``*_from_msg`` validates what it reads and raises
``MessageError`` naming the topic field, so bad data never reaches the core.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeVar

import numpy as np
import pinocchio as pin
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist, TwistStamped, Vector3
from nav_msgs.msg import Odometry
from numpy.typing import NDArray
from sensor_msgs.msg import Imu, JointState

import msgs_schema
from anymal_lqr.errors import AnymalLqrError
from anymal_lqr.estimation.measurements import ImuReading
from anymal_lqr.model import JOINT_NAMES, RobotModel, RobotState
from anymal_lqr.planning.planner import VelocityCommand
from nodes.wire import cdr, cdr_read

FloatArray = NDArray[np.float64]
SCHEMA = msgs_schema.load()
WORLD = SCHEMA.world_frame
BASE = SCHEMA.base_frame
QUATERNION_NORM_TOLERANCE = 1e-4
"""|‖q‖ - 1| above this rejects an orientation (Odometry, Imu). float32 round-off of a unit quaternion is
~1e-7; 1e-4 changes a rotation matrix by at most 2e-4 (the quaternion is used as sent, not renormalised,
so a float64 unit quaternion reaches the core bit-exactly)."""


class MessageError(AnymalLqrError, ValueError):
    """A message does not follow the schema; the text names the field."""


# ---------------------------------------------------------------------------------------------- time
def time_to_key(time_s: float) -> int:
    """Simulated time -> integer nanoseconds (``stamp_key`` of ``time_to_msg``, without building a stamp)."""
    return int(round(time_s * 1e9))


def time_to_msg(time_s: float) -> Time:
    """Simulated time -> stamp, exact for multiples of 2.5 ms below ~2^31 s (integer nanoseconds)."""
    return stamp_from_key(time_to_key(time_s))


def time_from_msg(stamp: Time) -> float:
    """Stamp -> seconds, computed as integer nanoseconds / 1e9 (as ``anymal_lqr.sim.loop.cycle_time_s``)."""
    return stamp_key(stamp) / 1e9


def stamp_from_key(key_ns: int) -> Time:
    """Integer nanoseconds -> stamp (the inverse of ``stamp_key``)."""
    return Time(sec=key_ns // 1_000_000_000, nanosec=key_ns % 1_000_000_000)


def stamp_key(stamp: Time) -> int:
    """Integer nanoseconds, to match messages of one cycle exactly."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def raw_stamp_key(data: bytes) -> int:
    """``stamp_key`` of a serialised header-first message (JointState, Odometry, ...) without deserialising it."""
    return _decoded(cdr_read.header_stamp_ns, data)


def _finite(name: str, values: FloatArray) -> FloatArray:
    if not np.isfinite(values).all():
        raise MessageError(f"{name} contains non-finite values {values}")
    return values


def _unit_quaternion(name: str, quat_xyzw: FloatArray) -> FloatArray:
    _finite(name, quat_xyzw)
    norm = float(np.linalg.norm(quat_xyzw))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise MessageError(f"{name} has norm {norm:.6g}, not 1 within {QUATERNION_NORM_TOLERANCE}")
    return quat_xyzw


def _vec(v: Vector3) -> FloatArray:
    return np.array([v.x, v.y, v.z])


def _set_vec(target: Vector3, values: FloatArray) -> None:
    target.x, target.y, target.z = (float(values[0]), float(values[1]), float(values[2]))


# ---------------------------------------------------------------------------------------------- state
def state_to_msgs(state: RobotState, time_s: float, applied_torque: FloatArray) -> tuple[JointState, Odometry]:
    """``RobotState`` -> (/joint_states, /odom)."""
    stamp = time_to_msg(time_s)
    joints = JointState()
    joints.header.stamp = stamp
    joints.header.frame_id = BASE
    joints.name = list(JOINT_NAMES)
    joints.position = state.joint_position.tolist()
    joints.velocity = state.joint_velocity.tolist()
    joints.effort = np.asarray(applied_torque, dtype=np.float64).tolist()
    odom = Odometry()
    odom.header.stamp = stamp
    odom.header.frame_id = WORLD
    odom.child_frame_id = BASE
    p = odom.pose.pose
    p.position.x, p.position.y, p.position.z = (float(x) for x in state.base_position_world)
    q = state.base_quaternion_xyzw
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(x) for x in q)
    _set_vec(odom.twist.twist.linear, state.base_rotation.T @ state.base_linear_velocity_world)
    _set_vec(odom.twist.twist.angular, state.base_angular_velocity_body)
    return joints, odom


def _joint_values(names: list[str] | tuple[str, ...], values: object, field: str) -> FloatArray:
    """``values`` (one per name) in ``JOINT_NAMES`` order, matched by name; validated."""
    values = np.asarray(values, dtype=np.float64)
    if len(names) != len(values):
        raise MessageError(f"JointState has {len(names)} names but {len(values)} {field} values")
    index = {name: i for i, name in enumerate(names)}
    missing = [n for n in JOINT_NAMES if n not in index]
    if missing:
        raise MessageError(f"JointState.name lacks joints {missing}")
    return _finite(f"JointState.{field}", values[[index[n] for n in JOINT_NAMES]])


def joints_from_msg(msg: JointState, field: str = "effort") -> FloatArray:
    """Values of ``field`` (position, velocity or effort) in ``JOINT_NAMES`` order, matched by name."""
    return _joint_values(msg.name, getattr(msg, field), field)


def _robot_state(names: list[str] | tuple[str, ...], joint_position: object, joint_velocity: object,
                 position: FloatArray, quat: FloatArray, lin_body: FloatArray, ang_body: FloatArray) -> RobotState:
    """The validated ``RobotState`` of (/joint_states, /odom) fields, however they were read."""
    _unit_quaternion("Odometry.pose.pose.orientation", quat)
    rotation = pin.Quaternion(quat[3], quat[0], quat[1], quat[2]).normalized().toRotationMatrix()
    lin_body = _finite("Odometry.twist.twist.linear", lin_body)
    try:
        return RobotState(
            base_position_world=_finite("Odometry.pose.pose.position", position),
            base_quaternion_xyzw=quat,
            base_linear_velocity_world=rotation @ lin_body,
            base_angular_velocity_body=_finite("Odometry.twist.twist.angular", ang_body),
            joint_position=_joint_values(names, joint_position, "position"),
            joint_velocity=_joint_values(names, joint_velocity, "velocity"),
        )
    except AnymalLqrError as exc:
        raise MessageError(str(exc)) from exc


def state_from_msgs(joints: JointState, odom: Odometry) -> RobotState:
    """(/joint_states, /odom) -> ``RobotState``."""
    p = odom.pose.pose
    return _robot_state(
        joints.name, joints.position, joints.velocity, np.array([p.position.x, p.position.y, p.position.z]),
        np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]),
        _vec(odom.twist.twist.linear), _vec(odom.twist.twist.angular),
    )


def _pinocchio(robot: RobotModel, state: RobotState, lin_body: FloatArray) -> tuple[FloatArray, FloatArray]:
    q, v = robot.to_pinocchio(state)
    q[3:7] = state.base_quaternion_xyzw
    v[0:3] = lin_body
    return q, v


def pinocchio_from_msgs(robot: RobotModel, joints: JointState, odom: Odometry) -> tuple[FloatArray, FloatArray]:
    """(/joint_states, /odom) -> Pinocchio (q, v), bit-identical to ``robot.to_pinocchio`` of the emulator's state.

    /odom carries the body-frame linear velocity R^T v_world that ``to_pinocchio`` computes, so no
    rotation is applied here (validated like ``state_from_msgs``).
    """
    return _pinocchio(robot, state_from_msgs(joints, odom), _vec(odom.twist.twist.linear))


# ---------------------------------------------------------------------------------------------- the 400 Hz streams as
# CDR bytes
_STATE_JOINTS_CDR = cdr.JointStateEncoder(BASE, JOINT_NAMES, (len(JOINT_NAMES),) * 3)
_TORQUE_CDR = cdr.JointStateEncoder(BASE, JOINT_NAMES, (0, 0, len(JOINT_NAMES)))
_ODOM_CDR = cdr.OdometryEncoder(WORLD, BASE)


def state_to_cdr(state: RobotState, time_s: float, applied_torque: FloatArray) -> tuple[bytes, bytes]:
    """``state_to_msgs`` serialised (/joint_states, /odom): the same messages, written without rclpy."""
    key = time_to_key(time_s)
    joints = _STATE_JOINTS_CDR.encode(key, state.joint_position, state.joint_velocity, applied_torque)
    odom = _ODOM_CDR.encode(key, state.base_position_world, state.base_quaternion_xyzw,
                            state.base_rotation.T @ state.base_linear_velocity_world, state.base_angular_velocity_body)
    return joints, odom


UNMEASURED_VARIANCE = -1.0
"""A pose-covariance diagonal entry of -1: that quantity is not measured (REP-145's convention for
sensor_msgs/Imu). The state estimator writes it for the orientation when its IMU is stale."""


def estimate_to_cdr(state: RobotState, time_s: float, position_std_m: FloatArray, velocity_std_mps: FloatArray,
                    orientation_measured: bool) -> bytes:
    """/odom of a state estimate: ``state_to_cdr``'s base with the estimate's variances on the covariance diagonals
    (position, and the linear velocity in the base frame), the orientation's -1 if it is not measured."""
    rotation = state.base_rotation
    pose_variance = np.zeros(6)
    pose_variance[0:3] = np.square(position_std_m)
    if not orientation_measured:
        pose_variance[3:6] = UNMEASURED_VARIANCE
    twist_variance = np.zeros(6)
    twist_variance[0:3] = np.diagonal(rotation.T @ np.diag(np.square(velocity_std_mps)) @ rotation)
    return _ODOM_CDR.encode(time_to_key(time_s), state.base_position_world, state.base_quaternion_xyzw,
                            rotation.T @ state.base_linear_velocity_world, state.base_angular_velocity_body,
                            pose_variance, twist_variance)


def orientation_measured(odom: bytes) -> bool:
    """False if a serialised /odom marks its orientation as not measured (``UNMEASURED_VARIANCE``)."""
    return not bool(np.any(_decoded(cdr_read.decode_odometry, odom).pose_variance[3:6] < 0.0))


def clock_to_cdr(time_s: float) -> bytes:
    """rosgraph_msgs/Clock of ``time_s``, serialised."""
    return cdr.encode_clock(time_to_key(time_s))


def torque_to_cdr(torque: FloatArray, stamp: Time) -> bytes:
    """``torque_to_msg`` serialised."""
    return _TORQUE_CDR.encode(stamp_key(stamp), (), (), torque)


_Decoded = TypeVar("_Decoded")


def _decoded(decode: Callable[[bytes], _Decoded], data: bytes) -> _Decoded:
    """``decode(data)``, a malformed message raising MessageError (as every ``*_from_msg``)."""
    try:
        return decode(data)
    except cdr.CdrError as exc:
        raise MessageError(str(exc)) from exc


STATE_CACHE_SIZE = 4
"""Decoded states a process keeps (``pinocchio_from_state``): the nodes of a container read the same few."""
_state_cache: dict[tuple[bytes, bytes], tuple[FloatArray, FloatArray]] = {}


def pinocchio_from_state(robot: RobotModel, joints: JointState | bytes, odom: Odometry | bytes
                         ) -> tuple[FloatArray, FloatArray]:
    """Pinocchio (q, v) of a state as messages or as their CDR bytes (realtime samplers keep bytes).

    CDR bytes are decoded once per process: the nodes of a container that read the same state (the same bytes)
    get copies of the first decode. Bytes that do not decode raise each time (nothing is cached for them)."""
    if isinstance(joints, bytes) and isinstance(odom, bytes):
        key = (joints, odom)
        cached = _state_cache.get(key)
        if cached is None:
            cached = pinocchio_from_cdr(robot, joints, odom)
            if len(_state_cache) >= STATE_CACHE_SIZE:  # the oldest goes (pop: another thread may have taken it)
                _state_cache.pop(next(iter(_state_cache), key), None)
            _state_cache[key] = cached
        return cached[0].copy(), cached[1].copy()
    if isinstance(joints, bytes) or isinstance(odom, bytes):
        raise MessageError("a state's /joint_states and /odom must both be messages or both be CDR bytes")
    return pinocchio_from_msgs(robot, joints, odom)


def header_stamp(msg: Odometry | JointState | bytes) -> Time:
    """``header.stamp`` of a header-first message or of its CDR bytes."""
    return stamp_from_key(raw_stamp_key(msg)) if isinstance(msg, bytes) else msg.header.stamp


def joints_from_cdr(data: bytes, field: str = "effort") -> tuple[int, FloatArray]:
    """(stamp_key, values of ``field`` in ``JOINT_NAMES`` order) of a serialised JointState (``joints_from_msg``)."""
    msg = _decoded(cdr_read.decode_joint_state, data)
    return msg.stamp_ns, _joint_values(msg.names, getattr(msg, field), field)


def _decoded_state(joints: bytes, odom: bytes) -> tuple[cdr_read.JointStateData, cdr_read.OdometryData]:
    return _decoded(cdr_read.decode_joint_state, joints), _decoded(cdr_read.decode_odometry, odom)


def _robot_state_of(j: cdr_read.JointStateData, o: cdr_read.OdometryData) -> RobotState:
    return _robot_state(j.names, j.position, j.velocity, o.position, o.orientation_xyzw, o.linear, o.angular)


def pinocchio_from_cdr(robot: RobotModel, joints: bytes, odom: bytes) -> tuple[FloatArray, FloatArray]:
    """``pinocchio_from_msgs`` of serialised (/joint_states, /odom), validated the same way.

    A state in ``JOINT_NAMES`` order with finite values and a unit quaternion (every state the emulator
    sends) is assembled directly, without the intermediate ``RobotState``: that took more of a planner
    node's cycle than its stage (py-spy). Anything else takes the general path, whose errors name the field."""
    j, o = _decoded_state(joints, odom)
    quaternion = o.orientation_xyzw
    # A finite sum has no inf or NaN term; the norm is np.linalg.norm's arithmetic (the root of the dot product).
    if (j.names == JOINT_NAMES and len(j.position) == len(j.velocity) == len(JOINT_NAMES)
            and math.isfinite(float(j.position.sum()) + float(j.velocity.sum()) + float(o.position.sum())
                              + float(quaternion.sum()) + float(o.linear.sum()) + float(o.angular.sum()))
            and abs(math.sqrt(float(quaternion @ quaternion)) - 1.0) <= QUATERNION_NORM_TOLERANCE):
        q = np.concatenate((o.position, o.orientation_xyzw, robot.joints_to_pinocchio(j.position)))
        v = np.concatenate((o.linear, o.angular, robot.joints_to_pinocchio(j.velocity)))
        return q, v
    return _pinocchio(robot, _robot_state_of(j, o), o.linear)


def state_from_cdr(joints: bytes, odom: bytes) -> RobotState:
    """``state_from_msgs`` of serialised (/joint_states, /odom), validated the same way."""
    return _robot_state_of(*_decoded_state(joints, odom))


def base_state_from_cdr(odom: bytes) -> RobotState:
    """The base of a serialised /odom as a ``RobotState`` (joints zero), validated as ``state_from_cdr``."""
    o = _decoded(cdr_read.decode_odometry, odom)
    return _robot_state(JOINT_NAMES, np.zeros(len(JOINT_NAMES)), np.zeros(len(JOINT_NAMES)), o.position,
                        o.orientation_xyzw, o.linear, o.angular)


def imu_to_msg(orientation_xyzw: FloatArray, gyro: FloatArray, accel: FloatArray, time_s: float) -> Imu:
    msg = Imu()
    msg.header.stamp = time_to_msg(time_s)
    msg.header.frame_id = BASE
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(x) for x in orientation_xyzw)
    _set_vec(msg.angular_velocity, gyro)
    _set_vec(msg.linear_acceleration, accel)
    return msg


def imu_to_cdr(orientation_xyzw: FloatArray, gyro: FloatArray, accel: FloatArray, time_s: float) -> bytes:
    """``imu_to_msg`` serialised."""
    return cdr.encode_imu(time_to_key(time_s), BASE, orientation_xyzw, gyro, accel)


def imu_from_msg(msg: Imu | bytes, checked: bool = True) -> ImuReading:
    """/imu/data (the message or its CDR bytes) -> ``ImuReading``; a non-finite field or a non-unit orientation
    raises MessageError, unless ``checked`` is False (the state estimator checks its input itself and counts what
    it rejects). Bytes that are not an Imu raise MessageError either way."""
    if isinstance(msg, bytes):
        data = _decoded(cdr_read.decode_imu, msg)
        quat, gyro, accel = data.orientation_xyzw, data.angular_velocity, data.linear_acceleration
    else:
        quat = np.array([msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w])
        gyro, accel = _vec(msg.angular_velocity), _vec(msg.linear_acceleration)
    if not checked:
        return ImuReading(quat, gyro, accel)
    return ImuReading(
        orientation_xyzw=_unit_quaternion("Imu.orientation", quat),
        angular_velocity_body=_finite("Imu.angular_velocity", gyro),
        linear_acceleration_body=_finite("Imu.linear_acceleration", accel),
    )


def torque_to_msg(torque: FloatArray, stamp: Time) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = BASE
    msg.name = list(JOINT_NAMES)
    msg.effort = np.asarray(torque, dtype=np.float64).tolist()
    return msg


# ---------------------------------------------------------------------------------------------- command
def command_from_twist(msg: Twist) -> VelocityCommand:
    """Twist (heading frame) -> ``VelocityCommand``; non-finite values raise MessageError naming the field."""
    return _command(msg.linear.x, msg.linear.y, msg.angular.z)


def _command(vx: float, vy: float, yaw_rate: float) -> VelocityCommand:
    for name, value in (("linear.x", vx), ("linear.y", vy), ("angular.z", yaw_rate)):
        if not math.isfinite(value):
            raise MessageError(f"cmd_vel.{name}={value} is not finite")
    return VelocityCommand(float(vx), float(vy), float(yaw_rate))


def twist_from_command(command: VelocityCommand) -> Twist:
    """``VelocityCommand`` -> Twist (heading frame): linear.x, linear.y [m/s], angular.z [rad/s], others 0."""
    msg = Twist()
    msg.linear.x, msg.linear.y, msg.angular.z = float(command.vx), float(command.vy), float(command.yaw_rate)
    return msg


def command_to_msg(command: VelocityCommand, stamp: Time) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = BASE
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z = command.vx, command.vy, command.yaw_rate
    return msg


def command_to_cdr(command: VelocityCommand, stamp: Time) -> bytes:
    """``command_to_msg`` serialised."""
    return cdr.encode_vector6_stamped(stamp_key(stamp), BASE, (command.vx, command.vy, 0.0),
                                      (0.0, 0.0, command.yaw_rate))


def command_from_stamped(msg: TwistStamped | bytes) -> VelocityCommand:
    """/footstep_mpc/command (a message or its CDR bytes) -> ``VelocityCommand``, validated as
    ``command_from_twist``."""
    if isinstance(msg, bytes):
        data = _decoded(cdr_read.decode_vector6_stamped, msg)
        return _command(data.linear[0], data.linear[1], data.angular[2])
    return command_from_twist(msg.twist)
