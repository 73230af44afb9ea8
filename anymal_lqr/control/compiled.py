"""The compiled fast path (ours): the controller's per-cycle linearisation and Riccati solve in C++.

``anymal_lqr._native`` (sources in ``anymal_lqr/native``, built by ``pip install`` through scikit-build-core
and nanobind, against the Pinocchio headers of the ``pin`` wheel) holds compiled twins of the stages that are
recomputed every cycle: the projected-dynamics terms (``ProjectedDynamics(robot, compiled=True)``), the
controller's desired acceleration (``WholeBodyController.desired_acceleration``) and

* ``CompiledBaseLinearizer``: A, B of Eq. (18) from Pinocchio's analytic derivatives of the rigid-contact
  dynamics, the same chain rule as ``AnalyticBaseLinearizer`` (Eqs. (17)-(21)), on the robot's C++ model
  (``RobotModel.native``);
* ``newton_kleinman_compiled``: the Newton-Kleinman iteration on the CARE of Eq. (22), as
  ``lqr.newton_kleinman``, each Lyapunov equation solved by Bartels-Stewart on the real Schur form (Eigen).

The Python fast path is their oracle (tests compare them to 1e-9); ``ControllerConfig.numerics`` chooses.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.base_state import STATE_DIM
from anymal_lqr.control.base_linearization import BaseLinearization
from anymal_lqr.control.lqr import (
    NEWTON_KLEINMAN_MAX_ITERATIONS,
    NEWTON_KLEINMAN_TOLERANCE,
    NOT_FINITE,
    NOT_STABILISING,
    LqrError,
    LqrSolution,
    RiccatiMethod,
    no_convergence,
)
from anymal_lqr.model import NV, RobotModel, native_module
from anymal_lqr.projected_dynamics import ContactTerms

FloatArray = NDArray[np.float64]

_STATUS_MESSAGES = {
    1: NOT_FINITE,
    2: NOT_STABILISING,
    4: "Lyapunov solve failed",
}


class CompiledBaseLinearizer:
    """``AnalyticBaseLinearizer`` in C++: the same A, B of Eq. (18) (to rounding), one call per cycle."""

    def __init__(self, robot: RobotModel) -> None:
        self._native = native_module().BaseLinearizer(robot.native)

    def linearize(
        self, q: FloatArray, v: FloatArray, stance: NDArray[np.bool_], tau0: FloatArray,
        terms: ContactTerms | None = None
    ) -> BaseLinearization:
        """A and B of Eq. (18) at (q, v, tau0) (its base part ignored, as S does); ``terms`` passes through."""
        a = np.empty((STATE_DIM, STATE_DIM))
        b = np.empty((STATE_DIM, NV))
        self._native.linearize(q, v, tau0, stance.tolist(), a, b)
        return BaseLinearization(a, b, terms)

    def forward_dynamics(self, q: FloatArray, v: FloatArray, tau: FloatArray, stance: NDArray[np.bool_]) -> FloatArray:
        """qdd of the rigid-contact dynamics on the C++ model (Eq. (14)): checks the rebuilt model."""
        return self._native.forward_dynamics(q, v, tau, stance.tolist())


def newton_kleinman_compiled(
    a: FloatArray,
    b: FloatArray,
    q: FloatArray,
    r: FloatArray,
    initial_gain: FloatArray,
    tolerance: float = NEWTON_KLEINMAN_TOLERANCE,
    max_iterations: int = NEWTON_KLEINMAN_MAX_ITERATIONS,
) -> LqrSolution:
    """``lqr.newton_kleinman`` in C++: same iteration, stopping rule and errors.

    Raises:
        LqrError: as ``lqr.newton_kleinman`` does (the LqrSolver then falls back to a fresh CARE).
    """
    gain, riccati, iterations, status, last_step = native_module().newton_kleinman(
        a, b, q, r, initial_gain, tolerance, max_iterations
    )
    if status == 0:
        return LqrSolution(gain, riccati, RiccatiMethod.NEWTON_KLEINMAN, iterations)
    if status == 3:
        raise LqrError(no_convergence(max_iterations, last_step))
    raise LqrError(_STATUS_MESSAGES.get(status, f"Newton-Kleinman failed (status {status})"))
