"""Constraint-space QP: friction cones, unilateral contact and torque limits (Sec. III, Eq. (12), ref. [20]).

With the stance contacts held rigid, the contact forces are an affine function of the joint
torques. From the KKT system of M qdd + h = S tau + J_c^T lambda and J_c qdd + Jdot_c qd = 0:

    lambda(tau) = G^-1 (J_c M^-1 (h - S tau) - Jdot_c qd),    G = J_c M^-1 J_c^T.

The QP returns the torques closest to the motion torques tau_m (LQR base + swing impedance +
feedforward) such that every stance force lies in an inscribed 8-sided friction pyramid
(|f_t| <= mu f_n is implied exactly, not only per axis), f_n >= ``min_normal_force_n`` and
|tau| <= the torque limit:

    min_tau 1/2 ||tau - tau_m||^2  s.t.  F lambda(tau) <= 0,  lambda_n(tau) >= f_min,  |tau| <= tau_max.

When tau_m already satisfies every constraint it is returned unchanged. When the QP fails the
command is tau_m clipped to the limits (a documented safe fallback), never NaN, and
``ConstraintQpResult.ok`` is False so the failure can be counted.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import proxsuite
from numpy.typing import NDArray

from anymal_lqr.errors import ConfigError
from anymal_lqr.model import NUM_JOINTS, TORQUE_LIMIT_NM
from anymal_lqr.projected_dynamics import ContactTerms

FloatArray = NDArray[np.float64]
PYRAMID_FACES = 8
ROWS_PER_CONTACT = PYRAMID_FACES + 1
MAX_CONTACTS = 4
_INF = 1e20
CONE_MARGIN = 1e-4
"""The pyramid is shrunk by this fraction so solver tolerance cannot push a force past mu."""


@dataclass(frozen=True)
class ConstraintQpConfig:
    """Attributes:
    friction_coefficient: mu of the friction cones the controller enforces.
    min_normal_force_n: lower bound on every stance normal force [N].
    torque_limit_nm: |tau| bound [N m].
    """

    friction_coefficient: float = 0.8
    min_normal_force_n: float = 5.0
    torque_limit_nm: float = TORQUE_LIMIT_NM

    def __post_init__(self) -> None:
        for name in ("friction_coefficient", "torque_limit_nm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name}={value} must be finite and > 0")
        if not (math.isfinite(self.min_normal_force_n) and self.min_normal_force_n >= 0.0):
            raise ConfigError(f"min_normal_force_n={self.min_normal_force_n} must be finite and >= 0")


@dataclass(frozen=True)
class ContactForceMap:
    """lambda = offset + matrix @ tau_joints (3k forces, world axes, on the feet)."""

    offset: FloatArray
    matrix: FloatArray


@dataclass(frozen=True)
class ConstraintQpResult:
    """Attributes:
    joint_torque: the command (12, Pinocchio joint order).
    contact_forces: planned stance forces (k, 3) at that command.
    max_friction_ratio: max |f_t| / (mu f_n) over the planned stance forces (0 without contacts).
    ok: False when the QP failed and the safe fallback was used.
    active: True when the QP changed the motion torques.
    solve_time_us: wall time of the QP.
    """

    joint_torque: FloatArray
    contact_forces: FloatArray
    max_friction_ratio: float
    ok: bool
    active: bool
    solve_time_us: float


def contact_force_map(terms: ContactTerms) -> ContactForceMap:
    """The affine map tau -> lambda of the rigid-contact KKT system (see module docstring)."""
    jc = terms.contact_jacobian
    minv = np.linalg.inv(terms.mass_matrix)
    minv_jt = minv @ jc.T  # M^-1 J^T  (18 x 3k)
    g = jc @ minv_jt
    # J_c M^-1 S = (M^-1 J_c^T)^T restricted to the joint columns, since M is symmetric.
    rhs = np.empty((jc.shape[0], 1 + NUM_JOINTS))
    rhs[:, 0] = minv_jt.T @ terms.nonlinear - terms.contact_drift
    rhs[:, 1:] = minv_jt.T[:, 6:]
    solution = np.linalg.solve(g, rhs)
    return ContactForceMap(solution[:, 0], -solution[:, 1:])


def friction_ratio(forces: FloatArray, mu: float) -> float:
    """max |f_t| / (mu f_n) over rows of ``forces`` (k, 3); inf if some f_n <= 0."""
    if forces.size == 0:
        return 0.0
    fn = forces[:, 2]
    if fn.min() <= 0.0:
        return math.inf
    ft = np.sqrt(forces[:, 0] ** 2 + forces[:, 1] ** 2)
    return float((ft / (mu * fn)).max())


class ConstraintQp:
    """The constraint-space QP with its proxsuite structure built once (12 torques, 36 rows, box)."""

    def __init__(self, config: ConstraintQpConfig) -> None:
        self.config = config
        angles = 2.0 * np.pi * np.arange(PYRAMID_FACES) / PYRAMID_FACES
        inner = config.friction_coefficient * math.cos(math.pi / PYRAMID_FACES) * (1.0 - CONE_MARGIN)
        # Rows n_k . f_t - mu cos(pi/8) f_n <= 0: the pyramid inscribed in the cone |f_t| <= mu f_n.
        self._pyramid = np.column_stack([np.cos(angles), np.sin(angles), -inner * np.ones(PYRAMID_FACES)])
        self._qp = proxsuite.proxqp.dense.QP(NUM_JOINTS, 0, ROWS_PER_CONTACT * MAX_CONTACTS, True)
        self._qp.settings.eps_abs = 1e-9
        self._qp.settings.eps_rel = 0.0
        # On mu = 0.8 feasible problems converge in < 30 iterations; on mu = 0.1 a cap of 50 left 62 of
        # 2256 cycles unsolved (the fallback then slipped and the robot fell after 5.6 s), 300 left 20 and
        # it trotted for 10 s (measured). An infeasible problem ran 1000 x 1500 iterations and took ~15 s
        # before the fallback; 300 x 50 bounds it to ~20 ms.
        self._qp.settings.max_iter = 300
        self._qp.settings.max_iter_in = 50
        self._qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._initialized = False
        self._limit = np.full(NUM_JOINTS, config.torque_limit_nm)

    def constraint_rows(self, force_map: ContactForceMap) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(C, l, u) with l <= C tau <= u for the k stance contacts, padded to 4 contacts.

        Per contact, 8 pyramid rows F lambda <= 0 and one row lambda_n >= f_min.
        """
        k = force_map.offset.size // 3
        matrix = force_map.matrix.reshape(k, 3, NUM_JOINTS)
        offset = force_map.offset.reshape(k, 3)
        c = np.zeros((MAX_CONTACTS, ROWS_PER_CONTACT, NUM_JOINTS))
        lower = np.full((MAX_CONTACTS, ROWS_PER_CONTACT), -_INF)
        upper = np.full((MAX_CONTACTS, ROWS_PER_CONTACT), _INF)
        c[:k, :PYRAMID_FACES] = self._pyramid @ matrix
        upper[:k, :PYRAMID_FACES] = -(offset @ self._pyramid.T)
        c[:k, PYRAMID_FACES] = matrix[:, 2]
        lower[:k, PYRAMID_FACES] = self.config.min_normal_force_n - offset[:, 2]
        rows = ROWS_PER_CONTACT * MAX_CONTACTS
        return c.reshape(rows, NUM_JOINTS), lower.reshape(rows), upper.reshape(rows)

    def solve(self, terms: ContactTerms, motion_torque: FloatArray) -> ConstraintQpResult:
        """Closest torques to ``motion_torque`` (12, Pinocchio joint order) satisfying the constraints."""
        start = time.perf_counter()
        cfg = self.config
        force_map = contact_force_map(terms)
        c, lower, upper = self.constraint_rows(force_map)
        finite_motion = bool(np.all(np.isfinite(motion_torque)))
        tau_m = motion_torque if finite_motion else np.zeros(NUM_JOINTS)
        tol = 1e-9
        rows_ok = np.all(c @ tau_m <= upper + tol) and np.all(c @ tau_m >= lower - tol)
        if finite_motion and rows_ok and np.all(np.abs(tau_m) <= cfg.torque_limit_nm):
            tau, ok, active = tau_m.copy(), True, False
        else:
            qp = self._qp
            g = -tau_m
            if not self._initialized:
                qp.init(np.eye(NUM_JOINTS), g, None, None, c, lower, upper, -self._limit, self._limit)
                self._initialized = True
            else:
                qp.update(g=g, C=c, l=lower, u=upper, l_box=-self._limit, u_box=self._limit)
            qp.solve()
            tau = np.asarray(qp.results.x, dtype=np.float64).copy()
            solved = qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
            ok = bool(solved and np.all(np.isfinite(tau)) and finite_motion)
            if not ok:
                tau = np.clip(tau_m, -self._limit, self._limit)
            tau = np.clip(tau, -self._limit, self._limit)  # remove solver tolerance beyond the limit
            active = True
        forces = (force_map.offset + force_map.matrix @ tau).reshape(-1, 3)
        return ConstraintQpResult(
            tau, forces, friction_ratio(forces, cfg.friction_coefficient), ok, active,
            (time.perf_counter() - start) * 1e6,
        )
