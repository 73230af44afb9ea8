"""The emulated hardware between the physics and the software: ANYmal's IMU, joint encoders and
series-elastic actuators (issue 17). ``HardwareConfig.ideal()`` (the default) switches all of it off:
the software then reads the simulator's exact state and the commanded torque acts at once.

Each part has its own fields and its own zero ("ideal") setting. The ``anymal`` values are the
``hardware.*`` entries of the emulator in ``params/anymal_lqr.yaml`` (``hardware_profile: anymal``, or
``--hardware anymal``); their sources:

* IMU, an Xsens MTi-100 class unit as on ANYmal B (values of the MTi 10/100-series user manual,
  Xsens MT0605P, as we read them; not measured here):
  * gyro white noise 0.01 deg/s/sqrt(Hz), a constant bias per axis drawn with std 10 deg/h (its
    in-run bias stability);
  * accelerometer white noise 60 ug/sqrt(Hz), a constant bias per axis with std 15 ug;
  * the orientation output of the unit's own attitude filter: roll and pitch carry a first-order
    Gauss-Markov error of std 0.25 deg (the dynamic roll/pitch accuracy of the data sheet) and
    correlation time 2 s (ours); yaw drifts with the integrated gyro error (no magnetometer indoors).
  * Gyro and accelerometer are the mean of the unit's samples over the control period (its internal
    2 kHz sampling and averaging), here the mean over the physics substeps.
* Joint encoders: positions quantised to 2 pi / 2^16 rad (a 16-bit absolute output encoder, ANYdrive;
  Hutter et al., "ANYmal - a highly mobile and dynamic quadrupedal robot", IROS 2016), velocities with
  white noise of std 0.02 rad/s (ours: the encoder differentiated at 400 Hz and filtered).
* Actuators (ANYdrive SEAs): the applied torque follows the command through a first-order lag of
  70 Hz bandwidth (Hutter et al. 2016: "a torque control bandwidth of more than 70 Hz"), after a
  transport delay of one control cycle (the command reaches the drives with the next cycle's
  communication). The command is clamped to ``EmulatorConfig.torque_limit_nm`` first.
* Actuator envelope (issue 34; ``TorqueEnvelope``): the torque a drive can apply falls with its joint speed. With
  peak torque tau_p and maximum speed w_max, a drive that pushes the way its joint turns (motoring) has
  tau_p (1 - |w| / w_max) (zero at and beyond w_max), one that pushes against it (braking) has tau_p. The SEA's
  lagged torque is clipped to it every physics substep, so a joint never turns faster than w_max by its own drive.
  * tau_p = 40 N m: "SEAs with maximum torque of 40 N m" (the paper, Sec. IV; also the QP's limit).
  * w_max = 12 rad/s: ANYdrive's maximum output speed as we read Hutter et al., "ANYmal - a highly mobile and
    dynamic quadrupedal robot" (IROS 2016), not checked here against a data sheet.
  * The controller's constraint QP bounds its torques by the same envelope (``control.actuator_envelope``) at the
    state's joint speeds when the hardware is ``anymal`` (``params.with_hardware``), and at the speeds predicted
    for when the command acts, one cycle's delay plus the lag's time constant later (``envelope_lookahead_s``).
    The prediction assumes the planned stance feet are on the ground, so ``max_envelope_ratio`` can still exceed 1
    where a foot lands late and its stance torque spins a free leg, or a joint speeds up faster than predicted.
  * The straight line from (0, tau_p) to (w_max, 0) is ours: no source here gives the drive's knee speed (where a
    voltage-limited motor starts to lose torque), and the line is the conservative bound of a DC motor whose stall
    torque at its supply voltage is the peak torque.
* Joint friction on the output side (MuJoCo's joint ``frictionloss``, a dry-friction constraint, so a joint sticks
  until its torque breaks away, and ``damping``, viscous): ours, 0.3 N m and 0.05 N m s/rad. ANYdrive's torque loop
  closes over the gearbox (the spring deflection is the measured torque), so the harmonic drive's friction is
  inside the loop and shows as the lag above, not at the joint; what is left at the joint is the output bearing's,
  which no source here quantifies. The same reason is why the gearbox is backdrivable as this model needs it (the
  joint sees the spring's torque, not the rotor's inertia): the rotor's reflected inertia (MuJoCo ``armature``)
  stays 0.

All noise is seeded (``seed``) and drawn from separate streams per part, so the same run gives the same
noise.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, fields, replace

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from anymal_lqr.control.actuator_envelope import TorqueEnvelope
from anymal_lqr.errors import ConfigError, parse_choice
from anymal_lqr.estimation.measurements import ImuReading, JointReading

FloatArray = NDArray[np.float64]



class HardwareProfile(str, enum.Enum):
    """``--hardware``: ``ideal`` (no sensor or actuator model) or ``anymal`` (ANYmal B's)."""

    IDEAL = "ideal"
    ANYMAL = "anymal"

    @classmethod
    def parse(cls, value: str | HardwareProfile) -> HardwareProfile:
        return parse_choice(cls, value, "hardware_profile")


MAX_ACTUATOR_DELAY_CYCLES = 10


@dataclass(frozen=True)
class HardwareConfig:
    """Sensor and actuator model of the emulator; every zero means "ideal" for that part.

    Attributes:
        gyro_noise_density_radps_sqrthz: gyro white noise [rad/s/sqrt(Hz)].
        gyro_bias_radps: std of the constant gyro bias per axis [rad/s].
        accel_noise_density_mps2_sqrthz: accelerometer white noise [m/s^2/sqrt(Hz)].
        accel_bias_mps2: std of the constant accelerometer bias per axis [m/s^2].
        orientation_error_rad: std of the roll and pitch error of the IMU's orientation output [rad].
        orientation_error_correlation_s: correlation time of that error [s].
        encoder_bits: joint position quantisation to 2 pi / 2^bits (0: exact).
        joint_velocity_noise_radps: std of white noise on the joint velocities [rad/s].
        actuator_bandwidth_hz: first-order lag of the applied torque behind the command (0: none).
        actuator_delay_cycles: control cycles between a command and the start of its lag.
        actuator_peak_torque_nm: the drives' peak torque tau_p [N m] (0: no envelope, the emulator's torque limit
            alone).
        actuator_max_speed_radps: the speed at which a motoring drive's torque reaches 0 [rad/s] (0: the peak torque
            at every speed; without a peak torque there is no envelope and it is not used).
        joint_coulomb_friction_nm: dry friction at each joint [N m] (MuJoCo ``frictionloss``; 0: none).
        joint_viscous_friction_nms_per_rad: viscous friction at each joint [N m s/rad] (MuJoCo ``damping``).
        seed: seed of the noise streams.
    """

    gyro_noise_density_radps_sqrthz: float = 0.0
    gyro_bias_radps: float = 0.0
    accel_noise_density_mps2_sqrthz: float = 0.0
    accel_bias_mps2: float = 0.0
    orientation_error_rad: float = 0.0
    orientation_error_correlation_s: float = 2.0
    encoder_bits: int = 0
    joint_velocity_noise_radps: float = 0.0
    actuator_bandwidth_hz: float = 0.0
    actuator_delay_cycles: int = 0
    actuator_peak_torque_nm: float = 0.0
    actuator_max_speed_radps: float = 0.0
    joint_coulomb_friction_nm: float = 0.0
    joint_viscous_friction_nms_per_rad: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("encoder_bits", "actuator_delay_cycles", "seed"):
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                    raise ConfigError(f"hardware.{f.name}={value!r} must be an integer >= 0")
            elif not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"hardware.{f.name}={value!r} must be finite and >= 0")
        if self.orientation_error_correlation_s <= 0.0:
            raise ConfigError(f"hardware.orientation_error_correlation_s={self.orientation_error_correlation_s} "
                              "must be > 0")
        if not (self.encoder_bits == 0 or 8 <= self.encoder_bits <= 32):
            raise ConfigError(f"hardware.encoder_bits={self.encoder_bits} must be 0 (exact) or in 8..32")
        if self.actuator_delay_cycles > MAX_ACTUATOR_DELAY_CYCLES:
            raise ConfigError(f"hardware.actuator_delay_cycles={self.actuator_delay_cycles} must be <= "
                              f"{MAX_ACTUATOR_DELAY_CYCLES}")

    @classmethod
    def ideal(cls, seed: int = 0) -> HardwareConfig:
        return cls(seed=seed)

    def with_seed(self, seed: int) -> HardwareConfig:
        return replace(self, seed=seed)

    @property
    def ideal_sensors(self) -> bool:
        return (self.gyro_noise_density_radps_sqrthz == self.gyro_bias_radps == self.accel_noise_density_mps2_sqrthz
                == self.accel_bias_mps2 == self.orientation_error_rad == self.joint_velocity_noise_radps == 0.0
                and self.encoder_bits == 0)

    @property
    def ideal_actuators(self) -> bool:
        return (self.actuator_bandwidth_hz == 0.0 and self.actuator_delay_cycles == 0
                and self.actuator_peak_torque_nm == 0.0)

    @property
    def joint_friction(self) -> bool:
        return self.joint_coulomb_friction_nm > 0.0 or self.joint_viscous_friction_nms_per_rad > 0.0

    @property
    def envelope(self) -> TorqueEnvelope | None:
        """The drives' torque-speed envelope (None: no envelope)."""
        if self.actuator_peak_torque_nm == 0.0:
            return None
        return TorqueEnvelope(self.actuator_peak_torque_nm, self.actuator_max_speed_radps)

    @property
    def is_ideal(self) -> bool:
        return self.ideal_sensors and self.ideal_actuators and not self.joint_friction


class ActuatorModel:
    """The joint torque the SEAs apply: the command ``actuator_delay_cycles`` late, through a first-order lag,
    within the drives' torque-speed envelope (``TorqueEnvelope``).

    Each control cycle, ``begin_cycle`` takes the new (clamped) command and ``substep_torque`` gives the torque of
    each physics substep from the joint speeds at its start. The lag is discretised exactly for a command held over
    a substep: tau <- tau + (1 - exp(-2 pi f h)) (command - tau); then tau is clipped to the envelope at that speed.
    ``max_envelope_ratio`` is the largest |tau| / available torque before the clip, over every joint and substep
    so far (> 1: the drives were asked for more than they have at that speed).
    """

    def __init__(self, config: HardwareConfig, timestep_s: float, num_joints: int) -> None:
        self.config = config
        self.envelope = config.envelope
        self._pending: deque[FloatArray] = deque([np.zeros(num_joints)] * config.actuator_delay_cycles)
        self._applied = np.zeros(num_joints)
        self._target = np.zeros(num_joints)
        self.max_envelope_ratio = 0.0
        f = config.actuator_bandwidth_hz
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * f * timestep_s) if f > 0.0 else 1.0

    @property
    def applied_torque(self) -> FloatArray:
        """The torque acting now (the last substep's) [N m]."""
        return self._applied.copy()

    def reset(self) -> None:
        """Zero torque applied and pending (the state after ``MujocoEmulator.reset``)."""
        self._applied = np.zeros_like(self._applied)
        self._target = np.zeros_like(self._applied)
        self._pending = deque([np.zeros_like(self._applied) for _ in range(self.config.actuator_delay_cycles)])
        self.max_envelope_ratio = 0.0

    def begin_cycle(self, command: FloatArray) -> None:
        """The command of this control cycle [N m]; the one ``actuator_delay_cycles`` earlier starts acting."""
        self._pending.append(np.asarray(command, dtype=np.float64).copy())
        self._target = self._pending.popleft()

    def substep_torque(self, joint_velocity_radps: FloatArray) -> FloatArray:
        """The torque of the next physics substep [N m], at these joint speeds [rad/s]."""
        self._applied = self._applied + self._alpha * (self._target - self._applied)
        if self.envelope is not None:
            limits = self.envelope.limits(joint_velocity_radps)
            self.max_envelope_ratio = max(self.max_envelope_ratio, float(np.max(limits.ratio(self._applied))))
            self._applied = np.clip(self._applied, limits.lower, limits.upper)
        return self._applied


class SensorModel:
    """Turns the simulator's exact IMU signals and joint state into what the hardware reports.

    One ``measure_*`` call of each per control cycle (``dt`` apart); ideal parts return their input.
    """

    def __init__(self, config: HardwareConfig, dt: float) -> None:
        self.config = config
        self.dt = dt
        gyro, accel, orient, joints = np.random.SeedSequence(config.seed).spawn(4)
        self._gyro_rng = np.random.default_rng(gyro)
        self._accel_rng = np.random.default_rng(accel)
        self._orient_rng = np.random.default_rng(orient)
        self._joint_rng = np.random.default_rng(joints)
        self._gyro_bias = self._gyro_rng.normal(0.0, config.gyro_bias_radps,
                                                3) if config.gyro_bias_radps else np.zeros(3)
        self._accel_bias = (self._accel_rng.normal(0.0, config.accel_bias_mps2, 3) if config.accel_bias_mps2
                            else np.zeros(3))
        # Roll/pitch error (Gauss-Markov, stationary from the start) and integrated yaw error of the AHRS.
        s = config.orientation_error_rad
        self._tilt_error = self._orient_rng.normal(0.0, s, 2) if s else np.zeros(2)
        self._yaw_error = 0.0
        self._tilt_decay = math.exp(-dt / config.orientation_error_correlation_s)
        self._quantum = 2.0 * math.pi / 2**config.encoder_bits if config.encoder_bits else 0.0

    def _white(self, rng: np.random.Generator, density: float) -> FloatArray:
        # White noise of density D sampled as the mean over dt: std D / sqrt(dt).
        return rng.normal(0.0, density / math.sqrt(self.dt), 3) if density else np.zeros(3)

    def measure_imu(self, exact: ImuReading) -> ImuReading:
        cfg = self.config
        gyro_error = self._gyro_bias + self._white(self._gyro_rng, cfg.gyro_noise_density_radps_sqrthz)
        accel = exact.linear_acceleration_body + self._accel_bias + self._white(
            self._accel_rng, cfg.accel_noise_density_mps2_sqrthz)
        orientation = exact.orientation_xyzw
        if cfg.orientation_error_rad or cfg.gyro_bias_radps or cfg.gyro_noise_density_radps_sqrthz:
            s = cfg.orientation_error_rad
            a = self._tilt_decay
            if s:
                self._tilt_error = a * self._tilt_error + self._orient_rng.normal(0.0, s * math.sqrt(1.0 - a * a), 2)
            self._yaw_error += float(gyro_error[2]) * self.dt
            x, y, z, w = exact.orientation_xyzw
            # Error as a small rotation in the world frame (roll, pitch about world x, y; yaw about z).
            error = pin.rpy.rpyToMatrix(self._tilt_error[0], self._tilt_error[1], self._yaw_error)
            q = pin.Quaternion(error @ pin.Quaternion(w, x, y, z).toRotationMatrix())
            q.normalize()
            orientation = np.array([q.x, q.y, q.z, q.w])
        return ImuReading(orientation, exact.angular_velocity_body + gyro_error, accel)

    def measure_joints(self, position_rad: FloatArray, velocity_radps: FloatArray) -> JointReading:
        cfg = self.config
        position = np.round(position_rad / self._quantum) * self._quantum if self._quantum else position_rad.copy()
        velocity = velocity_radps + (self._joint_rng.normal(0.0, cfg.joint_velocity_noise_radps, velocity_radps.shape)
                                     if cfg.joint_velocity_noise_radps else 0.0)
        return JointReading(position, velocity)
