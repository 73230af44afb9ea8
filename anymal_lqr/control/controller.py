"""Whole-body controller: LQR base control inside projected inverse dynamics (Sec. III, Fig. 2).

Each cycle, at the measured state and the scheduled stance set:

1. Projected dynamics terms (P, M_c, ...) of Eqs. (11)-(14).
2. Desired generalized acceleration qdd_d: the base feed-forward acceleration from the planner;
   swing legs from the Cartesian impedance law a = a_d + K_p (p_d - p) + K_d (v_d - v) in the
   constraint-free space (ref. [20]), mapped through the leg Jacobian; stance legs from
   J_c qdd + Jdot_c qd = 0.
3. tau_d, the projected inverse dynamics of qdd_d (least-norm tau with P S tau = P (M qdd_d + h)).
4. Base feedback:
   * ``lqr`` (the paper): linearise Eq. (15) (Eqs. (17)-(21)), re-solve the infinite-horizon LQR
     with Q, R (Eq. (22)) and add K (X_d - X) (Eq. (23)). Both steps run every cycle, by the
     paper's reference method (central differences, fresh CARE) or by the exact fast path
     (analytic KKT derivatives, warm-started Newton-Kleinman), chosen by ``linearization`` and
     ``riccati``;
   * ``impedance`` (the paper's baseline, ref. [20]): a diagonal Cartesian impedance on the base,
     a_fb = K_p e + K_d e_dot, realised through the same input map B_2 = J_b M_c^-1 P S the LQR
     uses, by the R^-1-weighted damped pseudo-inverse  tau_fb = W B_2^T (B_2 W B_2^T + eps I)^-1 a_fb
     (W = R^-1). Both options differ only in the gain: optimal coupled K versus hand-tuned diagonal.
5. The constraint-space QP (friction cones, unilateral contact, torque limits) on the sum.

Torques and the gain K are returned in the canonical joint order of ``anymal_lqr.model``.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.base_state import STATE_DIM, base_state_from_pinocchio, wrap_angle
from anymal_lqr.control.base_linearization import (
    AnalyticBaseLinearizer,
    BaseDynamics,
    LinearizationMethod,
    cross3,
)
from anymal_lqr.control.compiled import CompiledBaseLinearizer, newton_kleinman_compiled
from anymal_lqr.control.constraint_qp import ConstraintQp, ConstraintQpConfig, ConstraintQpResult
from anymal_lqr.control.latency import StatePredictor, validate_cycles
from anymal_lqr.control.lqr import LqrError, LqrSolver, RiccatiMethod
from anymal_lqr.errors import ConfigError, parse_choice
from anymal_lqr.model import LEGS, NUM_JOINTS, NV, Numerics, RobotModel, base_rotation_from_q, native_module
from anymal_lqr.planning.planner import LocomotionReference, hold_reference
from anymal_lqr.projected_dynamics import ContactTerms, ProjectedDynamics

FloatArray = NDArray[np.float64]
IMPEDANCE_DAMPING = 10.0
"""eps of the baseline's damped pseudo-inverse [(m/s^2)^2 scale of B_2 W B_2^T]. The roll about a trot
support line is nearly unactuated; with eps <= 0.1 the baseline demands it anyway and falls within
2.5 s of trotting, with 10 it trots at 0.5 m/s for 10 s (measured)."""
LEG_JACOBIAN_MIN_SINGULAR_VALUE = 0.02
"""[m/rad] A leg's 3x3 foot Jacobian with a smaller singular value (knee near full stretch) is inverted by
damped least squares with this damping instead of exactly. ANYmal B's legs in a normal stance have
smallest singular values of about 0.1-0.3 m/rad; at full stretch it goes to 0."""
SAFE_DAMPING_NMS = 5.0
"""[N m s/rad] tau = -d qd, the safe torque if the final command is not finite (the emulator watchdog's d)."""


class BaseControllerKind(str, enum.Enum):
    LQR = "lqr"
    IMPEDANCE = "impedance"

    @classmethod
    def parse(cls, value: str | BaseControllerKind) -> BaseControllerKind:
        return parse_choice(cls, value, "controller")


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"{name}={value} must be finite and > 0")


@dataclass(frozen=True)
class ControllerConfig:
    """Controller parameters (defaults: the paper's Sec. IV.C values where it gives them).

    Attributes:
        kind: ``lqr`` or ``impedance`` base control.
        q_pose: Q diagonal for base position and Euler angles (1500).
        q_velocity: Q diagonal for base velocities (1).
        r_stance: R diagonal for base and stance-leg torques (0.03).
        r_swing_factor: R of swing-leg torques is this times r_stance (10).
        linearization: ``analytic`` (fast path, default) or ``finite_difference`` (the paper's).
        riccati: ``newton_kleinman`` (fast path, default) or ``care`` (a fresh CARE every cycle).
        numerics: where the dynamics terms, the desired acceleration and the fast path's analytic
            linearisation and Newton-Kleinman steps run: ``compiled`` (C++, default) or ``python`` (their
            oracle); ``anymal_lqr.control.compiled``.
        fd_step: central-difference step of the ``finite_difference`` linearisation (1e-5).
        swing_kp: swing-foot Cartesian stiffness, as an acceleration gain [1/s^2].
        swing_kd: swing-foot Cartesian damping [1/s].
        base_kp_linear / base_kd_linear: baseline impedance gains on base position [1/s^2], [1/s].
        base_kp_angular / base_kd_angular: baseline impedance gains on base orientation.
        qp: constraint-space QP settings.
        latency_compensation_cycles: act on the state predicted this many control periods ahead, when
            the torque applies (``anymal_lqr.control.latency``; ours, 0: off).
        control_period_s: the control period [s] (400 Hz), the step of that prediction.
    """

    kind: BaseControllerKind = BaseControllerKind.LQR
    q_pose: float = 1500.0
    q_velocity: float = 1.0
    r_stance: float = 0.03
    r_swing_factor: float = 10.0
    linearization: LinearizationMethod = LinearizationMethod.ANALYTIC
    riccati: RiccatiMethod = RiccatiMethod.NEWTON_KLEINMAN
    numerics: Numerics = Numerics.COMPILED
    fd_step: float = 1e-5
    swing_kp: float = 900.0
    swing_kd: float = 60.0
    base_kp_linear: float = 400.0
    base_kd_linear: float = 40.0
    base_kp_angular: float = 400.0
    base_kd_angular: float = 40.0
    qp: ConstraintQpConfig = field(default_factory=ConstraintQpConfig)
    latency_compensation_cycles: int = 0
    control_period_s: float = 0.0025

    def __post_init__(self) -> None:
        validate_cycles(self.latency_compensation_cycles)
        object.__setattr__(self, "kind", BaseControllerKind.parse(self.kind))
        object.__setattr__(self, "linearization", LinearizationMethod.parse(self.linearization))
        object.__setattr__(self, "riccati", RiccatiMethod.parse(self.riccati))
        object.__setattr__(self, "numerics", Numerics.parse(self.numerics))
        for name in (
            "q_pose", "q_velocity", "r_stance", "r_swing_factor", "fd_step", "swing_kp", "swing_kd",
            "base_kp_linear", "base_kd_linear", "base_kp_angular", "base_kd_angular", "control_period_s",
        ):
            _positive(name, getattr(self, name))
        if self.fd_step > 1e-2:
            raise ConfigError(f"fd_step={self.fd_step} is too large for a derivative (use ~1e-5)")

    @property
    def is_reference_path(self) -> bool:
        return self.linearization is LinearizationMethod.FINITE_DIFFERENCE and self.riccati is RiccatiMethod.CARE

    def fast_path(self) -> ControllerConfig:
        """The same controller with the exact fast numerics: analytic derivatives and Newton-Kleinman."""
        return replace(self, linearization=LinearizationMethod.ANALYTIC, riccati=RiccatiMethod.NEWTON_KLEINMAN)

    def reference_path(self) -> ControllerConfig:
        """The same controller with the paper's reference numerics: central differences and a fresh CARE, all in
        Python (the dynamics terms too)."""
        return replace(self, linearization=LinearizationMethod.FINITE_DIFFERENCE, riccati=RiccatiMethod.CARE,
                       numerics=Numerics.PYTHON)

    @property
    def state_weight(self) -> FloatArray:
        return np.diag(np.r_[np.full(6, self.q_pose), np.full(6, self.q_velocity)])


@dataclass(frozen=True)
class ControllerOutput:
    """Attributes:
    joint_torque: (12,) command in canonical joint order [N m].
    motion_torque: (12,) tau_m before the constraint QP (canonical order).
    gain: K (18 x 12); rows are base (6) then the joints in canonical order; zeros for ``impedance``.
    base_state: measured X; base_state_desired: X_d.
    qp: constraint QP result (forces in stance-leg order).
    lqr_ok: False when the Riccati solve failed this cycle and the previous K was reused.
    lqr_time_us / linearization_time_us: wall time of those stages.
    guard: what the final torque guard did this cycle (``TorqueGuard``).
    """

    joint_torque: FloatArray
    motion_torque: FloatArray
    gain: FloatArray
    base_state: FloatArray
    base_state_desired: FloatArray
    qp: ConstraintQpResult
    lqr_ok: bool
    linearization_time_us: float
    lqr_time_us: float
    guard: TorqueGuard = field(default_factory=lambda: TorqueGuard(False, 0, 0))


@dataclass(frozen=True)
class TorqueGuard:
    """The final guard on the joint torque command.

    Attributes:
        non_finite: the command had NaN/inf entries and was replaced by the safe damping tau = -d qd.
        clipped_joints: entries that exceeded the torque limit and were clipped to it.
        damped_legs: legs whose foot Jacobian was ill-conditioned and inverted by damped least squares.
    """

    non_finite: bool
    clipped_joints: int
    damped_legs: int


class WholeBodyController:
    """LQR (or impedance) base control + swing impedance + constraint QP, one call per cycle."""

    def __init__(self, config: ControllerConfig, robot: RobotModel) -> None:
        self.config = config
        self.robot = robot
        compiled = config.numerics is Numerics.COMPILED
        self.dynamics = ProjectedDynamics(robot, compiled=compiled)
        self.linearizer: BaseDynamics | AnalyticBaseLinearizer | CompiledBaseLinearizer
        if config.linearization is LinearizationMethod.FINITE_DIFFERENCE:
            self.linearizer = BaseDynamics(self.dynamics, config.fd_step)
        else:
            self.linearizer = CompiledBaseLinearizer(robot) if compiled else AnalyticBaseLinearizer(robot)
        self.lqr = LqrSolver(config.riccati, newton_kleinman_compiled if compiled else None)
        self._state_weight = config.state_weight
        self._torque_weights: dict[bytes, FloatArray] = {}
        # Index arrays that cut each leg's 3x3 block out of the (4, 3, 18) foot Jacobians.
        self._leg_index = np.array(robot.pin_leg_v_index)
        self._leg_rows = np.arange(4)[:, None, None]
        self._leg_axes = np.arange(3)[None, :, None]
        self._leg_cols = self._leg_index[:, None, :]
        self._leg_columns = np.ascontiguousarray(self._leg_index, dtype=np.int64)
        self._native: Any = native_module() if compiled else None
        self.qp = ConstraintQp(config.qp, compiled=compiled)
        self.predictor = (StatePredictor(robot, self.dynamics, config.latency_compensation_cycles,
                                         config.control_period_s)
                          if config.latency_compensation_cycles else None)
        self._gain_pin = np.zeros((NV, STATE_DIM))
        # Row permutation: canonical-order gain rows from Pinocchio-order rows.
        self._canonical_rows = np.r_[np.arange(6), 6 + robot.pin_joint_index]
        self.lqr_failures = 0
        self.non_finite_torques = 0
        """Cycles whose command was not finite and was replaced by the safe damping torque."""
        self.clipped_torques = 0
        """Cycles with at least one torque beyond the limit (clipped)."""
        self.damped_leg_jacobians = 0
        """Leg Jacobian inversions done by damped least squares (ill-conditioned, near full stretch)."""
        self._damped_legs_this_cycle = 0

    def torque_weight(self, stance: NDArray[np.bool_]) -> FloatArray:
        """R of Eq. (22): r_stance on base and stance legs, r_swing_factor times more on swing legs.

        Built once per stance set and cached (read-only)."""
        key = stance.tobytes()
        weight = self._torque_weights.get(key)
        if weight is None:
            diag = np.full(NV, self.config.r_stance)
            for leg in LEGS:
                if not stance[int(leg)]:
                    diag[self.robot.pin_leg_v_index[leg]] *= self.config.r_swing_factor
            weight = np.diag(diag)
            weight.setflags(write=False)
            self._torque_weights[key] = weight
        return weight

    def desired_acceleration(
        self, terms: ContactTerms, v: FloatArray, reference: LocomotionReference, base_acc_world: FloatArray,
        rotation: FloatArray,
    ) -> FloatArray:
        """qdd_d (Pinocchio coordinates) from the base acceleration, swing impedance and contacts.

        Each leg's joint accelerations solve J_leg qdd_leg = a_foot - Jdot qd - J_base qdd_base, with
        a_foot = 0 for stance feet and the Cartesian impedance law for swing feet (all four 3x3 solves
        in one batched call).
        """
        if self._native is not None:
            return self._desired_acceleration_compiled(terms, v, reference, base_acc_world, rotation)
        cfg = self.config
        qdd = np.zeros(NV)
        # World linear acceleration of the base -> Pinocchio's body-frame vdot.
        qdd[0:3] = rotation.T @ base_acc_world[0:3] - cross3(v[3:6], v[0:3])
        qdd[3:6] = base_acc_world[3:6]
        jacobians = terms.foot_jacobians
        foot_acc = np.zeros((4, 3))
        for leg, ref in reference.swing_references.items():
            i = int(leg)
            foot_acc[i] = (
                ref.acceleration
                + cfg.swing_kp * (ref.position - terms.foot_positions[i])
                + cfg.swing_kd * (ref.velocity - jacobians[i] @ v)
            )
        rhs = foot_acc - terms.foot_drifts - jacobians[:, :, 0:6] @ qdd[0:6]
        qdd[self._leg_index] = self.solve_leg_jacobians(jacobians[self._leg_rows, self._leg_axes, self._leg_cols], rhs)
        return qdd

    def _desired_acceleration_compiled(
        self, terms: ContactTerms, v: FloatArray, reference: LocomotionReference, base_acc_world: FloatArray,
        rotation: FloatArray,
    ) -> FloatArray:
        """``desired_acceleration`` in C++ (``anymal_lqr._native.desired_acceleration``): the same law and
        the same damped least squares near full stretch, counted the same way."""
        cfg = self.config
        swing = [False] * 4
        position, velocity, acceleration = np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 3))
        for leg, ref in reference.swing_references.items():
            i = int(leg)
            swing[i] = True
            position[i], velocity[i], acceleration[i] = ref.position, ref.velocity, ref.acceleration
        qdd = np.empty(NV)
        damped = self._native.desired_acceleration(
            v, base_acc_world, rotation, terms.foot_jacobians.reshape(4 * 3, NV), terms.foot_positions,
            terms.foot_drifts, swing, position, velocity, acceleration, cfg.swing_kp, cfg.swing_kd,
            self._leg_columns, LEG_JACOBIAN_MIN_SINGULAR_VALUE, qdd)
        self._damped_legs_this_cycle = damped
        self.damped_leg_jacobians += damped
        return qdd

    def solve_leg_jacobians(self, leg_jacobians: FloatArray, rhs: FloatArray) -> FloatArray:
        """Joint accelerations (4, 3) with J_leg x = rhs per leg; exact where J_leg is well conditioned.

        A leg whose smallest singular value is below ``LEG_JACOBIAN_MIN_SINGULAR_VALUE`` (near full
        stretch) uses damped least squares x = J^T (J J^T + lambda^2 I)^-1 rhs, lambda that value: the
        bounded acceleration closest to the demand, instead of an unbounded (or singular) exact inverse.
        Counted in ``damped_leg_jacobians``.
        """
        sigma_min = np.linalg.svd(leg_jacobians, compute_uv=False)[:, -1]
        ill = ~(sigma_min >= LEG_JACOBIAN_MIN_SINGULAR_VALUE)
        self._damped_legs_this_cycle = int(np.count_nonzero(ill))
        if not self._damped_legs_this_cycle:
            return cast(FloatArray, np.linalg.solve(leg_jacobians, rhs[:, :, None])[:, :, 0])
        self.damped_leg_jacobians += self._damped_legs_this_cycle
        out = np.empty((4, 3))
        damping = LEG_JACOBIAN_MIN_SINGULAR_VALUE**2 * np.eye(3)
        for leg in range(4):
            j = leg_jacobians[leg]
            if ill[leg]:
                out[leg] = j.T @ np.linalg.solve(j @ j.T + damping, rhs[leg])
            else:
                out[leg] = np.linalg.solve(j, rhs[leg])
        return out

    def guard_torque(self, joint_torque: FloatArray, joint_velocity: FloatArray) -> tuple[FloatArray, TorqueGuard]:
        """The last line before the actuators (canonical order): never NaN, never beyond the limit.

        A non-finite command becomes the safe damping tau = -d qd (``SAFE_DAMPING_NMS``); entries beyond
        +-torque_limit_nm are clipped. Both are counted.
        """
        limit = self.config.qp.torque_limit_nm
        non_finite = not bool(np.isfinite(joint_torque).all())
        if non_finite:
            self.non_finite_torques += 1
            qd = np.where(np.isfinite(joint_velocity), joint_velocity, 0.0)
            joint_torque = -SAFE_DAMPING_NMS * qd
        over = int(np.count_nonzero(np.abs(joint_torque) > limit))
        if over:
            self.clipped_torques += 1
            joint_torque = np.clip(joint_torque, -limit, limit)
        return joint_torque, TorqueGuard(non_finite, over, self._damped_legs_this_cycle)

    def step(
        self, q: FloatArray, v: FloatArray, reference: LocomotionReference, terms: ContactTerms | None = None
    ) -> ControllerOutput:
        """Compute the joint torques for one cycle from Pinocchio (q, v) and the planner's reference.

        With ``latency_compensation_cycles`` d > 0, (q, v) and ``terms`` are first replaced by the state
        predicted for when this torque applies, and ``reference`` is carried forward as far."""
        cfg = self.config
        stance = reference.phase.stance
        if terms is None:
            terms = self.dynamics.compute(q, v, stance)
        if self.predictor is not None:
            predicted = self.predictor.predict(q, v, stance, terms)
            q, v, terms = predicted.q, predicted.v, predicted.terms
            reference = hold_reference(reference, predicted.horizon_s)
        x = base_state_from_pinocchio(q, v)
        x_d = reference.base_state_desired
        error = x_d - x
        error[3:6] = wrap_angle(error[3:6])
        rotation = base_rotation_from_q(q)

        lin_us = lqr_us = 0.0
        lqr_ok = True
        qdd_d = self.desired_acceleration(terms, v, reference, reference.base_acceleration_desired, rotation)
        tau_d = ProjectedDynamics.inverse_dynamics(terms, qdd_d)
        tau_m = tau_d.copy()
        if cfg.kind is BaseControllerKind.IMPEDANCE:
            a_fb = np.r_[
                cfg.base_kp_linear * error[0:3] + cfg.base_kd_linear * error[6:9],
                cfg.base_kp_angular * error[3:6] + cfg.base_kd_angular * error[9:12],
            ]
            b2 = BaseDynamics.input_rows(terms, rotation)
            weight = np.diag(1.0 / np.diag(self.torque_weight(stance)))
            gram = b2 @ weight @ b2.T + IMPEDANCE_DAMPING * np.eye(6)
            tau_m = tau_m + weight @ b2.T @ np.linalg.solve(gram, a_fb)
        if cfg.kind is BaseControllerKind.LQR:
            t0 = time.perf_counter()
            tau_gravity = ProjectedDynamics.inverse_dynamics(terms, np.zeros(NV))
            lin = self.linearizer.linearize(q, v, stance, tau_gravity, terms)
            t1 = time.perf_counter()
            try:
                self._gain_pin = self.lqr.solve(
                    lin.a_matrix, lin.b_matrix, self._state_weight, self.torque_weight(stance), key=stance.tobytes()
                ).gain
            except LqrError:
                lqr_ok = False
                self.lqr_failures += 1
            t2 = time.perf_counter()
            lin_us, lqr_us = (t1 - t0) * 1e6, (t2 - t1) * 1e6
            tau_m = tau_m + self._gain_pin @ error
        motion_pin = tau_m[6:]
        qp_result = self.qp.solve(terms, motion_pin, v[6:])  # the drives' torque at these joint speeds
        gain = self._gain_pin[self._canonical_rows] if cfg.kind is BaseControllerKind.LQR else np.zeros((NV, STATE_DIM))
        joint_torque, guard = self.guard_torque(self.robot.joints_from_pinocchio(qp_result.joint_torque),
                                                self.robot.joints_from_pinocchio(v[6:]))
        if self.predictor is not None:
            self.predictor.record(self.robot.joints_to_pinocchio(joint_torque))
        return ControllerOutput(
            joint_torque=joint_torque,
            motion_torque=self.robot.joints_from_pinocchio(motion_pin) if np.isfinite(motion_pin).all()
            else np.zeros(NUM_JOINTS),
            gain=gain,
            base_state=x,
            base_state_desired=x_d,
            qp=qp_result,
            lqr_ok=lqr_ok,
            linearization_time_us=lin_us,
            lqr_time_us=lqr_us,
            guard=guard,
        )
