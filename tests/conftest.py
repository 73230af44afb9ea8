"""Fixtures shared by the tests: the real ANYmal B model and a projected-dynamics workspace."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any

import pytest

from anymal_lqr.model import RobotModel
from anymal_lqr.projected_dynamics import ProjectedDynamics
from nodes.shells.scheduling import NORMAL_SCHEDULING_VARIABLE

# Two pytest workers share 2 cores: a realtime graph under SCHED_FIFO on one left every process of the other 5 % of
# the CPU, and its launches timed out starting (CI, sessions 21 and 22). Every graph the suite starts (and its
# processes, which inherit this) keeps the normal scheduler; tests/test_scheduling.py tests SCHED_FIFO itself.
os.environ[NORMAL_SCHEDULING_VARIABLE] = "1"


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="module")
def dynamics(robot: RobotModel) -> ProjectedDynamics:
    return ProjectedDynamics(robot)


@contextlib.contextmanager
def isolated_ros_context() -> Iterator[Any]:
    """An rclpy Context on a ROS domain of its own (reserved with domain_coordinator), shut down after."""
    import domain_coordinator
    import rclpy

    with domain_coordinator.domain_id() as domain:
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=domain)
        try:
            yield ctx
        finally:
            rclpy.try_shutdown(context=ctx)


@pytest.fixture
def domain_id() -> Iterator[int]:
    """A ROS domain of the test's own (domain_coordinator), for the graphs it launches."""
    import domain_coordinator

    with domain_coordinator.domain_id() as domain:
        yield domain


@pytest.fixture
def context() -> Iterator[Any]:
    """A fresh isolated rclpy Context per test (graph tests spin their nodes in it)."""
    with isolated_ros_context() as ctx:
        yield ctx


@pytest.fixture
def ros(context):
    """A test node (the sender) in a SingleThreadedExecutor of the test's context: (executor, sender)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=context)
    sender = rclpy.create_node("test_sender", context=context)
    executor.add_node(sender)
    yield executor, sender
    executor.shutdown()
    sender.destroy_node()
