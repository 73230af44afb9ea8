"""Constraint-space QP: friction cones, unilateral contact and torque limits (Sec. III, Eq. (12), ref. [20]).

With the stance contacts held rigid, the contact forces are an affine function of the joint
torques. From the KKT system of M qdd + h = S tau + J_c^T lambda and J_c qdd + Jdot_c qd = 0:

    lambda(tau) = G^-1 (J_c M^-1 (h - S tau) - Jdot_c qd),    G = J_c M^-1 J_c^T.

The QP returns the torques closest to the motion torques tau_m (LQR base + swing impedance +
feedforward) such that every stance force lies in an inscribed 8-sided friction pyramid
(|f_t| <= mu f_n is implied exactly, not only per axis), f_n >= ``min_normal_force_n`` and
every torque is one its drive can apply:

    min_tau 1/2 (tau - tau_m)^T H (tau - tau_m)  s.t.  F lambda(tau) <= 0,  lambda_n(tau) >= f_min,
                                                       tau_low(qd) <= tau <= tau_up(qd).

The torque bounds are the drives' envelope at the joint speeds qd of the state (``actuator_envelope``):
|tau| <= ``torque_limit_nm`` when ``max_joint_speed_radps`` is 0 (the paper's flat limit), else a drive
that pushes the way its joint turns has only torque_limit_nm (1 - |qd| / max_joint_speed_radps).

A command acts later than the state it was computed from (the drives' delay and lag), and by then a joint
has sped up. With ``envelope_lookahead_s`` dt > 0 the torques are also bounded by the envelope at the speed
the joint reaches that much later, qd + dt qdd(tau), with qdd affine in tau through the same KKT system:

    qdd(tau) = M^-1 (S tau + J_c^T lambda(tau) - h).

The envelope is the intersection of the half-planes tau <= tau_p, tau <= tau_p (1 - w / w_max) and their
mirror images, so each bound is a linear row in tau (``ConstraintQp.envelope_rows``, two per joint). Being
within the envelope at both ends of the interval, a convex set in (w, tau), the command is within it along
the way as far as the speed changes linearly.

"Closest" is ``QpObjective``: ``acceleration`` (default) weighs a torque change by the acceleration
energy it causes (Gauss's principle of least constraint, ``ConstraintQp.hessian``), so tracking is
given up where it is cheapest (light swing legs, internal forces) and the heavy base keeps its
height and attitude; ``torque`` is the Euclidean ||tau - tau_m||. On ice (mu = 0.07) the Euclidean
projection lowered the total normal force from 300 N to 110 N and the base sank; see docs/robustness.md.

When tau_m already satisfies every constraint it is returned unchanged. When the constraints cannot
all be met (the QP is infeasible), ``solve_relaxed`` returns the torques within the limits that
violate the contact rows least, with ``ConstraintQpResult.ok`` False so the failure is counted, and
``relaxed`` True; if even that does not converge the command is tau_m clipped to the limits. Never NaN.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import proxsuite
from numpy.typing import NDArray

from anymal_lqr.control.actuator_envelope import TorqueEnvelope, TorqueLimits
from anymal_lqr.errors import ConfigError, parse_choice
from anymal_lqr.model import NUM_JOINTS, TORQUE_LIMIT_NM, native_module
from anymal_lqr.projected_dynamics import ContactTerms

FloatArray = NDArray[np.float64]
PYRAMID_FACES = 8
ROWS_PER_CONTACT = PYRAMID_FACES + 1
MAX_CONTACTS = 4
_INF = 1e20
CONE_MARGIN = 1e-4
"""The pyramid is shrunk by this fraction so solver tolerance cannot push a force past mu."""
ACTIVE_TOLERANCE = 1e-7
"""A row within this of its bound at ProxQP's solution (eps 1e-9) is active in ``ConstraintQp.polish`` [N or N m]."""
POLISH_AGREEMENT = 1e-6
"""``ConstraintQp.polish`` keeps its point only within this of ProxQP's, and this feasible [N m, N]."""
_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
"""Looked up once: proxsuite resolves each attribute through a module ``__getattr__``."""
QP_EPS_ABS = 1e-9
"""ProxQP's absolute tolerance (relative 0) of both QPs [N m]."""
QP_MAX_ITER = 300
QP_MAX_ITER_IN = 50
"""ProxQP's outer and inner iteration caps (``_dense_qp`` says how they were chosen)."""
SLACK_WEIGHT = 1e4
"""Penalty on the relaxed QP's contact-row slack [per N^2], relative to the mean diagonal of H."""


class QpObjective(str, enum.Enum):
    """What "closest to the motion torques" means when the constraints bind (``ConstraintQp.hessian``)."""

    TORQUE = "torque"
    ACCELERATION = "acceleration"

    @classmethod
    def parse(cls, value: str | QpObjective) -> QpObjective:
        return parse_choice(cls, value, "qp_objective")


@dataclass(frozen=True)
class ConstraintQpConfig:
    """Attributes:
    friction_coefficient: mu of the friction cones the controller enforces.
    min_normal_force_n: lower bound on every stance normal force [N].
    torque_limit_nm: |tau| bound [N m]: the drives' peak torque.
    max_joint_speed_radps: the drives' maximum joint speed [rad/s] of their torque-speed envelope
        (``actuator_envelope.TorqueEnvelope``); 0: the flat box |tau| <= torque_limit_nm at any speed.
    envelope_lookahead_s: dt [s] from a command to the torque it becomes (the drives' delay and lag time
        constant); the torques also respect the envelope at the joint speed predicted dt ahead (module doc).
        0: only at the state's speed. Used only with a torque-speed envelope.
    objective: ``acceleration`` (Gauss's least constraint, default) or ``torque`` (Euclidean distance).
    torque_regularization: eps of the ``acceleration`` objective [1/(kg m^2)], the weight of
        ||tau - tau_m||^2 beside the acceleration energy; it picks the smallest internal-force change.
    """

    friction_coefficient: float = 0.8
    min_normal_force_n: float = 5.0
    torque_limit_nm: float = TORQUE_LIMIT_NM
    max_joint_speed_radps: float = 0.0
    envelope_lookahead_s: float = 0.0
    objective: QpObjective = QpObjective.ACCELERATION
    torque_regularization: float = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "objective", QpObjective.parse(self.objective))
        if not (math.isfinite(self.torque_regularization) and self.torque_regularization > 0.0):
            raise ConfigError(f"torque_regularization={self.torque_regularization} must be finite and > 0")
        for name in ("friction_coefficient", "torque_limit_nm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name}={value} must be finite and > 0")
        if not (math.isfinite(self.min_normal_force_n) and self.min_normal_force_n >= 0.0):
            raise ConfigError(f"min_normal_force_n={self.min_normal_force_n} must be finite and >= 0")
        if not (math.isfinite(self.max_joint_speed_radps) and self.max_joint_speed_radps >= 0.0):
            raise ConfigError(f"max_joint_speed_radps={self.max_joint_speed_radps} must be finite and >= 0 "
                              "(0: no torque-speed envelope)")
        if not (math.isfinite(self.envelope_lookahead_s) and 0.0 <= self.envelope_lookahead_s <= 0.1):
            raise ConfigError(f"envelope_lookahead_s={self.envelope_lookahead_s} must be in [0, 0.1] s "
                              "(0: the envelope at the state's joint speeds only)")

    @property
    def envelope(self) -> TorqueEnvelope:
        """The drives' torque at a joint speed that bounds the QP's torques."""
        return TorqueEnvelope(self.torque_limit_nm, self.max_joint_speed_radps)

    @property
    def predictive_envelope(self) -> bool:
        """True when the QP has the envelope rows at the predicted joint speeds (``ConstraintQp.envelope_rows``)."""
        return self.max_joint_speed_radps > 0.0 and self.envelope_lookahead_s > 0.0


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
    ok: False when the constraints could not all be met (or tau_m was not finite).
    active: True when the QP changed the motion torques.
    solve_time_us: wall time of the QP.
    relaxed: True when the command came from the relaxed QP (``ConstraintQp.solve_relaxed``).
    """

    joint_torque: FloatArray
    contact_forces: FloatArray
    max_friction_ratio: float
    ok: bool
    active: bool
    solve_time_us: float
    relaxed: bool = False


def contact_force_map(terms: ContactTerms, minv: FloatArray | None = None) -> ContactForceMap:
    """The affine map tau -> lambda of the rigid-contact KKT system (see module docstring).

    ``minv``: M^-1 if the caller already has it."""
    jc = terms.contact_jacobian
    if minv is None:
        minv = cast(FloatArray, np.linalg.inv(terms.mass_matrix))
    minv_jt = minv @ jc.T  # M^-1 J^T  (18 x 3k)
    g = jc @ minv_jt
    # J_c M^-1 S = (M^-1 J_c^T)^T restricted to the joint columns, since M is symmetric.
    rhs = np.empty((jc.shape[0], 1 + NUM_JOINTS))
    rhs[:, 0] = minv_jt.T @ terms.nonlinear - terms.contact_drift
    rhs[:, 1:] = minv_jt.T[:, 6:]
    solution = cast(FloatArray, np.linalg.solve(g, rhs))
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


def _dense_qp(variables: int, inequalities: int) -> proxsuite.proxqp.dense.QP:
    """A ProxQP dense QP with box constraints and this module's tolerances and iteration caps.

    On mu = 0.8 feasible problems converge in < 30 iterations; on mu = 0.1 a cap of 50 left 62 of 2256
    cycles unsolved (the fallback then slipped and the robot fell after 5.6 s), 300 left 20 and it
    trotted for 10 s (measured). An infeasible problem ran 1000 x 1500 iterations and took ~15 s before
    the fallback; 300 x 50 bounds it to ~20 ms.
    """
    qp = proxsuite.proxqp.dense.QP(variables, 0, inequalities, True)
    qp.settings.eps_abs = QP_EPS_ABS
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = QP_MAX_ITER
    qp.settings.max_iter_in = QP_MAX_ITER_IN
    return qp


class ConstraintQp:
    """The constraint-space QP with its proxsuite structure built once (12 torques, 36 contact rows, 24 more with
    ``ConstraintQpConfig.predictive_envelope``, box).

    ``compiled``: ``solve`` runs in C++ (``anymal_lqr._native.ConstraintQpSolver``: the same force map, rows,
    check, warm-started ProxQP, polish and relaxed QP), with this Python path as its oracle (1e-9)."""

    def __init__(self, config: ConstraintQpConfig, compiled: bool = False) -> None:
        self.config = config
        self._native: Any = self._native_solver(config) if compiled else None
        angles = 2.0 * np.pi * np.arange(PYRAMID_FACES) / PYRAMID_FACES
        inner = config.friction_coefficient * math.cos(math.pi / PYRAMID_FACES) * (1.0 - CONE_MARGIN)
        # Rows n_k . f_t - mu cos(pi/8) f_n <= 0: the pyramid inscribed in the cone |f_t| <= mu f_n.
        self._pyramid = np.column_stack([np.cos(angles), np.sin(angles), -inner * np.ones(PYRAMID_FACES)])
        envelope_rows = 2 * NUM_JOINTS if config.predictive_envelope else 0
        self._qp = _dense_qp(NUM_JOINTS, ROWS_PER_CONTACT * MAX_CONTACTS + envelope_rows)
        # The relaxed QP's slack signs: C tau - s <= u on the rows bounded above, C tau + s >= l below.
        self._slack_sign = np.r_[np.tile(np.r_[-np.ones(PYRAMID_FACES), 1.0], MAX_CONTACTS),
                                 -np.ones(envelope_rows // 2), np.ones(envelope_rows // 2)]
        self._qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._initialized = False
        self._envelope = config.envelope
        self._at_rest = self._envelope.limits(np.zeros(NUM_JOINTS))
        self._identity = np.eye(NUM_JOINTS)
        self._relaxed: proxsuite.proxqp.dense.QP | None = None

    @staticmethod
    def _native_solver(config: ConstraintQpConfig):  # noqa: ANN205 (an extension type)
        native = native_module()
        settings = native.ConstraintQpSettings()
        settings.friction_coefficient = config.friction_coefficient
        settings.min_normal_force_n = config.min_normal_force_n
        settings.acceleration_objective = config.objective is QpObjective.ACCELERATION
        settings.torque_regularization = config.torque_regularization
        settings.cone_margin = CONE_MARGIN
        settings.active_tolerance = ACTIVE_TOLERANCE
        settings.polish_agreement = POLISH_AGREEMENT
        settings.slack_weight = SLACK_WEIGHT
        settings.eps_abs = QP_EPS_ABS
        settings.max_iter = QP_MAX_ITER
        settings.max_iter_in = QP_MAX_ITER_IN
        if config.predictive_envelope:
            settings.envelope_peak_torque_nm = config.torque_limit_nm
            settings.envelope_max_speed_radps = config.max_joint_speed_radps
            settings.envelope_lookahead_s = config.envelope_lookahead_s
        return native.ConstraintQpSolver(settings)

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

    def envelope_rows(self, terms: ContactTerms, force_map: ContactForceMap, minv: FloatArray,
                      joint_velocity_radps: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(C, l, u) with l <= C tau <= u: the envelope at the joint speeds dt = ``envelope_lookahead_s`` ahead.

        The predicted speed is w(tau) = qd + dt qdd(tau), qdd(tau) = M^-1 (S tau + J_c^T lambda(tau) - h) =
        a + B tau (joint rows). With k = tau_p / w_max, the motoring bounds tau <= tau_p (1 - w / w_max) and
        tau >= -tau_p (1 + w / w_max) are -tau_p <= tau + k w <= tau_p, per joint

            -tau_p - k (qd + dt a) <= (I + k dt B) tau <= tau_p - k (qd + dt a),

        written as 12 rows bounded above and then the same 12 bounded below, so that each side has its own
        slack in ``solve_relaxed``. Beyond w_max they ask for braking where the envelope allows zero torque:
        the line, not its clip at 0, so that each bound stays one linear row."""
        cfg = self.config
        jt = terms.contact_jacobian.T
        force = jt @ force_map.matrix  # generalized force per unit joint torque: S + J_c^T dlambda/dtau
        force[6:] += self._identity
        acc_matrix = (minv @ force)[6:]
        acc_offset = (minv @ (jt @ force_map.offset - terms.nonlinear))[6:]
        dt = cfg.envelope_lookahead_s
        k = cfg.torque_limit_nm / cfg.max_joint_speed_radps
        speed_at_zero_torque = joint_velocity_radps + dt * acc_offset
        row = self._identity + (k * dt) * acc_matrix
        c = np.vstack([row, row])
        inf = np.full(NUM_JOINTS, _INF)
        lower = np.r_[-inf, -cfg.torque_limit_nm - k * speed_at_zero_torque]
        upper = np.r_[cfg.torque_limit_nm - k * speed_at_zero_torque, inf]
        return c, lower, upper

    def hessian(self, terms: ContactTerms, force_map: ContactForceMap, minv: FloatArray) -> FloatArray:
        """H of 1/2 (tau - tau_m)^T H (tau - tau_m).

        ``torque``: H = I. ``acceleration``: with the contacts rigid, a torque change d tau changes the
        generalized force by F d tau, F = S + J_c^T dlambda/dtau, and the acceleration by M^-1 F d tau;
        H = F^T M^-1 F + eps I weighs that change by its acceleration energy, as Gauss's principle of
        least constraint does. A deviation of the heavy base costs far more than one of a light swing
        leg, and internal forces between stance feet (F d tau = 0) cost only eps.
        """
        if self.config.objective is QpObjective.TORQUE:
            return self._identity
        force = terms.contact_jacobian.T @ force_map.matrix
        force[6:] += np.eye(NUM_JOINTS)
        return force.T @ minv @ force + self.config.torque_regularization * self._identity

    def polish(self, hessian: FloatArray, tau_m: FloatArray, c: FloatArray, lower: FloatArray, upper: FloatArray,
               tau: FloatArray, limits: TorqueLimits) -> FloatArray:
        """The exact optimum on ProxQP's active set: the KKT system of the constraints active at ``tau``
        (within ``ACTIVE_TOLERANCE``) held as equalities, solved by NumPy.

        ProxQP's iterates depend on the alignment of its own workspace (Eigen's vector kernels), so one QP
        solved twice in one process gave answers that differed in the last bits (5 of 12 fresh solves,
        measured); lockstep's bit-for-bit equivalence needs the same answer for the same problem. The
        active set does not move with those last bits, and its KKT solution is a function of the problem
        alone. The polished point is kept only if it is feasible and within ``POLISH_AGREEMENT`` of
        ProxQP's (otherwise ProxQP's stands)."""
        rows = c @ tau
        at_upper = (upper < _INF) & (rows >= upper - ACTIVE_TOLERANCE)
        at_lower = (lower > -_INF) & (rows <= lower + ACTIVE_TOLERANCE)
        at_box_upper = tau >= limits.upper - ACTIVE_TOLERANCE
        at_box = at_box_upper | (tau <= limits.lower + ACTIVE_TOLERANCE)
        a = np.vstack([c[at_upper], c[at_lower], np.eye(NUM_JOINTS)[at_box]])
        b = np.r_[upper[at_upper], lower[at_lower], np.where(at_box_upper, limits.upper, limits.lower)[at_box]]
        k = a.shape[0]
        kkt = np.zeros((NUM_JOINTS + k, NUM_JOINTS + k))
        kkt[:NUM_JOINTS, :NUM_JOINTS] = hessian
        kkt[:NUM_JOINTS, NUM_JOINTS:] = a.T
        kkt[NUM_JOINTS:, :NUM_JOINTS] = a
        solution = np.linalg.lstsq(kkt, np.r_[hessian @ tau_m, b], rcond=None)[0]
        polished = solution[:NUM_JOINTS]
        rows = c @ polished
        feasible = ((rows <= upper + POLISH_AGREEMENT).all() and (rows >= lower - POLISH_AGREEMENT).all()
                    and (polished <= limits.upper + POLISH_AGREEMENT).all()
                    and (polished >= limits.lower - POLISH_AGREEMENT).all())
        if feasible and np.isfinite(polished).all() and np.max(np.abs(polished - tau)) <= POLISH_AGREEMENT:
            return polished
        return tau

    def solve_relaxed(self, hessian: FloatArray, tau_m: FloatArray, c: FloatArray, lower: FloatArray,
                      upper: FloatArray, limits: TorqueLimits) -> FloatArray | None:
        """When the QP is infeasible: the torques within the limits that violate the contact rows least.

        Every pyramid, normal-force and predicted-envelope row gets a slack s >= 0 [N, N m], penalised by
        ``SLACK_WEIGHT`` x mean(diag H) per N^2, so the contact constraints are traded against tracking
        only as far as the torque limits force it (Sec. IV.D). Always feasible; None if it still did not
        converge (the caller then sends tau_m clipped to the limits).
        """
        n, rows = NUM_JOINTS, c.shape[0]
        h = np.zeros((n + rows, n + rows))
        h[:n, :n] = hessian
        h[n:, n:] = SLACK_WEIGHT * float(np.mean(np.diag(hessian))) * np.eye(rows)
        g = np.r_[-hessian @ tau_m, np.zeros(rows)]
        c_relaxed = np.hstack([c, np.diag(self._slack_sign)])
        box_low = np.r_[limits.lower, np.zeros(rows)]
        box_up = np.r_[limits.upper, np.full(rows, _INF)]
        if self._relaxed is None:
            self._relaxed = _dense_qp(n + rows, rows)
            self._relaxed.init(h, g, None, None, c_relaxed, lower, upper, box_low, box_up)
        else:
            self._relaxed.update(H=h, g=g, C=c_relaxed, l=lower, u=upper, l_box=box_low, u_box=box_up)
        self._relaxed.solve()
        tau = np.asarray(self._relaxed.results.x[:n], dtype=np.float64).copy()
        solved = self._relaxed.results.info.status == _SOLVED
        return tau if solved and np.isfinite(tau).all() else None

    def torque_limits(self, joint_velocity_radps: FloatArray | None) -> TorqueLimits:
        """The torque bounds at these joint speeds (12, any joint order; None: at rest, the full limit)."""
        if joint_velocity_radps is None or self._envelope.max_speed_radps == 0.0:
            return self._at_rest
        return self._envelope.limits(joint_velocity_radps)

    def solve(self, terms: ContactTerms, motion_torque: FloatArray,
              joint_velocity_radps: FloatArray | None = None) -> ConstraintQpResult:
        """Closest torques to ``motion_torque`` (12, Pinocchio joint order) satisfying the constraints, with the
        torque bounds of the drives at ``joint_velocity_radps`` (12, Pinocchio joint order; None: at rest)."""
        start = time.perf_counter()
        limits = self.torque_limits(joint_velocity_radps)
        speed = np.zeros(NUM_JOINTS) if joint_velocity_radps is None else joint_velocity_radps
        if self._native is not None:
            return self._solve_compiled(terms, motion_torque, limits, speed, start)
        cfg = self.config
        minv = cast(FloatArray, np.linalg.inv(terms.mass_matrix))
        force_map = contact_force_map(terms, minv)
        c, lower, upper = self.constraint_rows(force_map)
        if self.config.predictive_envelope:
            c_env, lower_env, upper_env = self.envelope_rows(terms, force_map, minv, speed)
            c, lower, upper = np.vstack([c, c_env]), np.r_[lower, lower_env], np.r_[upper, upper_env]
        finite_motion = bool(np.isfinite(motion_torque).all())
        tau_m = motion_torque if finite_motion else np.zeros(NUM_JOINTS)
        tol = 1e-9
        rows_ok = (c @ tau_m <= upper + tol).all() and (c @ tau_m >= lower - tol).all()
        relaxed = False
        if finite_motion and rows_ok and (tau_m <= limits.upper).all() and (tau_m >= limits.lower).all():
            tau, ok, active = tau_m.copy(), True, False
        else:
            qp = self._qp
            hessian = self.hessian(terms, force_map, minv)
            g = -hessian @ tau_m
            if not self._initialized:
                qp.init(hessian, g, None, None, c, lower, upper, limits.lower, limits.upper)
                self._initialized = True
            else:
                qp.update(H=hessian, g=g, C=c, l=lower, u=upper, l_box=limits.lower, u_box=limits.upper)
            qp.solve()
            tau = np.asarray(qp.results.x, dtype=np.float64).copy()
            solved = qp.results.info.status == _SOLVED
            solved = bool(solved and np.isfinite(tau).all())
            if solved:
                tau = self.polish(hessian, tau_m, c, lower, upper, tau, limits)
            ok = solved and finite_motion
            if not solved:
                relaxed_tau = self.solve_relaxed(hessian, tau_m, c, lower, upper, limits)
                relaxed = relaxed_tau is not None
                tau = relaxed_tau if relaxed_tau is not None else np.clip(tau_m, limits.lower, limits.upper)
            tau = np.clip(tau, limits.lower, limits.upper)  # remove solver tolerance beyond the limit
            active = True
        forces = (force_map.offset + force_map.matrix @ tau).reshape(-1, 3)
        return ConstraintQpResult(
            tau, forces, friction_ratio(forces, cfg.friction_coefficient), ok, active,
            (time.perf_counter() - start) * 1e6, relaxed,
        )

    def _solve_compiled(self, terms: ContactTerms, motion_torque: FloatArray, limits: TorqueLimits,
                        joint_velocity_radps: FloatArray, start: float) -> ConstraintQpResult:
        tau = np.empty(NUM_JOINTS)
        ok, active, relaxed, ratio, forces = self._native.solve(
            terms.mass_matrix, terms.nonlinear, terms.contact_jacobian, terms.contact_drift,
            np.ascontiguousarray(motion_torque, dtype=np.float64), limits.lower, limits.upper,
            np.ascontiguousarray(joint_velocity_radps, dtype=np.float64), tau)
        return ConstraintQpResult(tau, forces, ratio, ok, active, (time.perf_counter() - start) * 1e6, relaxed)
