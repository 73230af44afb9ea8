"""Fixtures shared by the tests: the real ANYmal B model and a projected-dynamics workspace."""

from __future__ import annotations

import pytest

from anymal_lqr.model import RobotModel
from anymal_lqr.projected_dynamics import ProjectedDynamics


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="module")
def dynamics(robot: RobotModel) -> ProjectedDynamics:
    return ProjectedDynamics(robot)
