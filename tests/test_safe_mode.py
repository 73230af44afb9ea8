"""The controller's safe stand (``anymal_lqr.control.safe_mode``) when the planner's references stop.

Oracle: MuJoCo's base state and foot contacts after the planner was cut off mid-trot.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from anymal_lqr.control.safe_mode import SafeStand, SafeStandConfig
from anymal_lqr.errors import ConfigError
from anymal_lqr.model import TORQUE_LIMIT_NM
from anymal_lqr.planning.planner import VelocityCommand, com_state
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig
from anymal_lqr.sim.metrics import LocomotionMetrics

pytestmark = pytest.mark.slow


def _cut_planner_mid_trot(cut_s: float, after_s: float, vx: float = 0.5):
    """Trot at ``vx`` until ``cut_s``, then only the controller runs, on SafeStand references."""
    loop = LocomotionLoop(SimulationConfig(duration_s=cut_s + after_s, command=VelocityCommand(vx, 0.0, 0.0)))
    last = None
    for _ in range(int(round(cut_s / loop.dt))):
        last = loop.step().reference
    safe = SafeStand(SafeStandConfig())
    robot, controller = loop.robot, loop.controller
    data = robot.create_data()
    metrics = LocomotionMetrics(int(round(after_s / loop.dt)))
    swing_at_cut = last.phase.swing_legs
    phases = []
    for _ in range(int(round(after_s / loop.dt))):
        time_s = loop.next_time_s()
        q, v = robot.to_pinocchio(loop.state)
        feet = controller.dynamics.compute(q, v, np.ones(4, dtype=bool)).foot_positions
        if not safe.active:
            safe.engage(time_s, last, feet)
        reference = safe.reference(time_s, q[0:3], com_state(robot, data, q, v).position, feet)
        phases.append(reference.phase.stance.copy())
        out = controller.step(q, v, reference)
        metrics.add_torque(out.joint_torque)
        loop.state = loop.emulator.step(out.joint_torque)
        loop.cycle += 1
        metrics.add_state(loop.state)
        if metrics.fell:
            break
    return loop, metrics, swing_at_cut, phases


@pytest.mark.parametrize("cut_s", [3.0, 3.1, 3.2])  # early, mid and late in a trot step
def test_safe_stand_after_the_planner_stops_mid_trot_comes_to_rest_on_four_feet(cut_s: float) -> None:
    """The planner stops at 0.5 m/s with two legs in the air: the safe stand lowers them, and 2 s later
    ANYmal stands still on four loaded feet at the nominal height."""
    loop, metrics, swing_at_cut, phases = _cut_planner_mid_trot(cut_s, 2.0)
    assert swing_at_cut  # the cut really happened with legs in the air
    assert not metrics.fell
    assert not phases[0].all()  # it started from the trot's two-leg support
    state = loop.state
    assert np.linalg.norm(state.base_linear_velocity_world[:2]) < 0.05  # at rest (MuJoCo)
    assert abs(state.base_position_world[2] - loop.config.planner.base_height_m) < 0.05
    contacts = loop.emulator.foot_contacts()
    assert contacts.in_contact.all()  # all four feet carry the robot (MuJoCo contacts)
    assert np.all(contacts.force_world_n[:, 2] > 20.0)
    assert metrics.max_abs_torque_nm <= TORQUE_LIMIT_NM


@pytest.mark.parametrize(("field", "value"), [("touchdown_time_s", 0.0), ("touchdown_time_s", math.nan),
                                              ("touchdown_depth_m", -0.1), ("touchdown_depth_m", 0.5)])
def test_bad_safe_stand_config_names_the_field(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        SafeStandConfig(**{field: value})


def test_reference_before_engage_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="engage"):
        SafeStand(SafeStandConfig()).reference(0.0, np.zeros(3), np.zeros(3), np.zeros((4, 3)))
