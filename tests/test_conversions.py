"""Message <-> core conversions round-trip exactly, and malformed messages are rejected naming the field."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import Twist

from anymal_lqr.model import JOINT_NAMES, Leg, RobotModel
from anymal_lqr.planning.gait import GaitConfig, GaitScheduler
from anymal_lqr.planning.planner import VelocityCommand, desired_orientation_xyzw, orientation_rpy
from anymal_lqr.planning.swing import FootReference
from nodes.wire import conversions as cv
from nodes.wire import plan_messages as pm


def _random_state(robot: RobotModel, seed: int):
    rng = np.random.default_rng(seed)
    state = robot.standing_state()
    quat = rng.normal(size=4)
    state.base_quaternion_xyzw = quat / np.linalg.norm(quat)
    state.base_position_world = rng.normal(size=3)
    state.base_linear_velocity_world = rng.normal(size=3)
    state.base_angular_velocity_body = rng.normal(size=3)
    state.joint_position = state.joint_position + rng.normal(0, 0.3, 12)
    state.joint_velocity = rng.normal(size=12)
    return state


@pytest.mark.parametrize("seed", range(5))
def test_state_to_pinocchio_through_messages_is_bit_exact(robot, seed) -> None:
    """(q, v) decoded from /joint_states + /odom equal robot.to_pinocchio(state) bit for bit (the lockstep
    equivalence rests on this), and the decoded RobotState equals the original to rounding."""
    state = _random_state(robot, seed)
    joints, odom = cv.state_to_msgs(state, 1.25, np.zeros(12))
    q, v = cv.pinocchio_from_msgs(robot, joints, odom)
    q_ref, v_ref = robot.to_pinocchio(state)
    assert np.array_equal(q, q_ref) and np.array_equal(v, v_ref)
    back = cv.state_from_msgs(joints, odom)
    assert np.allclose(back.base_linear_velocity_world, state.base_linear_velocity_world, atol=1e-12)
    assert np.array_equal(back.joint_position, state.joint_position)
    assert list(joints.name) == list(JOINT_NAMES)


def test_joint_order_is_matched_by_name(robot) -> None:
    """A JointState in another joint order decodes to the same canonical vector."""
    state = _random_state(robot, 1)
    joints, _ = cv.state_to_msgs(state, 0.0, np.arange(12.0))
    perm = np.random.default_rng(0).permutation(12)
    joints.name = [joints.name[i] for i in perm]
    joints.position = [joints.position[i] for i in perm]
    joints.effort = [joints.effort[i] for i in perm]
    assert np.array_equal(cv.joints_from_msg(joints, "position"), state.joint_position)
    assert np.array_equal(cv.joints_from_msg(joints, "effort"), np.arange(12.0))


def test_time_stamps_are_exact_for_control_cycles() -> None:
    """Stamps of cycle k decode to (k * 2.5e6 ns) / 1e9, the in-process loop's time."""
    from anymal_lqr.sim.loop import cycle_time_s

    for k in (0, 1, 399, 400, 123457, 10**7):
        t = cycle_time_s(k, 2_500_000)
        assert cv.time_from_msg(cv.time_to_msg(t)) == t
        assert cv.stamp_key(cv.time_to_msg(t)) == k * 2_500_000
        assert cv.time_to_key(t) == k * 2_500_000


def test_raw_stamp_key_reads_the_header_stamp_of_serialised_messages(robot) -> None:
    """Oracle: rclpy's own CDR serialisation. The stamp read from the bytes equals the message's, for
    /joint_states and /odom at stamps whose sec and nanosec both matter; non-CDR bytes are refused."""
    from rclpy.serialization import serialize_message

    from nodes.wire.sampling import cycle_key

    state = _random_state(robot, 3)
    for time_s in (0.0, 0.0025, 1.9975, 2147.4825):
        joints, odom = cv.state_to_msgs(state, time_s, np.zeros(12))
        for msg in (joints, odom):
            data = serialize_message(msg)
            assert cv.raw_stamp_key(data) == cv.stamp_key(msg.header.stamp) == cycle_key(msg)
            assert cycle_key(data) == cycle_key(msg)
    with pytest.raises(cv.MessageError, match="CDR"):
        cv.raw_stamp_key(b"\x00\x00\x00")
    with pytest.raises(cv.MessageError, match="CDR"):
        cv.raw_stamp_key(b"\x00\x00\x00\x00" + bytes(8))  # big-endian encapsulation: not what ROS 2 sends


def test_gait_phase_round_trip() -> None:
    """Every gait-phase field survives the Float64MultiArray layout, pace transition included."""
    scheduler = GaitScheduler(GaitConfig(gait="pace", swing_duration_s=0.22))
    for t in (0.1, 0.61, 1.0, 3.3):
        phase = scheduler.phase(t)
        stamp, back = pm.gait_phase_from_msg(pm.gait_phase_to_msg(phase, t))
        assert stamp == t and back.swing_duration_s == 0.22 and back.gait is phase.gait
        assert np.array_equal(back.stance, phase.stance)
        assert back.swing_legs == tuple(sorted(phase.swing_legs))
        assert (back.support_sign, back.remaining_swing_s, back.swing_elapsed_s, back.step_index) == (
            phase.support_sign, phase.remaining_swing_s, phase.swing_elapsed_s, phase.step_index)
        assert back.transition_fraction == phase.transition_fraction


def test_plan_and_reference_round_trips() -> None:
    """Footholds, ZMP plan, swing references, base reference and K decode to the values encoded."""
    rng = np.random.default_rng(3)
    stamp = cv.time_to_msg(0.5)
    footholds = rng.normal(size=(4, 3))
    assert np.array_equal(pm.footholds_from_msg(pm.footholds_to_msg(footholds, stamp)), footholds)
    p0, plan = rng.normal(size=2), rng.normal(size=(3, 2))
    p0_b, plan_b, ground = pm.zmp_plan_from_msg(pm.zmp_plan_to_msg(p0, plan, 0.0077, stamp))
    assert np.array_equal(p0_b, p0) and np.array_equal(plan_b, plan) and ground == 0.0077
    swing = {Leg.RF: FootReference(*rng.normal(size=(3, 3))), Leg.LH: FootReference(*rng.normal(size=(3, 3)))}
    x_d = rng.normal(size=12)
    x_d[3:6] = orientation_rpy(desired_orientation_xyzw(0.0, 0.0, 0.7))
    acc = rng.normal(size=6)
    back = pm.reference_from_msg(pm.reference_to_msg(x_d, acc, swing, stamp, 0.0025))
    assert set(back.swing) == set(swing)
    for leg, ref in swing.items():
        assert np.array_equal(back.swing[leg].position, ref.position)
        assert np.array_equal(back.swing[leg].acceleration, ref.acceleration)
    assert np.array_equal(back.base_state, x_d) and np.array_equal(back.base_acceleration, acc)
    gain = rng.normal(size=(18, 12))
    t, gain_b = pm.gain_from_msg(pm.gain_to_msg(gain, 0.5))
    assert t == 0.5 and np.array_equal(gain_b, gain)
    command = VelocityCommand(0.3, -0.1, 0.2)
    assert cv.command_from_stamped(cv.command_to_msg(command, stamp)) == command


@pytest.mark.parametrize(("field", "attr"), [("linear.x", ("linear", "x")), ("angular.z", ("angular", "z"))])
def test_non_finite_twist_is_rejected_naming_the_field(field, attr) -> None:
    """A NaN in /cmd_vel raises MessageError naming the Twist field."""
    msg = Twist()
    setattr(getattr(msg, attr[0]), attr[1], math.nan)
    with pytest.raises(cv.MessageError, match=field.replace(".", r"\.")):
        cv.command_from_twist(msg)


def test_malformed_messages_are_rejected(robot) -> None:
    """Missing joints, non-finite state, wrong array sizes raise MessageError with the field name."""
    state = _random_state(robot, 2)
    joints, odom = cv.state_to_msgs(state, 0.0, np.zeros(12))
    short = cv.torque_to_msg(np.zeros(12), cv.time_to_msg(0.0))
    short.name = short.name[:11]
    short.effort = short.effort[:11]
    with pytest.raises(cv.MessageError, match="RH_KFE"):
        cv.joints_from_msg(short, "effort")
    odom.twist.twist.angular.x = math.inf
    with pytest.raises(cv.MessageError, match="twist.angular"):
        cv.state_from_msgs(joints, odom)
    bad = pm.footholds_to_msg(np.zeros((3, 3)), cv.time_to_msg(0.0))
    with pytest.raises(cv.MessageError, match="footholds"):
        pm.footholds_from_msg(bad)
    with pytest.raises(cv.MessageError, match="gait_phase"):
        pm.gait_phase_from_msg(pm.gain_to_msg(np.zeros((18, 12)), 0.0))
