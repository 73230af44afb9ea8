"""Message <-> core-type conversions of the plan and reference topics: the gait phase, K and the contact
forces (Float64MultiArray, element 0 the stamp), the footholds and ZMP plan (PoseArray), the swing references
(MultiDOFJointTrajectory) and the base reference (Odometry + AccelStamped), as messages and as CDR bytes.

The state, time and command conversions, and the validation helpers both halves share, are
``nodes.conversions``. Layouts follow ``msgs_schema/topics.yaml``; every ``*_from_msg`` raises
``MessageError`` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import AccelStamped, Pose, PoseArray, Transform, Twist
from nav_msgs.msg import Odometry
from numpy.typing import NDArray
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from anymal_lqr.model import FOOT_FRAME_NAMES, LEGS, Leg
from anymal_lqr.planning.gait import GaitName, GaitPhase
from anymal_lqr.planning.planner import desired_orientation_xyzw, orientation_rpy
from anymal_lqr.planning.swing import FootReference
from nodes import cdr
from nodes.conversions import WORLD, MessageError, _decoded, _finite, _set_vec, _vec, stamp_key

FloatArray = NDArray[np.float64]
GAIT_PHASE_SIZE = 12
GAIT_CODES = tuple(GaitName)
GAIN_ROWS, GAIN_COLS = 18, 12


# ---------------------------------------------------------------------------------------------- arrays
@dataclass(frozen=True)
class _ArrayLayout:
    """A Float64MultiArray's layout: (label, size, stride) per dimension and data_offset; element 0 of its
    data is the stamp (see the schema)."""

    dims: tuple[tuple[str, int, int], ...]
    data_offset: int

    def to_msg(self, stamp_s: float, values: FloatArray) -> Float64MultiArray:
        msg = Float64MultiArray()
        msg.layout.data_offset = self.data_offset
        msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride) for label, size, stride in self.dims]
        msg.data = [float(stamp_s), *np.asarray(values, dtype=np.float64).ravel().tolist()]
        return msg

    def to_cdr(self, stamp_s: float, values: FloatArray) -> bytes:
        """``to_msg`` serialised."""
        return cdr.encode_float64_array(self.dims, self.data_offset,
                                        np.r_[float(stamp_s), np.asarray(values, dtype=np.float64).ravel()])


_GAIT_PHASE_LAYOUT = _ArrayLayout((("gait_phase", GAIT_PHASE_SIZE, GAIT_PHASE_SIZE),), 0)


def _gait_phase_values(phase: GaitPhase) -> FloatArray:
    return np.array([
        *phase.stance.astype(np.float64), float(phase.support_sign), phase.remaining_swing_s, phase.swing_elapsed_s,
        float(phase.step_index), math.nan if phase.transition_fraction is None else phase.transition_fraction,
        phase.swing_duration_s, float(GAIT_CODES.index(phase.gait)),
    ])


def gait_phase_to_msg(phase: GaitPhase, stamp_s: float) -> Float64MultiArray:
    return _GAIT_PHASE_LAYOUT.to_msg(stamp_s, _gait_phase_values(phase))


def gait_phase_to_cdr(phase: GaitPhase, stamp_s: float) -> bytes:
    """``gait_phase_to_msg`` serialised."""
    return _GAIT_PHASE_LAYOUT.to_cdr(stamp_s, _gait_phase_values(phase))


def _array_data(msg: Float64MultiArray | bytes) -> FloatArray:
    if isinstance(msg, bytes):
        return _decoded(cdr.decode_float64_array_data, msg)
    return np.asarray(msg.data, dtype=np.float64)


def gait_phase_from_msg(msg: Float64MultiArray | bytes) -> tuple[float, GaitPhase]:
    """-> (stamp_s, phase), from the message or its CDR bytes."""
    d = _array_data(msg)
    if d.shape != (GAIT_PHASE_SIZE,):
        raise MessageError(f"gait_phase has {d.size} elements, expected {GAIT_PHASE_SIZE}")
    stance = d[1:5] > 0.5
    swing = tuple(leg for leg in LEGS if not stance[int(leg)])
    fraction = None if math.isnan(d[9]) else float(d[9])
    code = int(d[11])
    if not 0 <= code < len(GAIT_CODES):
        raise MessageError(f"gait_phase gait code {d[11]} is not one of 0..{len(GAIT_CODES) - 1}")
    phase = GaitPhase(stance, swing, int(d[5]), float(d[6]), float(d[7]), int(d[8]), fraction, float(d[10]),
                      GAIT_CODES[code])
    return float(d[0]), phase


_GAIN_LAYOUT = _ArrayLayout(
    (("generalized_force: base x y z wx wy wz, then joint_order", GAIN_ROWS, GAIN_ROWS * GAIN_COLS),
     ("state: x y z roll pitch yaw vx vy vz wx wy wz", GAIN_COLS, GAIN_COLS)), 1)


def gain_to_msg(gain: FloatArray, stamp_s: float) -> Float64MultiArray:
    return _GAIN_LAYOUT.to_msg(stamp_s, gain)


def gain_to_cdr(gain: FloatArray, stamp_s: float) -> bytes:
    """``gain_to_msg`` serialised."""
    return _GAIN_LAYOUT.to_cdr(stamp_s, gain)


def gain_from_msg(msg: Float64MultiArray) -> tuple[float, FloatArray]:
    d = np.asarray(msg.data, dtype=np.float64)
    if d.size != 1 + GAIN_ROWS * GAIN_COLS:
        raise MessageError(f"lqr_gain has {d.size} elements, expected {1 + GAIN_ROWS * GAIN_COLS}")
    return float(d[0]), d[1:].reshape(GAIN_ROWS, GAIN_COLS)


_CONTACT_FORCES_LAYOUT = _ArrayLayout((("leg: LF RF LH RH", len(LEGS), 3 * len(LEGS)),
                                       ("force_odom: fx fy fz [N]", 3, 3)), 2)


def _contact_force_values(forces: FloatArray, stance: NDArray[np.bool_], friction_coefficient: float) -> FloatArray:
    per_leg = np.full((len(LEGS), 3), np.nan)
    per_leg[np.asarray(stance, dtype=bool)] = np.asarray(forces, dtype=np.float64).reshape(-1, 3)
    return np.r_[friction_coefficient, per_leg.ravel()]


def contact_forces_to_msg(forces: FloatArray, stance: NDArray[np.bool_], friction_coefficient: float,
                          stamp_s: float) -> Float64MultiArray:
    """Stance forces (k, 3) in leg order of the stance legs -> the 4x3 /controller/contact_forces layout
    (NaN rows for swing legs, mu at element 1)."""
    return _CONTACT_FORCES_LAYOUT.to_msg(stamp_s, _contact_force_values(forces, stance, friction_coefficient))


def contact_forces_to_cdr(forces: FloatArray, stance: NDArray[np.bool_], friction_coefficient: float,
                          stamp_s: float) -> bytes:
    """``contact_forces_to_msg`` serialised."""
    return _CONTACT_FORCES_LAYOUT.to_cdr(stamp_s, _contact_force_values(forces, stance, friction_coefficient))


def contact_forces_from_msg(msg: Float64MultiArray | bytes) -> tuple[float, float, FloatArray]:
    """-> (stamp_s, friction coefficient, (4, 3) forces in leg order, NaN rows for swing legs)."""
    d = _array_data(msg)
    if d.size != 2 + 3 * len(LEGS):
        raise MessageError(f"contact_forces has {d.size} elements, expected {2 + 3 * len(LEGS)}")
    return float(d[0]), float(d[1]), d[2:].reshape(len(LEGS), 3).copy()


# ---------------------------------------------------------------------------------------------- plans
def _points_to_pose_array(points: FloatArray, stamp: Time) -> PoseArray:
    msg = PoseArray()
    msg.header.stamp = stamp
    msg.header.frame_id = WORLD
    for p in points:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(p[0]), float(p[1]), float(p[2]))
        pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def _pose_array_points(msg: PoseArray | bytes, name: str) -> FloatArray:
    """The poses' positions (n, 3) of a PoseArray or of its CDR bytes, finite."""
    if isinstance(msg, bytes):
        pts = _decoded(cdr.decode_pose_array, msg).positions
    else:
        pts = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses],
                       dtype=np.float64).reshape(-1, 3)
    return _finite(f"{name}.poses", pts)


def footholds_to_msg(footholds_world: FloatArray, stamp: Time) -> PoseArray:
    return _points_to_pose_array(footholds_world, stamp)


def footholds_to_cdr(footholds_world: FloatArray, stamp: Time) -> bytes:
    """``footholds_to_msg`` serialised."""
    return cdr.encode_pose_array(stamp_key(stamp), WORLD, footholds_world)


def footholds_from_msg(msg: PoseArray | bytes) -> FloatArray:
    pts = _pose_array_points(msg, "footholds")
    if pts.shape != (4, 3):
        raise MessageError(f"footholds has {len(pts)} poses, expected 4 (leg order LF, RF, LH, RH)")
    return pts


def _zmp_points(current_zmp: FloatArray, zmp_plan: FloatArray, ground_height_m: float) -> FloatArray:
    pts = np.vstack([current_zmp.reshape(1, 2), zmp_plan.reshape(-1, 2)])
    return np.column_stack([pts, np.full(len(pts), ground_height_m)])


def zmp_plan_to_msg(current_zmp: FloatArray, zmp_plan: FloatArray, ground_height_m: float, stamp: Time) -> PoseArray:
    return _points_to_pose_array(_zmp_points(current_zmp, zmp_plan, ground_height_m), stamp)


def zmp_plan_to_cdr(current_zmp: FloatArray, zmp_plan: FloatArray, ground_height_m: float, stamp: Time) -> bytes:
    """``zmp_plan_to_msg`` serialised."""
    return cdr.encode_pose_array(stamp_key(stamp), WORLD, _zmp_points(current_zmp, zmp_plan, ground_height_m))


def zmp_plan_from_msg(msg: PoseArray | bytes) -> tuple[FloatArray, FloatArray, float]:
    """-> (current ZMP p0 (2,), plan p1..pN (N, 2), ground height)."""
    pts = _pose_array_points(msg, "zmp_plan")
    if len(pts) < 1:
        raise MessageError("zmp_plan has no poses; poses[0] must be the current ZMP")
    return pts[0, :2].copy(), pts[1:, :2].copy(), float(pts[0, 2])


def swing_to_msg(references: dict[Leg, FootReference], stamp: Time, dt_s: float) -> MultiDOFJointTrajectory:
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = stamp
    msg.header.frame_id = WORLD
    point = MultiDOFJointTrajectoryPoint()
    ns = int(round(dt_s * 1e9))
    point.time_from_start = Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    for leg, ref in references.items():
        msg.joint_names.append(FOOT_FRAME_NAMES[int(leg)])
        transform = Transform()
        _set_vec(transform.translation, ref.position)
        transform.rotation.w = 1.0
        vel, acc = Twist(), Twist()
        _set_vec(vel.linear, ref.velocity)
        _set_vec(acc.linear, ref.acceleration)
        point.transforms.append(transform)
        point.velocities.append(vel)
        point.accelerations.append(acc)
    msg.points = [point]
    return msg


def swing_to_cdr(references: dict[Leg, FootReference], stamp: Time, dt_s: float) -> bytes:
    """``swing_to_msg`` serialised."""
    refs = list(references.items())
    rows = [np.array([getattr(ref, f) for _, ref in refs], dtype=np.float64).reshape(-1, 3)
            for f in ("position", "velocity", "acceleration")]
    return cdr.encode_multi_dof_point(stamp_key(stamp), WORLD, tuple(FOOT_FRAME_NAMES[int(leg)] for leg, _ in refs),
                                      *rows, int(round(dt_s * 1e9)))


def swing_from_msg(msg: MultiDOFJointTrajectory | bytes) -> dict[Leg, FootReference]:
    """/trajectory_generator/swing_references (a message or its CDR bytes) -> the swing-foot references."""
    if isinstance(msg, bytes):
        data = _decoded(cdr.decode_multi_dof_trajectory, msg)
        names, points = data.joint_names, [(p.transforms[:, :3], p.velocities[:, :3], p.accelerations[:, :3])
                                           for p in data.points]
    else:
        names = tuple(msg.joint_names)
        points = [(np.array([_vec(t.translation) for t in p.transforms]).reshape(-1, 3),
                   np.array([_vec(t.linear) for t in p.velocities]).reshape(-1, 3),
                   np.array([_vec(t.linear) for t in p.accelerations]).reshape(-1, 3)) for p in msg.points]
    if len(points) != 1:
        raise MessageError(f"swing_references has {len(points)} points, expected 1")
    positions, velocities, accelerations = points[0]
    n = len(names)
    if not (len(positions) == len(velocities) == len(accelerations) == n):
        raise MessageError("swing_references point must have one transform, velocity and acceleration per foot")
    positions = _finite("swing position", positions)
    velocities = _finite("swing velocity", velocities)
    accelerations = _finite("swing acceleration", accelerations)
    out: dict[Leg, FootReference] = {}
    for i, name in enumerate(names):
        if name not in FOOT_FRAME_NAMES:
            raise MessageError(f"swing_references.joint_names[{i}]={name!r} is not a FOOT frame")
        out[LEGS[FOOT_FRAME_NAMES.index(name)]] = FootReference(positions[i].copy(), velocities[i].copy(),
                                                                accelerations[i].copy())
    return out


def base_reference_to_msgs(x_d: FloatArray, acc_d: FloatArray, stamp: Time) -> tuple[Odometry, AccelStamped]:
    odom = Odometry()
    odom.header.stamp = stamp
    odom.header.frame_id = WORLD
    odom.child_frame_id = "base_reference"
    p = odom.pose.pose
    p.position.x, p.position.y, p.position.z = (float(v) for v in x_d[0:3])
    quat = desired_orientation_xyzw(*x_d[3:6])
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(c) for c in quat)
    _set_vec(odom.twist.twist.linear, x_d[6:9])
    _set_vec(odom.twist.twist.angular, x_d[9:12])
    accel = AccelStamped()
    accel.header.stamp = stamp
    accel.header.frame_id = WORLD
    _set_vec(accel.accel.linear, acc_d[0:3])
    _set_vec(accel.accel.angular, acc_d[3:6])
    return odom, accel


_BASE_REFERENCE_CDR = cdr.OdometryEncoder(WORLD, "base_reference")


def base_reference_to_cdr(x_d: FloatArray, acc_d: FloatArray, stamp: Time) -> tuple[bytes, bytes]:
    """``base_reference_to_msgs`` serialised."""
    key = stamp_key(stamp)
    odom = _BASE_REFERENCE_CDR.encode(key, x_d[0:3], desired_orientation_xyzw(*x_d[3:6]), x_d[6:9], x_d[9:12])
    return odom, cdr.encode_vector6_stamped(key, WORLD, acc_d[0:3], acc_d[3:6])


def base_reference_from_msgs(odom: Odometry | bytes, accel: AccelStamped | bytes) -> tuple[FloatArray, FloatArray]:
    """-> (X_d (12,), feed-forward acceleration (6,)), from the messages or their CDR bytes."""
    if isinstance(odom, bytes):
        o = _decoded(cdr.decode_odometry, odom)
        position, quat, linear, angular = o.position, o.orientation_xyzw, o.linear, o.angular
    else:
        p = odom.pose.pose
        position = np.array([p.position.x, p.position.y, p.position.z])
        quat = np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])
        linear, angular = _vec(odom.twist.twist.linear), _vec(odom.twist.twist.angular)
    if isinstance(accel, bytes):
        a = _decoded(lambda data: cdr.decode_vector6_stamped(data, "AccelStamped"), accel)
        acc = np.r_[a.linear, a.angular]
    else:
        acc = np.r_[_vec(accel.accel.linear), _vec(accel.accel.angular)]
    quat = _finite("base_reference orientation", quat)
    x_d = np.empty(12)
    x_d[0:3] = position
    x_d[3:6] = orientation_rpy(quat)
    x_d[6:9] = linear
    x_d[9:12] = angular
    return _finite("base_reference", x_d), _finite("base_acceleration", acc)
