"""Contact-aided linear Kalman filter of the floating base: base position and velocity from the
accelerometer and stance-leg kinematics, orientation and angular velocity from the IMU.

The design follows the linear filter of MIT Cheetah 3 (Bledt et al., "MIT Cheetah 3: design and
control of a robust, dynamic quadruped robot", IROS 2018), itself the linear part of Bloesch et al.'s
foot-point filter ("State estimation for legged robots: consistent fusion of leg kinematics and IMU",
RSS 2012), in the world frame:

* state x = [p (3), v (3), p_foot_1..4 (12)]: base position and linear velocity, and the four foot
  positions, all in the world (odom) frame;
* predict: p += v dt + a dt^2 / 2, v += a dt with a = R f_imu + g (R the IMU's orientation, f the
  accelerometer's specific force); a stance foot stays where it is (process noise
  ``stance_foot_noise_mps_sqrthz``), a swing foot is free (``swing_foot_noise_mps_sqrthz``). A cycle that
  brought no input (a realtime node that fell behind, a rejected input) is predicted too, at constant velocity;
* update, every foot: p_foot_i - p = R r_i(q) (forward kinematics of the measured joints);
  stance feet in trusted contact also: v = -R (omega x r_i + J_i(q) qd) (the foot does not move) and
  p_foot_i,z = h_foot (flat ground at the odom frame's z = 0; h_foot is the FOOT frame's height above the
  ground when its sphere touches it, ``RobotModel.foot_frame_height_on_ground_m``; on uneven ground this
  makes the height relative to the footholds).

Contact comes from the gait schedule (``stance``, the planner's last gait phase). A foot is trusted from
``contact_settle_s`` after it entered stance (impacts and late touchdowns), and its velocity and height
rows are gated: a chi-squared test of the velocity innovation (3 dof) above ``contact_gate_chi2`` drops
them for that cycle (a foot wrongly marked in contact, a slipping foot), counted in ``rejected_contacts``.

Bad input (non-finite values, a wrong length, a quaternion that is not unit, a stamp that does not
advance, an IMU reading older than ``imu_timeout_s``, a jump of the joints or of the orientation within one
cycle) is not used: the estimator keeps
its last good estimate, counts the reason (``input_rejections``) and reports ``held``.

With ``numerics: compiled`` (the default) a cycle's kinematics, predict, gate and update run in C++
(``anymal_lqr._native.KalmanCycle``); the Python path, ``numerics: python``, is its oracle (tests/test_estimation.py).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from anymal_lqr.errors import ConfigError
from anymal_lqr.estimation.kalman import EstimationError, LinearKalmanFilter
from anymal_lqr.estimation.measurements import ImuReading, JointReading
from anymal_lqr.model import NUM_JOINTS, NV, Numerics, RobotModel, RobotState, native_module

FloatArray = NDArray[np.float64]
STATE_SIZE = 18
QUATERNION_NORM_TOLERANCE = 1e-3


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise densities and contact trust of the filter (all ours unless noted).

    Attributes:
        accel_noise_mps2_sqrthz: process noise of the base velocity: the accelerometer's noise plus
            what the model leaves out (impacts, the IMU's averaging) [m/s^2/sqrt(Hz)].
        position_noise_m_sqrts: process noise of the base position [m/sqrt(s)].
        stance_foot_noise_mps_sqrthz: a stance foot's drift (slip allowance) [m/s/sqrt(Hz)].
        swing_foot_noise_mps_sqrthz: a swing foot's motion, unmodelled [m/s/sqrt(Hz)].
        kinematic_position_noise_m: std of the foot position from kinematics [m].
        kinematic_velocity_noise_mps: std of the base velocity from one stance leg [m/s].
        foot_height_noise_m: std of a stance foot's height on flat ground [m].
        contact_settle_s: a foot is trusted this long after it entered stance [s].
        contact_gate_chi2: velocity innovations with a larger squared Mahalanobis distance are dropped.
        gravity_mps2: |g| (MuJoCo's default) [m/s^2].
        max_joint_step_rad: a larger joint change within one cycle is a jump (rejected input) [rad].
        max_orientation_step_rad: a larger orientation change within one cycle is a jump [rad].
        initial_velocity_std_mps / initial_position_std_m: the prior's std.
        imu_timeout_s: an IMU reading older than this (against the joint state's stamp) is stale [s].
        numerics: the cycle's kinematics, predict, gate and update in C++ (``anymal_lqr._native.KalmanCycle``)
            or in Python (its oracle); the shared parameter ``numerics``.
    """

    accel_noise_mps2_sqrthz: float = 0.5
    position_noise_m_sqrts: float = 1e-3
    stance_foot_noise_mps_sqrthz: float = 0.01
    swing_foot_noise_mps_sqrthz: float = 5.0
    kinematic_position_noise_m: float = 0.005
    kinematic_velocity_noise_mps: float = 0.05
    foot_height_noise_m: float = 0.005
    contact_settle_s: float = 0.02
    contact_gate_chi2: float = 16.27  # chi-squared, 3 dof, 99.9 %
    gravity_mps2: float = 9.81
    max_joint_step_rad: float = 0.2
    max_orientation_step_rad: float = 0.2
    initial_velocity_std_mps: float = 0.1
    initial_position_std_m: float = 0.01
    imu_timeout_s: float = 0.02
    numerics: Numerics = Numerics.COMPILED

    def __post_init__(self) -> None:
        object.__setattr__(self, "numerics", Numerics.parse(self.numerics))
        for f in fields(self):
            if f.name == "numerics":
                continue
            value = getattr(self, f.name)
            minimum_ok = value >= 0.0 if f.name == "contact_settle_s" else value > 0.0
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                    and minimum_ok):
                bound = ">= 0" if f.name == "contact_settle_s" else "> 0"
                raise ConfigError(f"estimator.{f.name}={value!r} must be finite and {bound}")


@dataclass(frozen=True)
class EstimatorInput:
    """One cycle's measurements (canonical joint order) and the scheduled stance set.

    ``imu_stamp_s``: when the IMU reading was taken (None: at ``stamp_s``, the joint state's time)."""

    stamp_s: float
    imu: ImuReading
    joints: JointReading
    stance: NDArray[np.bool_]
    imu_stamp_s: float | None = None


@dataclass(frozen=True)
class Rejection:
    """Why an input was not used: ``kind`` (shape, non_finite, stale, stale_imu, quaternion, jump) and a message."""

    kind: str
    message: str


@dataclass(frozen=True)
class Estimate:
    """Attributes:
    state: the estimated robot state (joints as measured).
    position_std_m / velocity_std_mps: sqrt of the covariance diagonal of p and v.
    trusted_feet: (4,) feet whose contact rows were used this cycle.
    rejection: why the input was rejected (None when it was used); then this is the last good estimate.
    """

    state: RobotState
    position_std_m: FloatArray
    velocity_std_mps: FloatArray
    trusted_feet: NDArray[np.bool_]
    rejection: Rejection | None = None

    @property
    def held(self) -> bool:
        """The input was rejected and this is the last good estimate."""
        return self.rejection is not None


def _rotation_from_xyzw(quaternion_xyzw: FloatArray) -> FloatArray:
    x, y, z, w = quaternion_xyzw
    return pin.Quaternion(w, x, y, z).toRotationMatrix()


class StateEstimator:
    """The filter of the module docstring, one ``update`` per control cycle."""

    def __init__(self, config: EstimatorConfig, robot: RobotModel, dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"estimator dt={dt} must be finite and > 0")
        self.config = config
        self.robot = robot
        self.dt = dt
        self._data = robot.create_data()
        self._q_local = np.zeros(19)
        self._q_local[6] = 1.0  # base at the origin, identity orientation: kinematics in the base frame
        self.filter: LinearKalmanFilter | None = None
        self._last: Estimate | None = None
        self._last_stamp = -math.inf
        self._last_input: EstimatorInput | None = None
        self._stance_since = np.full(4, math.inf)
        self._previous_stance = np.zeros(4, dtype=bool)
        self.rejected_contacts = 0
        """Contact rows dropped by the gate (a foot wrongly marked in contact, or slipping)."""
        self.input_rejections: Counter[str] = Counter()
        """Rejected inputs by ``Rejection.kind``."""
        g = config.gravity_mps2
        self._gravity = np.array([0.0, 0.0, -g])
        self._foot_height = robot.foot_frame_height_on_ground_m
        # The model's constant matrices (module docstring): F, and H and R of each kind of row.
        self._f = np.eye(STATE_SIZE)
        self._f[0:3, 3:6] = dt * np.eye(3)
        self._h_feet = np.zeros((12, STATE_SIZE))
        for i in range(4):
            self._h_feet[3 * i: 3 * i + 3, 0:3] = -np.eye(3)
            self._h_feet[3 * i: 3 * i + 3, 6 + 3 * i: 9 + 3 * i] = np.eye(3)
        self._r_feet = np.full(12, config.kinematic_position_noise_m**2)
        self._h_velocity = np.zeros((3, STATE_SIZE))
        self._h_velocity[:, 3:6] = np.eye(3)
        self._r_velocity_diag = np.full(3, config.kinematic_velocity_noise_mps**2)
        self._r_velocity = np.diag(self._r_velocity_diag)
        self._h_height = [np.zeros((1, STATE_SIZE)) for _ in range(4)]
        for i, h in enumerate(self._h_height):
            h[0, 8 + 3 * i] = 1.0
        self._y_height = np.full(1, self._foot_height)
        self._r_height = np.full(1, config.foot_height_noise_m**2)
        self._noise_by_stance: dict[bytes, tuple[FloatArray, FloatArray]] = {}
        self._native: Any = None
        if config.numerics is Numerics.COMPILED:
            native = native_module()
            model = native.EstimatorModel()
            model.dt, model.gravity, model.foot_height = dt, g, self._foot_height
            model.foot_position_variance = config.kinematic_position_noise_m**2
            model.velocity_variance = config.kinematic_velocity_noise_mps**2
            model.height_variance = config.foot_height_noise_m**2
            model.gate_chi2 = config.contact_gate_chi2
            self._native = native.KalmanCycle(robot.native, model)
            self._v_local = np.zeros(NV)

    @property
    def last(self) -> Estimate | None:
        """The last good estimate (None before the first)."""
        return self._last

    def _process_noise(self, stance: NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
        """Q of the predict step for this stance set (stance feet drift, swing feet are free) and its diagonal,
        cached (read-only)."""
        key = stance.tobytes()
        cached = self._noise_by_stance.get(key)
        if cached is None:
            cfg, dt = self.config, self.dt
            diag = np.empty(STATE_SIZE)
            diag[0:3] = cfg.position_noise_m_sqrts**2 * dt
            diag[3:6] = cfg.accel_noise_mps2_sqrthz**2 * dt
            for i in range(4):
                density = cfg.stance_foot_noise_mps_sqrthz if stance[i] else cfg.swing_foot_noise_mps_sqrthz
                diag[6 + 3 * i: 9 + 3 * i] = density**2 * dt
            q = np.diag(diag)
            q.setflags(write=False)
            diag.setflags(write=False)
            cached = self._noise_by_stance[key] = (q, diag)
        return cached

    # ------------------------------------------------------------------ kinematics
    def leg_kinematics(self, joint_position: FloatArray, joint_velocity: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(4, 3) foot positions in the base frame and (4, 3) foot velocities relative to the base (base
        frame, from the joints alone)."""
        model, data = self.robot.model, self._data
        q = self._q_local
        q[7:] = self.robot.joints_to_pinocchio(joint_position)
        qd = self.robot.joints_to_pinocchio(joint_velocity)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        positions = np.empty((4, 3))
        velocities = np.empty((4, 3))
        for i, fid in enumerate(self.robot.foot_frame_ids):
            positions[i] = data.oMf[fid].translation
            velocities[i] = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3, 6:] @ qd
        return positions, velocities

    # ------------------------------------------------------------------ input checks
    def check_input(self, measurement: EstimatorInput) -> Rejection | None:
        """None if the input may be used, else why it may not."""
        imu, joints = measurement.imu, measurement.joints
        arrays = (("orientation", imu.orientation_xyzw, 4), ("angular velocity", imu.angular_velocity_body, 3),
                  ("linear acceleration", imu.linear_acceleration_body, 3),
                  ("joint position", joints.position_rad, NUM_JOINTS),
                  ("joint velocity", joints.velocity_radps, NUM_JOINTS), ("stance", measurement.stance, 4))
        for name, value, size in arrays:
            if np.shape(value) != (size,):
                return Rejection("shape", f"{name} has shape {np.shape(value)}, expected ({size},)")
            if name != "stance" and not np.isfinite(value).all():
                return Rejection("non_finite", f"{name} is not finite")
        if not math.isfinite(measurement.stamp_s):
            return Rejection("non_finite", "stamp is not finite")
        if measurement.stamp_s <= self._last_stamp:
            return Rejection("stale", f"stale stamp {measurement.stamp_s:.6f} s (last {self._last_stamp:.6f} s)")
        imu_stamp = measurement.stamp_s if measurement.imu_stamp_s is None else measurement.imu_stamp_s
        if not math.isfinite(imu_stamp) or measurement.stamp_s - imu_stamp > self.config.imu_timeout_s + 1e-12:
            return Rejection("stale_imu", f"the IMU reading is {(measurement.stamp_s - imu_stamp) * 1e3:.1f} ms older "
                                          f"than the joint state (imu_timeout_s {self.config.imu_timeout_s} s)")
        norm = float(np.linalg.norm(imu.orientation_xyzw))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            return Rejection("quaternion", f"orientation quaternion has norm {norm:.6f}, expected 1")
        previous = self._last_input
        if previous is not None:
            step = float(np.max(np.abs(joints.position_rad - previous.joints.position_rad)))
            if step > self.config.max_joint_step_rad:
                return Rejection("jump", f"joint position jumped by {step:.3f} rad in one cycle")
            dot = abs(float(np.dot(imu.orientation_xyzw, previous.imu.orientation_xyzw))) / norm
            angle = 2.0 * math.acos(min(1.0, dot))
            if angle > self.config.max_orientation_step_rad:
                return Rejection("jump", f"orientation jumped by {angle:.3f} rad in one cycle")
        return None

    # ------------------------------------------------------------------ the filter
    def _initialise(self, rotation: FloatArray, feet_base: FloatArray) -> None:
        """Prior: base above the origin at the height that puts the feet on the ground, at rest."""
        cfg = self.config
        feet_world_rel = feet_base @ rotation.T
        x = np.zeros(STATE_SIZE)
        x[2] = self._foot_height - float(np.mean(feet_world_rel[:, 2]))
        x[6:] = (x[0:3] + feet_world_rel).reshape(-1)
        p = np.diag(np.r_[np.full(3, cfg.initial_position_std_m**2), np.full(3, cfg.initial_velocity_std_mps**2),
                          np.full(12, cfg.initial_position_std_m**2)])
        self.filter = LinearKalmanFilter(x, p)

    def _skipped_cycles(self, stamp_s: float) -> int:
        """The control cycles since the last input used that brought none (0 when every cycle's input comes, as in
        the in-process loop and in lockstep; the realtime node skips the states it falls behind on, and a rejected
        input leaves its cycle without one)."""
        if not math.isfinite(self._last_stamp):
            return 0
        return max(0, round((stamp_s - self._last_stamp) / self.dt) - 1)

    def _predict_skipped(self, kf: LinearKalmanFilter, cycles: int, noise: FloatArray) -> None:
        """The predict step of each cycle without an input, at constant velocity (no accelerometer reading of its
        own): p += v dt, and that cycle's process noise, so that the position keeps up with the time that passed."""
        no_acceleration = np.zeros(STATE_SIZE)
        for _ in range(cycles):
            kf.predict(self._f, no_acceleration, noise)

    def _filter_python(self, kf: LinearKalmanFilter, measurement: EstimatorInput, candidates: NDArray[np.bool_],
                       noise: FloatArray) -> NDArray[np.bool_]:
        """Predict and update ``kf`` (module docstring); the candidates that passed the gate."""
        cfg, dt = self.config, self.dt
        imu, joints = measurement.imu, measurement.joints
        rotation = _rotation_from_xyzw(imu.orientation_xyzw)
        feet_base, feet_velocity_base = self.leg_kinematics(joints.position_rad, joints.velocity_radps)
        # Predict.
        acc = rotation @ imu.linear_acceleration_body + self._gravity
        u = np.zeros(STATE_SIZE)
        u[0:3] = 0.5 * dt * dt * acc
        u[3:6] = dt * acc
        kf.predict(self._f, u, noise)
        # Kinematic foot positions, every foot.
        omega = imu.angular_velocity_body
        h_rows = [self._h_feet]
        y_rows = [(feet_base @ rotation.T).reshape(-1)]
        r_diag = [self._r_feet]
        trusted = candidates.copy()
        indices = np.flatnonzero(candidates)
        if indices.size:
            # Each foot's velocity relative to the base, omega x r + J qd (np.cross's arithmetic, without its
            # argument handling), then the base velocity each stance foot implies; one gate solve for all of them.
            r = feet_base[indices]
            relative = np.column_stack((omega[1] * r[:, 2] - omega[2] * r[:, 1],
                                        omega[2] * r[:, 0] - omega[0] * r[:, 2],
                                        omega[0] * r[:, 1] - omega[1] * r[:, 0])) + feet_velocity_base[indices]
            velocities = -(relative @ rotation.T)
            residuals = velocities - kf.x[3:6]
            gate_covariance = kf.p[3:6, 3:6] + self._r_velocity  # H P H^T + R of a velocity row block
            distances = np.einsum("ij,ji->i", residuals, np.linalg.solve(gate_covariance, residuals.T))
            for i, velocity, distance in zip(indices, velocities, distances, strict=True):
                if float(distance) > cfg.contact_gate_chi2:
                    trusted[i] = False
                    self.rejected_contacts += 1
                    continue
                h_rows += (self._h_velocity, self._h_height[i])
                y_rows += (velocity, self._y_height)
                r_diag += (self._r_velocity_diag, self._r_height)
        kf.update(np.vstack(h_rows), np.concatenate(y_rows), np.diag(np.concatenate(r_diag)))
        return trusted

    def _filter_compiled(self, kf: LinearKalmanFilter, measurement: EstimatorInput, candidates: NDArray[np.bool_],
                         noise_diagonal: FloatArray) -> NDArray[np.bool_]:
        """``_filter_python`` in C++ (``anymal_lqr._native.KalmanCycle``), ``kf``'s mean and covariance in place."""
        imu, joints = measurement.imu, measurement.joints
        q, v = self._q_local, self._v_local
        q[7:] = self.robot.joints_to_pinocchio(joints.position_rad)
        v[6:] = self.robot.joints_to_pinocchio(joints.velocity_radps)
        trusted = np.array(self._native.step(
            np.asarray(imu.orientation_xyzw, dtype=np.float64), np.asarray(imu.linear_acceleration_body, np.float64),
            np.asarray(imu.angular_velocity_body, dtype=np.float64), q, v,
            candidates.tolist(), noise_diagonal, kf.x, kf.p), dtype=bool)
        self.rejected_contacts += int(np.count_nonzero(candidates)) - int(np.count_nonzero(trusted))
        return trusted

    def update(self, measurement: EstimatorInput) -> Estimate:
        rejection = self.check_input(measurement)
        if rejection is not None:
            self.input_rejections[rejection.kind] += 1
            if self._last is None:
                raise EstimationError(f"the estimator's first input is invalid: {rejection.message}")
            last = self._last
            return Estimate(last.state, last.position_std_m, last.velocity_std_mps, np.zeros(4, dtype=bool),
                            rejection)
        imu, joints = measurement.imu, measurement.joints
        stance = np.asarray(measurement.stance, dtype=bool)
        t = measurement.stamp_s
        entered = stance & ~self._previous_stance
        self._stance_since[entered] = t
        self._stance_since[~stance] = math.inf
        self._previous_stance = stance.copy()
        if self.filter is None:
            feet_base, _ = self.leg_kinematics(joints.position_rad, joints.velocity_radps)
            self._initialise(_rotation_from_xyzw(imu.orientation_xyzw), feet_base)
            self._stance_since[stance] = -math.inf  # standing at start-up: trusted at once
        kf = self.filter
        assert kf is not None
        # Stance feet in trusted contact give base velocity and foot height rows, gated.
        candidates = stance & (t - self._stance_since >= self.config.contact_settle_s - 1e-12)
        noise, noise_diagonal = self._process_noise(stance)
        skipped = self._skipped_cycles(t)
        if skipped:
            self._predict_skipped(kf, skipped, noise)
        if self._native is not None:
            trusted = self._filter_compiled(kf, measurement, candidates, noise_diagonal)
        else:
            trusted = self._filter_python(kf, measurement, candidates, noise)
        omega = imu.angular_velocity_body
        state = RobotState(
            base_position_world=kf.x[0:3].copy(),
            base_quaternion_xyzw=np.asarray(imu.orientation_xyzw, dtype=np.float64),
            base_linear_velocity_world=kf.x[3:6].copy(),
            base_angular_velocity_body=np.asarray(omega, dtype=np.float64),
            joint_position=np.asarray(joints.position_rad, dtype=np.float64),
            joint_velocity=np.asarray(joints.velocity_radps, dtype=np.float64),
        )
        diag = np.sqrt(np.diagonal(kf.p))
        estimate = Estimate(state, diag[0:3].copy(), diag[3:6].copy(), trusted)
        self._last = estimate
        self._last_stamp = t
        self._last_input = measurement
        return estimate
