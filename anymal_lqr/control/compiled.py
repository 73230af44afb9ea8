"""The compiled fast path (ours): the per-cycle linearisation and Riccati solve in C++.

``anymal_lqr.control._native`` (sources in ``anymal_lqr/control/native``, built by ``pip install`` through
scikit-build-core and nanobind, against the Pinocchio headers of the ``pin`` wheel) holds compiled twins of
two stages of the controller that are recomputed every cycle:

* ``CompiledBaseLinearizer``: A, B of Eq. (18) from Pinocchio's analytic derivatives of the rigid-contact
  dynamics, the same chain rule as ``AnalyticBaseLinearizer`` (Eqs. (17)-(21)), on a copy of the robot's
  Pinocchio model rebuilt in C++ from its joints and inertias;
* ``newton_kleinman_compiled``: the Newton-Kleinman iteration on the CARE of Eq. (22), as
  ``lqr.newton_kleinman``, each Lyapunov equation solved by Bartels-Stewart on the real Schur form (Eigen).

The Python fast path is their oracle (tests compare them to 1e-9); ``ControllerConfig.numerics`` chooses.
"""

from __future__ import annotations

import enum

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.base_state import STATE_DIM
from anymal_lqr.control.base_linearization import BaseLinearization
from anymal_lqr.control.lqr import (
    NEWTON_KLEINMAN_MAX_ITERATIONS,
    NEWTON_KLEINMAN_TOLERANCE,
    LqrError,
    LqrSolution,
    RiccatiMethod,
)
from anymal_lqr.errors import AnymalLqrError, parse_choice
from anymal_lqr.model import NV, RobotModel
from anymal_lqr.projected_dynamics import ContactTerms

FloatArray = NDArray[np.float64]

try:
    from anymal_lqr.control import _native
except ImportError as exc:  # pragma: no cover - only on a broken install
    _native = None
    _IMPORT_ERROR: ImportError | None = exc
else:
    _IMPORT_ERROR = None

_JOINT_TYPES = {"JointModelFreeFlyer": 0, "JointModelRX": 1, "JointModelRY": 2, "JointModelRZ": 3}
_STATUS_MESSAGES = {
    1: "Newton-Kleinman gain is not finite",
    2: "Newton-Kleinman converged to a non-stabilising solution",
    4: "Lyapunov solve failed",
}


class Numerics(str, enum.Enum):
    """Where the fast path's linearisation and Newton-Kleinman steps run: C++ (default) or Python (their oracle)."""

    COMPILED = "compiled"
    PYTHON = "python"

    @classmethod
    def parse(cls, value: str | Numerics) -> Numerics:
        return parse_choice(cls, value, "numerics")


def native_module():
    """The compiled module; raises ``AnymalLqrError`` naming the fix when the install did not build it."""
    if _native is None:
        raise AnymalLqrError(
            f"the compiled fast path (anymal_lqr.control._native) is not built: {_IMPORT_ERROR}. Reinstall with "
            "`.venv/bin/pip install -e .` (it compiles with CMake and g++), or set the controller parameter "
            "numerics: python"
        )
    return _native


def _homogeneous(placement) -> FloatArray:
    return np.ascontiguousarray(placement.homogeneous, dtype=np.float64)


def native_linearizer(robot: RobotModel):
    """A ``_native.BaseLinearizer`` over a C++ copy of ``robot``'s Pinocchio model (joints, placements, inertias)."""
    native = native_module()
    model = robot.model
    if np.any(model.armature != 0.0):
        raise AnymalLqrError("the compiled linearisation does not model rotor armature; use numerics: python")
    joints = []
    for j in range(1, model.njoints):
        shortname = model.joints[j].shortname()
        if shortname not in _JOINT_TYPES:
            raise AnymalLqrError(f"the compiled linearisation has no joint type {shortname} (joint {model.names[j]})")
        spec = native.JointSpec()
        spec.type = _JOINT_TYPES[shortname]
        spec.parent = int(model.parents[j])
        spec.placement = _homogeneous(model.jointPlacements[j])
        inertia = model.inertias[j]
        spec.mass = float(inertia.mass)
        spec.lever = np.array(inertia.lever, dtype=np.float64)
        spec.inertia = np.array(inertia.inertia, dtype=np.float64)
        joints.append(spec)
    feet = []
    for fid in robot.foot_frame_ids:
        frame = model.frames[fid]
        foot = native.FootSpec()
        foot.joint = int(frame.parentJoint)
        foot.placement = _homogeneous(frame.placement)
        feet.append(foot)
    return native.BaseLinearizer(joints, feet)


class CompiledBaseLinearizer:
    """``AnalyticBaseLinearizer`` in C++: the same A, B of Eq. (18) (to rounding), one call per cycle."""

    def __init__(self, robot: RobotModel) -> None:
        self._native = native_linearizer(robot)

    def linearize(
        self, q: FloatArray, v: FloatArray, stance: NDArray[np.bool_], tau0: FloatArray, terms: ContactTerms | None = None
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
        raise LqrError(f"Newton-Kleinman did not converge in {max_iterations} iterations (last step {last_step:.3g})")
    raise LqrError(_STATUS_MESSAGES.get(status, f"Newton-Kleinman failed (status {status})"))
