"""Latency compensation: the state predictor against Pinocchio's constraint dynamics, and the closed
loop with delayed torques against the same loop without the delay (MuJoCo is the oracle)."""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from oracles import pinocchio_contact_dynamics

from anymal_lqr.control.controller import ControllerConfig, WholeBodyController
from anymal_lqr.control.latency import StatePredictor
from anymal_lqr.errors import ConfigError
from anymal_lqr.params import load_parameter_file, locomotion_parameters
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig

TROT = np.array([True, False, False, True])


def test_prediction_integrates_the_rigid_contact_dynamics(robot, dynamics):
    """Three periods ahead under three sent torques: semi-implicit Euler on pin.constraintDynamics' qdd
    at the same stance gives the same (q, v) to 1e-9, and the horizon is 3 periods."""
    rng = np.random.default_rng(4)
    q, v = robot.to_pinocchio(robot.standing_state())
    v = dynamics.compute(q, v, TROT).projector @ rng.normal(0.0, 0.3, v.size)
    dt = 0.0025
    predictor = StatePredictor(robot, dynamics, 3, dt)
    torques = [rng.uniform(-20.0, 20.0, 12) for _ in range(4)]
    for tau in torques:
        predictor.record(tau)  # the first falls out: only the last 3 are still in flight
    predicted = predictor.predict(q, v, TROT, dynamics.compute(q, v, TROT))
    q_ref, v_ref = q.copy(), v.copy()
    for tau in torques[1:]:
        qdd = pinocchio_contact_dynamics(robot, q_ref, v_ref, tau, TROT)[0]
        v_ref = v_ref + qdd * dt
        q_ref = pin.integrate(robot.model, q_ref, v_ref * dt)
    np.testing.assert_allclose(predicted.q, q_ref, atol=1e-9)
    np.testing.assert_allclose(predicted.v, v_ref, atol=1e-9)
    assert predicted.horizon_s == pytest.approx(3 * dt)
    assert not np.allclose(predicted.v, v)  # the prediction moved the state


def test_no_torque_sent_yet_predicts_the_measurement(robot, dynamics):
    q, v = robot.to_pinocchio(robot.standing_state())
    predicted = StatePredictor(robot, dynamics, 2, 0.0025).predict(q, v, TROT, dynamics.compute(q, v, TROT))
    assert predicted.horizon_s == 0.0 and np.array_equal(predicted.q, q) and np.array_equal(predicted.v, v)


@pytest.mark.parametrize("cycles", [-1, 11, 1.5, True])
def test_bad_compensation_cycles_raise_naming_the_field(cycles):
    with pytest.raises(ConfigError, match="latency_compensation_cycles"):
        ControllerConfig(latency_compensation_cycles=cycles)


def test_zero_compensation_builds_no_predictor(robot):
    assert WholeBodyController(ControllerConfig(), robot).predictor is None


def _mean_vx_with_delay(delay: int, compensation: int, duration_s: float = 8.0) -> float:
    """A 0.5 m/s trot with the paper's planner (no integral action to hide a speed error), every torque
    applied ``delay`` cycles after it was computed; mean heading-frame vx after 2 s, from MuJoCo."""
    params = locomotion_parameters(load_parameter_file(None))
    config = SimulationConfig(
        duration_s=duration_s, command=VelocityCommand(0.5, 0.0, 0.0), planner=replace(params.planner, kind="paper"),
        controller=replace(params.controller, latency_compensation_cycles=compensation), emulator=params.emulator,
    )
    loop = LocomotionLoop(config)
    in_flight: deque = deque(maxlen=delay + 1)
    speeds = []
    for _ in range(int(round(duration_s / loop.dt))):
        time_s = loop.next_time_s()
        result = loop.cycle_compute.run(time_s, loop.state, loop.command)
        in_flight.append(result.output)
        loop.apply(time_s, replace(result, output=in_flight[0]))
        if time_s >= 2.0:
            speeds.append(loop.state.heading_velocity()[0])
    return float(np.mean(speeds))


@pytest.mark.slow
def test_compensation_removes_most_of_the_speed_error_of_a_4_cycle_delay():
    """10 ms of torque delay speeds a 0.5 m/s trot up (measured: 0.646 m/s); acting on the predicted
    state brings it at least 3x closer to the undelayed run's speed."""
    undelayed = _mean_vx_with_delay(0, 0)
    delayed = _mean_vx_with_delay(4, 0)
    compensated = _mean_vx_with_delay(4, 4)
    assert abs(delayed - undelayed) > 0.05  # the delay does matter in this loop
    assert abs(compensated - undelayed) < abs(delayed - undelayed) / 3.0
