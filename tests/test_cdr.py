"""nodes.wire.cdr writes and reads the standard messages: rclpy's own serialisation is the oracle both ways.

(rclpy's bytes cannot be compared with ours directly: it leaves alignment padding uninitialised.)
"""

from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from test_conversions import _random_state as random_state

from anymal_lqr.model import JOINT_NAMES, RobotModel
from nodes.wire import cdr, cdr_read
from nodes.wire import conversions as cv
from nodes.wire import plan_messages as pm


def _random_state(robot: RobotModel, seed: int):
    """A random state (test_conversions' generator) and a random torque."""
    return random_state(robot, seed), np.random.default_rng(seed + 100).normal(0, 20, 12)


@pytest.mark.parametrize("seed", range(4))
def test_encoded_state_and_torque_read_back_by_rclpy_equal_the_messages(robot, seed) -> None:
    state, torque = _random_state(robot, seed)
    for time_s in (0.0, 0.0025, 7.5, 1999.9975):
        joints_msg, odom_msg = cv.state_to_msgs(state, time_s, torque)
        joints, odom = cv.state_to_cdr(state, time_s, torque)
        assert deserialize_message(joints, JointState) == joints_msg
        assert deserialize_message(odom, Odometry) == odom_msg
        stamp = cv.time_to_msg(time_s)
        assert deserialize_message(cv.torque_to_cdr(torque, stamp), JointState) == cv.torque_to_msg(torque, stamp)


@pytest.mark.parametrize("seed", range(4))
def test_state_bytes_in_joint_order_give_to_pinocchio_bit_for_bit(robot, seed) -> None:
    """The emulator's own bytes (JOINT_NAMES order: the direct assembly) and rclpy's bytes of the same
    messages give robot.to_pinocchio(state) exactly; a state in another joint order gives the same (q, v)."""
    state, torque = _random_state(robot, seed)
    q_ref, v_ref = robot.to_pinocchio(state)
    joints_msg, odom_msg = cv.state_to_msgs(state, 2.5, torque)
    for joints, odom in (cv.state_to_cdr(state, 2.5, torque), (serialize_message(joints_msg),
                                                               serialize_message(odom_msg))):
        q, v = cv.pinocchio_from_cdr(robot, joints, odom)
        np.testing.assert_array_equal(q, q_ref)
        np.testing.assert_array_equal(v, v_ref)
    order = np.random.default_rng(seed).permutation(12)
    joints_msg.name = [JOINT_NAMES[i] for i in order]
    for field in ("position", "velocity", "effort"):
        values = list(getattr(joints_msg, field))
        setattr(joints_msg, field, [values[i] for i in order])
    q, v = cv.pinocchio_from_cdr(robot, serialize_message(joints_msg), serialize_message(odom_msg))
    np.testing.assert_array_equal(q, q_ref)
    np.testing.assert_array_equal(v, v_ref)


@pytest.mark.parametrize("seed", range(4))
def test_decoding_rclpy_bytes_gives_what_the_message_path_gives(robot, seed) -> None:
    state, torque = _random_state(robot, seed)
    joints_msg, odom_msg = cv.state_to_msgs(state, 3.1425, torque)
    # Another writer's joint order and an extra joint: matched by name, as joints_from_msg does.
    order = np.random.default_rng(seed).permutation(12)
    joints_msg.name = [JOINT_NAMES[i] for i in order] + ["extra_joint"]
    for field in ("position", "velocity", "effort"):
        values = list(getattr(joints_msg, field))
        setattr(joints_msg, field, [values[i] for i in order] + [99.0])
    joints, odom = serialize_message(joints_msg), serialize_message(odom_msg)
    q_msg, v_msg = cv.pinocchio_from_msgs(robot, joints_msg, odom_msg)
    q, v = cv.pinocchio_from_cdr(robot, joints, odom)
    np.testing.assert_array_equal(q, q_msg)
    np.testing.assert_array_equal(v, v_msg)
    state_cdr, state_msg = cv.state_from_cdr(joints, odom), cv.state_from_msgs(joints_msg, odom_msg)
    for field in ("base_position_world", "base_quaternion_xyzw", "base_linear_velocity_world",
                  "base_angular_velocity_body", "joint_position", "joint_velocity"):
        np.testing.assert_array_equal(getattr(state_cdr, field), getattr(state_msg, field), err_msg=field)
    key, effort = cv.joints_from_cdr(joints, "effort")
    assert key == cv.stamp_key(joints_msg.header.stamp) == cv.raw_stamp_key(odom)
    np.testing.assert_array_equal(effort, cv.joints_from_msg(joints_msg, "effort"))
    decoded = cdr_read.decode_odometry(odom)
    assert (decoded.frame_id, decoded.child_frame_id) == (odom_msg.header.frame_id, odom_msg.child_frame_id)
    # A command carries efforts only (empty position and velocity).
    command = serialize_message(cv.torque_to_msg(torque, cv.time_to_msg(0.5)))
    np.testing.assert_array_equal(cv.joints_from_cdr(command)[1], torque)
    assert cdr_read.decode_joint_state(command).position.size == 0


def test_malformed_bytes_are_rejected_naming_the_problem(robot) -> None:
    state, torque = _random_state(robot, 0)
    joints, odom = cv.state_to_cdr(state, 1.0, torque)
    with pytest.raises(cv.MessageError, match="truncated"):
        cv.pinocchio_from_cdr(robot, joints[:-8], odom)
    with pytest.raises(cv.MessageError, match="truncated"):
        cv.pinocchio_from_cdr(robot, joints, odom[:100])
    with pytest.raises(cv.MessageError, match="not little-endian CDR"):
        cv.joints_from_cdr(b"\x00\x00\x00\x00" + joints[4:])
    huge = bytearray(joints)
    name_count_at = 4 + 8 + 4 + len(cv.BASE) + 1
    name_count_at += -(name_count_at - 4) % 4
    huge[name_count_at:name_count_at + 4] = (10**9).to_bytes(4, "little")
    with pytest.raises(cv.MessageError, match="more than the 64 allowed"):
        cv.joints_from_cdr(bytes(huge))
    bad = state.joint_velocity.copy()
    bad[3] = np.nan
    state.joint_velocity = bad
    nan_joints, _ = cv.state_to_cdr(state, 1.0, torque)
    with pytest.raises(cv.MessageError, match="JointState.velocity contains non-finite"):
        cv.pinocchio_from_cdr(robot, nan_joints, odom)
    state.joint_velocity = np.zeros(12)
    state.base_quaternion_xyzw = np.array([0.0, 0.0, 0.0, 2.0])
    _, long_quaternion = cv.state_to_cdr(state, 1.0, torque)
    with pytest.raises(cv.MessageError, match="orientation has norm 2"):
        cv.pinocchio_from_cdr(robot, joints, long_quaternion)
    with pytest.raises(cdr.CdrError, match="built for 12"):
        cdr.JointStateEncoder(cv.BASE, JOINT_NAMES, (12, 12, 12)).encode(0, np.zeros(11), np.zeros(12), np.zeros(12))


def test_state_as_messages_or_bytes_gives_one_pinocchio_state(robot) -> None:
    """``pinocchio_from_state`` / ``header_stamp`` serve both realtime bytes and lockstep messages alike
    (oracle: the message path); a pair of one of each is refused."""
    state, torque = _random_state(robot, 5)
    joints_msg, odom_msg = cv.state_to_msgs(state, 4.2, torque)
    joints, odom = cv.state_to_cdr(state, 4.2, torque)
    q_msg, v_msg = cv.pinocchio_from_state(robot, joints_msg, odom_msg)
    q, v = cv.pinocchio_from_state(robot, joints, odom)
    np.testing.assert_array_equal(q, q_msg)
    np.testing.assert_array_equal(v, v_msg)
    assert cv.header_stamp(odom) == cv.header_stamp(odom_msg) == odom_msg.header.stamp
    with pytest.raises(cv.MessageError, match="both be messages or both be CDR bytes"):
        cv.pinocchio_from_state(robot, joints, odom_msg)


def _plan_messages(seed: int, time_s: float, swing_legs: tuple):
    """Random plan and reference values of one cycle, and the (topic, message, CDR bytes) the nodes send."""
    from anymal_lqr.planning.planner import VelocityCommand
    from anymal_lqr.planning.swing import FootReference

    rng = np.random.default_rng(seed)
    stamp = cv.time_to_msg(time_s)
    command = VelocityCommand(*rng.normal(size=3))
    footholds, zmp0, zmp_plan, ground = rng.normal(size=(4, 3)), rng.normal(size=2), rng.normal(size=(5, 2)), 0.013
    swing = {leg: FootReference(*rng.normal(size=(3, 3))) for leg in swing_legs}
    x_d, acc = rng.normal(size=12), rng.normal(size=6)
    x_d[3:6] = rng.uniform(-1.0, 1.0, 3)  # roll, pitch, yaw within the range orientation_rpy gives back
    return [
        (cv.command_to_msg(command, stamp), cv.command_to_cdr(command, stamp)),
        (pm.footholds_to_msg(footholds, stamp), pm.footholds_to_cdr(footholds, stamp)),
        (pm.zmp_plan_to_msg(zmp0, zmp_plan, ground, stamp), pm.zmp_plan_to_cdr(zmp0, zmp_plan, ground, stamp)),
        (pm.reference_to_msg(x_d, acc, swing, stamp, 0.0025), pm.reference_to_cdr(x_d, acc, swing, stamp, 0.0025)),
    ]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("swing_legs", [(), ("LF", "RH"), ("LF", "RF", "LH", "RH")])
def test_plan_topics_as_cdr_equal_the_messages_both_ways(seed, swing_legs) -> None:
    """The plan and reference topics the nodes publish as bytes: rclpy reads our bytes as the message the
    conversions build, and every decoder gives the same values from rclpy's bytes, from ours and from the
    message (bit for bit: lockstep's equivalence rests on it)."""
    from anymal_lqr.model import Leg

    legs = tuple(Leg[name] for name in swing_legs)
    for time_s in (0.0, 0.0025, 1999.9975):
        pairs = _plan_messages(seed, time_s, legs)
        for msg, data in pairs:
            assert deserialize_message(data, type(msg)) == msg, type(msg).__name__
            assert cv.raw_stamp_key(data) == cv.stamp_key(msg.header.stamp)
        (cmd, cmd_b), (feet, feet_b), (zmp, zmp_b), (reference, reference_b) = pairs
        for as_msg, as_cdr in ((cmd, cmd_b), (cmd, serialize_message(cmd))):
            assert cv.command_from_stamped(as_cdr) == cv.command_from_stamped(as_msg)
        for as_cdr in (feet_b, serialize_message(feet)):
            np.testing.assert_array_equal(pm.footholds_from_msg(as_cdr), pm.footholds_from_msg(feet))
        for as_cdr in (zmp_b, serialize_message(zmp)):
            for got, want in zip(pm.zmp_plan_from_msg(as_cdr), pm.zmp_plan_from_msg(zmp), strict=True):
                np.testing.assert_array_equal(got, want)
        for as_cdr in (reference_b, serialize_message(reference)):
            got, want = pm.reference_from_msg(as_cdr), pm.reference_from_msg(reference)
            assert list(got.swing) == list(want.swing) == list(legs)
            for leg in legs:
                for field in ("position", "velocity", "acceleration"):
                    np.testing.assert_array_equal(getattr(got.swing[leg], field), getattr(want.swing[leg], field))
            np.testing.assert_array_equal(got.base_state, want.base_state)
            np.testing.assert_array_equal(got.base_acceleration, want.base_acceleration)


def test_malformed_plan_bytes_are_rejected_naming_the_message() -> None:
    """Truncated or non-CDR plan bytes, too many poses, a NaN or a wrong pose count: MessageError, as for messages."""
    pairs = _plan_messages(0, 1.0, ())
    (_, cmd_b), (_, feet_b), (_, zmp_b), (_, reference_b) = pairs
    with pytest.raises(cv.MessageError, match="TwistStamped: truncated"):
        cv.command_from_stamped(cmd_b[:-8])
    with pytest.raises(cv.MessageError, match="PoseArray: not little-endian CDR"):
        pm.footholds_from_msg(b"\x00\x00\x00\x00" + feet_b[4:])
    with pytest.raises(cv.MessageError, match="expected 4"):
        pm.footholds_from_msg(pm.footholds_to_cdr(np.zeros((3, 3)), cv.time_to_msg(0.0)))
    huge = bytearray(feet_b)
    huge[24:28] = (10**6).to_bytes(4, "little")  # the pose count, after stamp (8) and "odom" (4 + 5, padded)
    with pytest.raises(cv.MessageError, match="more than the 64 allowed"):
        pm.footholds_from_msg(bytes(huge))
    with pytest.raises(cv.MessageError, match="zmp_plan.poses"):
        pm.zmp_plan_from_msg(pm.zmp_plan_to_cdr(np.array([np.nan, 0.0]), np.zeros((5, 2)), 0.0, cv.time_to_msg(0.0)))
    with pytest.raises(cv.MessageError, match="MultiDOFJointTrajectory: truncated"):
        pm.reference_from_msg(reference_b[:-4])
    no_base = pm.reference_to_msg(np.zeros(12), np.zeros(6), {}, cv.time_to_msg(0.0), 0.0025)
    no_base.joint_names = ["LF_FOOT"]
    with pytest.raises(cv.MessageError, match="must start with 'base'"):
        pm.reference_from_msg(no_base)
    with pytest.raises(cdr.CdrError, match=r"must be \(n, 3\)"):
        cdr.encode_pose_array(0, "odom", np.zeros(3))


@pytest.mark.parametrize("seed", range(3))
def test_arrays_and_clock_as_cdr_are_read_by_rclpy_as_the_messages(seed) -> None:
    """gait phase (pace transition fraction and NaN alike), LQR gain, contact forces (NaN rows), /imu/data and /clock:
    rclpy reads our bytes as the messages the conversions build (NaN compared as NaN)."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Float64MultiArray

    from anymal_lqr.planning.gait import GaitConfig, GaitScheduler

    rng = np.random.default_rng(seed)
    time_s = float(rng.uniform(0.0, 2000.0))
    phase = GaitScheduler(GaitConfig()).phase(time_s)
    stance = rng.random(4) > 0.5
    gain = rng.normal(size=(18, 12))
    forces = rng.normal(size=(int(stance.sum()), 3))
    cases = [
        (pm.gait_phase_to_msg(phase, time_s), pm.gait_phase_to_cdr(phase, time_s)),
        (pm.gain_to_msg(gain, time_s), pm.gain_to_cdr(gain, time_s)),
        (pm.contact_forces_to_msg(forces, stance, 0.6, time_s), pm.contact_forces_to_cdr(forces, stance, 0.6, time_s)),
    ]
    for msg, data in cases:
        back = deserialize_message(data, Float64MultiArray)
        assert back.layout == msg.layout
        np.testing.assert_array_equal(np.asarray(back.data), np.asarray(msg.data))  # NaN == NaN here
    assert pm.gait_phase_from_msg(deserialize_message(cases[0][1], Float64MultiArray))[0] == time_s
    orientation = rng.normal(size=4)
    orientation /= np.linalg.norm(orientation)
    gyro, accel = rng.normal(size=3), rng.normal(size=3)
    imu = deserialize_message(cv.imu_to_cdr(orientation, gyro, accel, time_s), Imu)
    assert imu == cv.imu_to_msg(orientation, gyro, accel, time_s)
    clock = deserialize_message(cv.clock_to_cdr(time_s), Clock)
    assert cv.time_from_msg(clock.clock) == cv.time_from_msg(cv.time_to_msg(time_s))


def test_string_sequences_recognised_from_the_last_message_never_give_stale_names(robot) -> None:
    """``_Reader.string_sequence`` reuses the last names when the bytes match: messages whose names change from one
    to the next (other order, other count, rclpy's bytes with their uninitialised padding) still decode to rclpy's
    own reading of each."""
    state, torque = _random_state(robot, 0)
    msg, _ = cv.state_to_msgs(state, 1.0, torque)
    variants = []
    for names in (list(JOINT_NAMES), list(reversed(JOINT_NAMES)), list(JOINT_NAMES[:11]) + ["X"], ["a", "bb"]):
        m = JointState(header=msg.header, name=names, position=list(msg.position[:len(names)]),
                       velocity=list(msg.velocity[:len(names)]), effort=list(msg.effort[:len(names)]))
        variants.append(serialize_message(m))
    ours, _ = cv.state_to_cdr(state, 1.0, torque)
    for data in (ours, *variants, ours, variants[1], variants[1], ours, ours, variants[3], ours):
        decoded = cdr_read.decode_joint_state(data)
        expected = deserialize_message(data, JointState)
        assert decoded.names == tuple(expected.name)
        assert np.array_equal(decoded.position, np.array(expected.position))
        assert np.array_equal(decoded.effort, np.array(expected.effort))


class _Unlearned(cdr_read.LearnedLayouts):
    """Knows no layout and learns none: every decode reads field by field."""

    def read(self, kind, data):
        return None

    def learn(self, kind, data, build, meta):
        pass


def _fields(decoded) -> list:
    """A decoded message's fields, arrays as (dtype, shape, bytes) (NaN equal to NaN), nested points flattened."""
    values = [decoded] if not hasattr(decoded, "__dataclass_fields__") else [
        getattr(decoded, name) for name in decoded.__dataclass_fields__]
    out = []
    for value in values:
        if isinstance(value, np.ndarray):
            out.append((value.dtype.str, value.shape, np.ascontiguousarray(value).tobytes()))
        elif isinstance(value, tuple) and value and hasattr(value[0], "__dataclass_fields__"):
            out.extend(_fields(v) for v in value)
        else:
            out.append(value)
    return out


def test_learned_layouts_decode_as_field_by_field_and_never_confuse_two_layouts(robot, monkeypatch) -> None:
    """Each decoder reads bytes of a layout it decoded before at the learned offsets (``cdr_read.LearnedLayouts``): for
    our bytes of every 400 Hz topic, with layouts that alternate (the reference's swing legs, standing), share a
    length (a JointState with positions where the torque command has efforts) or carry NaN, it gives exactly what
    the field-by-field reading gives; rclpy's bytes, whose padding is not ours, too. A learned layout with a stamp
    or time_from_start of 1e9 ns or more is still refused, naming the field."""
    from anymal_lqr.model import Leg
    from anymal_lqr.planning.gait import GaitConfig, GaitScheduler

    learned = cdr_read.LearnedLayouts()
    monkeypatch.setattr(cdr_read, "_LAYOUTS", learned)
    rng = np.random.default_rng(3)
    cases = []
    for k in range(12):
        state, torque = _random_state(robot, k)
        time_s = float(rng.uniform(0, 100))
        stamp = cv.time_to_msg(time_s)
        joints, odom = cv.state_to_cdr(state, time_s, torque)
        position_only = cdr.JointStateEncoder(cv.BASE, JOINT_NAMES, (12, 0, 0)).encode(cv.stamp_key(stamp), torque, (),
                                                                                       ())
        legs = [(), (Leg.RF, Leg.LH), (Leg.LF, Leg.RH), (Leg.RF, Leg.RH)][k % 4]
        pairs = _plan_messages(k, time_s, legs)
        x_d = rng.normal(size=12)
        x_d[k % 12] = np.nan if k == 5 else x_d[k % 12]
        reference = pm.reference_to_cdr(x_d, rng.normal(size=6), {}, stamp, 0.0025)
        phase_bytes = pm.gait_phase_to_cdr(GaitScheduler(GaitConfig()).phase(time_s), time_s)
        cases += [
            (cdr_read.decode_joint_state, joints), (cdr_read.decode_joint_state, cv.torque_to_cdr(torque, stamp)),
            (cdr_read.decode_joint_state, position_only), (cdr_read.decode_odometry, odom),
            (cdr_read.decode_odometry, cv.estimate_to_cdr(state, time_s, rng.uniform(0, 1, 3), rng.uniform(0, 1, 3),
                                                     bool(k % 2))),
            (cdr_read.decode_vector6_stamped, pairs[0][1]), (cdr_read.decode_pose_array, pairs[1][1]),
            (cdr_read.decode_pose_array, pairs[2][1]), (cdr_read.decode_multi_dof_trajectory, pairs[3][1]),
            (cdr_read.decode_multi_dof_trajectory, reference), (cdr_read.decode_float64_array_data, phase_bytes),
            (cdr_read.decode_float64_array_data, pm.gain_to_cdr(rng.normal(size=(18, 12)), time_s)),
        ]
        cases += [(decode, serialize_message(msg)) for decode, (msg, _) in zip(
            (cdr_read.decode_vector6_stamped, cdr_read.decode_pose_array, cdr_read.decode_pose_array,
             cdr_read.decode_multi_dof_trajectory),
            pairs, strict=True)]
    for decode, data in cases + cases:
        got = decode(data)
        with monkeypatch.context() as m:
            m.setattr(cdr_read, "_LAYOUTS", _Unlearned())
            want = decode(data)
        assert _fields(got) == _fields(want), decode.__name__
    assert sum(len(v) for v in learned._layouts.values()) >= 9  # the layouts above were learned ...
    hits = [learned.read(kind, data) is not None for kind, data in (
        ("JointState", cases[0][1]), ("JointState", cases[1][1]), ("JointState", cases[2][1]),
        ("Odometry", cases[3][1]), ("MultiDOFJointTrajectory", cases[8][1]), ("Float64MultiArray", cases[10][1]))]
    assert all(hits)  # ... and read (the torque command and its same-length look-alike each by its own)
    assert len(cases[1][1]) == len(cases[2][1])  # efforts only, positions only: one length, two layouts
    joints = bytearray(cases[0][1])
    joints[8:12] = (10**9).to_bytes(4, "little")
    with pytest.raises(cdr.CdrError, match="header.stamp.nanosec"):
        cdr_read.decode_joint_state(bytes(joints))
    nan_reference = next(data for decode, data in cases if decode is cdr_read.decode_multi_dof_trajectory
                         and not np.isfinite(cdr_read.decode_multi_dof_trajectory(data).points[0].transforms).all())
    with pytest.raises(cv.MessageError, match="reference transforms contains non-finite"):
        pm.reference_from_msg(nan_reference)
    reference = bytearray(cases[8][1])
    reference[-4:] = (2 * 10**9).to_bytes(4, "little")
    with pytest.raises(cdr.CdrError, match="time_from_start.nanosec"):
        cdr_read.decode_multi_dof_trajectory(bytes(reference))


@pytest.mark.parametrize("seed", range(3))
def test_imu_bytes_decode_as_rclpy_reads_them(seed) -> None:
    """/imu/data as CDR bytes (ours, and rclpy's serialisation of a message with another frame and non-zero
    covariances): ``imu_from_msg`` of the bytes equals ``imu_from_msg`` of the message rclpy deserialises from
    them, the first time (field by field) and again (the learned layout); truncated bytes are refused."""
    from sensor_msgs.msg import Imu

    rng = np.random.default_rng(seed)
    orientation = rng.normal(size=4)
    orientation /= np.linalg.norm(orientation)
    ours = cv.imu_to_cdr(orientation, rng.normal(size=3), rng.normal(size=3), float(rng.uniform(0.0, 100.0)))
    other = deserialize_message(ours, Imu)
    other.header.frame_id = f"imu_link_{seed}"
    other.orientation_covariance = list(rng.random(9))
    other.linear_acceleration_covariance = list(rng.random(9))
    for data in (ours, serialize_message(other)):
        expected = cv.imu_from_msg(deserialize_message(data, Imu))
        for _ in range(2):
            got = cv.imu_from_msg(data)
            for field in ("orientation_xyzw", "angular_velocity_body", "linear_acceleration_body"):
                np.testing.assert_array_equal(getattr(got, field), getattr(expected, field), err_msg=field)
        decoded = cdr_read.decode_imu(data)
        assert decoded.stamp_ns == cv.stamp_key(deserialize_message(data, Imu).header.stamp)
        assert decoded.frame_id == deserialize_message(data, Imu).header.frame_id
        with pytest.raises(cv.MessageError, match="truncated"):
            cv.imu_from_msg(data[:-16], checked=False)
