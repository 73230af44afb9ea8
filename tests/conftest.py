"""Fixtures shared by the tests: the real ANYmal B model and a projected-dynamics workspace."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import pytest

from anymal_lqr.model import RobotModel
from anymal_lqr.projected_dynamics import ProjectedDynamics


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
def context() -> Iterator[Any]:
    """A fresh isolated rclpy Context per test (graph tests spin their nodes in it)."""
    with isolated_ros_context() as ctx:
        yield ctx
