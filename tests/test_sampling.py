"""Realtime sampling (nodes.base.SampledCallbackGroup / TopicSampler / GraphNode.sample_state): a sampled
subscription is never dispatched by an executor, ``take`` returns the newest message once, and a state is only
formed from /joint_states and /odom of one stamp. Checked against real DDS delivery in an isolated domain."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

import msgs_schema
from anymal_lqr.model import NUM_JOINTS
from anymal_lqr.simulation import initial_state
from nodes import conversions as cv
from nodes.base import GraphNode, SampledCallbackGroup, TopicSampler, cycle_key

SCHEMA = msgs_schema.load()


def test_sampled_subscription_is_never_dispatched_and_take_returns_the_newest(context, robot) -> None:
    node = rclpy.create_node("sampling_test", context=context)
    sender = rclpy.create_node("sampling_sender", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spec = SCHEMA[msgs_schema.JOINT_STATES]
    qos = spec.qos("realtime")
    dispatched: list[Any] = []
    sampler = TopicSampler(node.create_subscription(spec.msg_class, spec.name, dispatched.append, qos,
                                                    callback_group=SampledCallbackGroup()))
    pub = sender.create_publisher(spec.msg_class, spec.name, qos)
    state = initial_state(robot, 0, 0.0)
    try:
        deadline = time.monotonic() + 10.0
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        assert pub.get_subscription_count() == 1
        sent = []
        for k in range(1, 6):
            joints, _ = cv.state_to_msgs(state, k * 0.0025, np.zeros(NUM_JOINTS))
            pub.publish(joints)
            sent.append(cycle_key(joints))
        # Let DDS deliver while the executor spins: it must not run the callback of a sampled subscription.
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        assert dispatched == []
        taken = None
        deadline = time.monotonic() + 5.0
        while (taken is None or cycle_key(taken) != sent[-1]) and time.monotonic() < deadline:
            taken = sampler.take() or taken
        assert taken is not None and cycle_key(taken) == sent[-1]  # depth 1: the newest, not the first
        assert sampler.take() is None  # taken once
        assert cycle_key(sampler.latest) == sent[-1]
        assert dispatched == []
    finally:
        executor.shutdown()
        sender.destroy_node()
        node.destroy_node()


@dataclass
class _FakeSampler:
    """A TopicSampler stand-in whose next ``take`` result the test sets (the pairing logic alone)."""

    latest: Any = None
    next: Any = None

    def take(self) -> Any:
        msg, self.next = self.next, None
        if msg is not None:
            self.latest = msg
        return msg


def test_sample_state_never_mixes_stamps(context, robot) -> None:
    node = GraphNode("trajectory_generator", context=context,
                     parameter_overrides=[rclpy.parameter.Parameter("mode", value="realtime")])
    state = initial_state(robot, 0, 0.0)
    msgs = {k: cv.state_to_msgs(state, k * 0.0025, np.zeros(NUM_JOINTS)) for k in (1, 2, 3)}
    joints, odom = _FakeSampler(), _FakeSampler()
    try:
        assert node.sample_state(joints, odom) is None  # nothing yet
        odom.next = msgs[1][1]
        assert node.sample_state(joints, odom) is None  # /odom alone is no state
        joints.next = msgs[1][0]
        pair = node.sample_state(joints, odom)
        assert pair is not None and cycle_key(pair[0]) == cycle_key(pair[1]) == cycle_key(msgs[1][0])
        # Caught between the two messages of stamp 2: the stamp-1 pair stays, counted as unmatched.
        odom.next = msgs[2][1]
        pair = node.sample_state(joints, odom)
        assert pair is not None and cycle_key(pair[0]) == cycle_key(pair[1]) == cycle_key(msgs[1][0])
        assert node.unmatched_state_samples == 1
        joints.next = msgs[2][0]
        pair = node.sample_state(joints, odom)
        assert pair is not None and cycle_key(pair[0]) == cycle_key(pair[1]) == cycle_key(msgs[2][0])
        assert node.unmatched_state_samples == 1
    finally:
        node.destroy_node()


def test_realtime_qos_of_the_sensor_streams_is_best_effort_and_everything_else_unchanged() -> None:
    from rclpy.qos import ReliabilityPolicy

    sensor = [t for t in SCHEMA.topics.values() if t.qos_spec.realtime_reliability is not None]
    assert {t.name for t in sensor} >= {msgs_schema.JOINT_STATES, msgs_schema.ODOM, msgs_schema.CLOCK}
    for topic in SCHEMA.topics.values():
        lockstep, realtime = topic.qos("lockstep"), topic.qos("realtime")
        assert lockstep.depth == topic.qos_spec.depth
        if topic in sensor:
            assert realtime.reliability == ReliabilityPolicy.BEST_EFFORT and realtime.depth == 1
            assert lockstep.reliability == ReliabilityPolicy.RELIABLE  # lockstep loses nothing
        else:
            assert (realtime.reliability, realtime.depth) == (lockstep.reliability, lockstep.depth)
    with pytest.raises(ValueError, match="mode='real-time' must be one of"):
        SCHEMA[msgs_schema.ODOM].qos("real-time")  # a typo would silently have been lockstep QoS


def test_realtime_inputs_must_be_newer_than_the_last_cycle(context) -> None:
    node = GraphNode("controller", context=context,
                     parameter_overrides=[rclpy.parameter.Parameter("mode", value="realtime")])
    try:
        assert node.accept_newer(msgs_schema.JOINT_STATES, 7_500_000, 5_000_000)
        assert not node.accept_newer(msgs_schema.JOINT_STATES, 5_000_000, 5_000_000)  # the same stamp again
        assert not node.accept_newer(msgs_schema.JOINT_STATES, 2_500_000, 5_000_000)  # older
        assert node.rejections.counts == {"stale_stamp": 2}
    finally:
        node.destroy_node()
