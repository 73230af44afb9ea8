"""Latency compensation (ours): the controller acts on the state it expects when its torque applies.

A torque computed from the state measured at t reaches the joints d control periods later (transport
through the graph, an actuator's delay). Fed back as if it applied at once, the LQR gain of Eq. (23)
then acts on a state d periods old: in-process, with every command applied 2 cycles (5 ms) late, a
0.5 m/s trot ran at 0.557 m/s. Like a Smith predictor, ``StatePredictor`` integrates the rigid-contact
dynamics of Eq. (14) (``ProjectedDynamics.forward_dynamics``, equal to the KKT system) forward over
those d periods under the d torques already sent and not yet applied, one semi-implicit Euler step
per period at the present stance set; the controller then runs at the predicted state against the
reference carried forward by d periods (``hold_reference``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from anymal_lqr.errors import ConfigError
from anymal_lqr.model import RobotModel
from anymal_lqr.projected_dynamics import ContactTerms, ProjectedDynamics

FloatArray = NDArray[np.float64]
MAX_COMPENSATED_CYCLES = 10


@dataclass(frozen=True)
class PredictedState:
    """Attributes:
    q, v: the predicted Pinocchio configuration and velocity.
    terms: the projected-dynamics terms at (q, v) for the stance set.
    horizon_s: how far ahead of the measurement (q, v) is [s] (0 until a command has been sent).
    """

    q: FloatArray
    v: FloatArray
    terms: ContactTerms
    horizon_s: float


def validate_cycles(cycles: object) -> int:
    """``latency_compensation_cycles``: an int in [0, MAX_COMPENSATED_CYCLES]."""
    if isinstance(cycles, bool) or not isinstance(cycles, int) or not 0 <= cycles <= MAX_COMPENSATED_CYCLES:
        raise ConfigError(f"latency_compensation_cycles={cycles!r} must be an integer in [0, {MAX_COMPENSATED_CYCLES}]")
    return cycles


class StatePredictor:
    """Forward prediction over ``cycles`` periods of ``period_s`` under the last torques sent."""

    def __init__(self, robot: RobotModel, dynamics: ProjectedDynamics, cycles: int, period_s: float) -> None:
        self.cycles = validate_cycles(cycles)
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ConfigError(f"control_period_s={period_s} must be finite and > 0")
        self.robot = robot
        self.dynamics = dynamics
        self.period_s = period_s
        self._sent: deque[FloatArray] = deque(maxlen=max(cycles, 1))

    def record(self, joint_torque_pin: FloatArray) -> None:
        """The torque just sent (12, Pinocchio joint order); it applies ``cycles`` periods from now."""
        if self.cycles:
            self._sent.append(np.array(joint_torque_pin, dtype=np.float64))

    def predict(self, q: FloatArray, v: FloatArray, stance: NDArray[np.bool_], terms: ContactTerms) -> PredictedState:
        """The state when the next torque applies: one Euler step per torque still in flight (fewer at
        start-up, before ``cycles`` torques were sent). ``terms`` are those at the measured (q, v)."""
        dt = self.period_s
        for tau in self._sent:
            qdd = ProjectedDynamics.forward_dynamics(terms, np.r_[np.zeros(6), tau])
            v = v + qdd * dt
            q = pin.integrate(self.robot.model, q, v * dt)
            terms = self.dynamics.compute(q, v, stance)
        return PredictedState(q, v, terms, len(self._sent) * dt)

