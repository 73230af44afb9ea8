"""ROS 2 parameter files (``node: ros__parameters: ...``) read without ROS, turned into config objects.

The same YAML is passed to the nodes with ``--ros-args --params-file``. Nested keys are flattened
with dots, as ROS 2 does (``trot: {swing_duration_s: 0.3}`` is the parameter
``trot.swing_duration_s``). Parameters under ``/**`` apply to every node. Unknown names are an
error, so a typo cannot silently fall back to a default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from anymal_lqr.control.constraint_qp import ConstraintQpConfig
from anymal_lqr.control.controller import ControllerConfig
from anymal_lqr.errors import ConfigError
from anymal_lqr.estimation.state_estimator import EstimatorConfig
from anymal_lqr.planning.footstep_mpc import FootstepMpcConfig
from anymal_lqr.planning.gait import GaitConfig, GaitName
from anymal_lqr.planning.planner import FootholdConfig, PlannerConfig, VelocityIntegralConfig
from anymal_lqr.planning.step_timing import StepTimingConfig
from anymal_lqr.planning.swing import SwingConfig
from anymal_lqr.sim.emulator import EmulatorConfig
from anymal_lqr.sim.faults import FaultConfig
from anymal_lqr.sim.hardware import HardwareConfig, HardwareProfile
from anymal_lqr.sim.loop import StateSource

DEFAULT_PARAMS_PATH = Path(__file__).resolve().parent.parent / "params" / "anymal_lqr.yaml"
NODE_NAMES = ("footstep_mpc", "trajectory_generator", "controller", "emulator", "state_estimator")
TOOL_NODE_NAMES = ("bridge", "viewer")
"""Optional nodes with their own section in the parameter file but no locomotion configs
(``anymal_lqr.remote.zenoh_link``)."""
SHARED_PARAMETERS = frozenset(
    {"gait", "control_period_s", "start_delay_s", "swing_duration_s", "transition_steps", "com_height_m",
     "gravity_mps2",
     "state_source", "numerics"}
)
"""Parameter names (without a gait prefix) that every node receives and only some read."""
WILDCARD = "/**"

ParameterDict = dict[str, Any]


def _flatten(prefix: str, value: Any, out: ParameterDict) -> None:
    if isinstance(value, dict):
        for key, sub in value.items():
            _flatten(f"{prefix}.{key}" if prefix else str(key), sub, out)
    else:
        out[prefix] = value


@dataclass(frozen=True)
class ParameterFile:
    """Flattened parameters of each node (``/**`` entries merged into every node)."""

    path: str
    nodes: dict[str, ParameterDict]

    def node(self, name: str) -> ParameterDict:
        return dict(self.nodes.get(name, {}))


def load_parameter_file(path: str | Path | None = None) -> ParameterFile:
    """Read a ROS 2 parameter file; ``None`` reads ``params/anymal_lqr.yaml``."""
    path = Path(path) if path is not None else DEFAULT_PARAMS_PATH
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"parameter file {path} does not exist") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"parameter file {path} is not valid YAML: {exc}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"parameter file {path} must map node names to 'ros__parameters'")
    flat: dict[str, ParameterDict] = {}
    for node, body in raw.items():
        if not isinstance(body, dict) or set(body) != {"ros__parameters"}:
            raise ConfigError(f"{path}: entry {node!r} must contain exactly 'ros__parameters'")
        out: ParameterDict = {}
        _flatten("", body["ros__parameters"] or {}, out)
        flat[str(node).lstrip("/") if node != WILDCARD else WILDCARD] = out
    known = NODE_NAMES + TOOL_NODE_NAMES
    unknown = set(flat) - set(known) - {WILDCARD}
    if unknown:
        raise ConfigError(f"{path}: unknown node(s) {sorted(unknown)}; expected {list(known)} or '/**'")
    shared = flat.get(WILDCARD, {})
    nodes = {name: {**shared, **flat.get(name, {})} for name in NODE_NAMES}
    nodes.update({name: dict(flat.get(name, {})) for name in TOOL_NODE_NAMES})  # no shared locomotion values
    return ParameterFile(str(path), nodes)


class _Reader:
    """Takes parameters by name and reports the ones nobody asked for."""

    def __init__(self, node: str, params: ParameterDict, gait: GaitName) -> None:
        self.node = node
        self.params = params
        self.gait = gait
        self.used: set[str] = set()

    def get(self, name: str, default: Any) -> Any:
        """The gait-specific ``<gait>.<name>`` if present, else ``<name>``, else ``default``."""
        for key in (f"{self.gait.value}.{name}", name):
            if key in self.params:
                self.used.add(key)
                value = self.params[key]
                if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
                    value = float(value)
                if default is not None and not isinstance(value, type(default)):
                    raise ConfigError(
                        f"parameter {self.node}.{key}={value!r} has type {type(value).__name__}, "
                        f"expected {type(default).__name__}"
                    )
                return value
        return default

    def check_unused(self) -> None:
        """Raise if a parameter of this node (or of its gait) was never read: it is a typo.

        Shared parameters (``/**`` in the file, ``SHARED_PARAMETERS``) reach every node and are read by
        some of them only, so they are not reported.
        """
        other_gaits = tuple(f"{g.value}." for g in GaitName if g is not self.gait)
        own_gait = f"{self.gait.value}."
        shell = SHELL_PARAMETERS.get(self.node, {})
        unused = {
            k for k in self.params
            if k not in self.used and not k.startswith(other_gaits)
            and k.removeprefix(own_gait) not in SHARED_PARAMETERS and k not in shell
        }
        if unused:
            raise ConfigError(f"unknown parameter(s) for node {self.node}: {sorted(unused)}")


@dataclass(frozen=True)
class LocomotionParameters:
    """The configs every part of the stack is built from."""

    planner: PlannerConfig
    controller: ControllerConfig
    emulator: EmulatorConfig
    faults: FaultConfig = field(default_factory=FaultConfig)
    """Faults the emulator injects (``fault_*`` parameters of the emulator; off by default)."""
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    state_source: str = "ground_truth"
    """What the planner and controller read: ``ground_truth`` or ``estimator`` (``anymal_lqr.sim.loop.StateSource``)."""
    anymal_hardware: HardwareConfig = field(default_factory=HardwareConfig)
    """The ``hardware.*`` values: what ``hardware_profile: anymal`` (or ``--hardware anymal``) applies."""


def locomotion_parameters(params: ParameterFile, gait: str | GaitName | None = None) -> LocomotionParameters:
    """Build the configs for ``gait`` (default: the file's ``gait``) from a parameter file."""
    shared_params = params.node("footstep_mpc")
    gait_name = GaitName.parse(gait if gait is not None else shared_params.get("gait", "trot"))
    readers = {n: _Reader(n, params.node(n), gait_name) for n in NODE_NAMES}
    mpc_r, traj_r, ctrl_r, emu_r, est_r = (readers[n] for n in NODE_NAMES)
    defaults_mpc = FootstepMpcConfig()
    defaults_gait = GaitConfig()
    period = mpc_r.get("control_period_s", 0.0025)
    swing_duration = mpc_r.get("swing_duration_s", defaults_gait.swing_duration_s)
    gait_cfg = GaitConfig(
        gait=gait_name,
        swing_duration_s=swing_duration,
        start_delay_s=mpc_r.get("start_delay_s", defaults_gait.start_delay_s),
        transition_steps=mpc_r.get("transition_steps", defaults_gait.transition_steps),
    )
    mpc_cfg = FootstepMpcConfig(
        swing_duration_s=swing_duration,
        com_height_m=mpc_r.get("com_height_m", defaults_mpc.com_height_m),
        gravity_mps2=mpc_r.get("gravity_mps2", defaults_mpc.gravity_mps2),
        horizon_steps=mpc_r.get("horizon_steps", defaults_mpc.horizon_steps),
        velocity_weight=mpc_r.get("velocity_weight", defaults_mpc.velocity_weight),
        step_weight=mpc_r.get("step_weight", defaults_mpc.step_weight),
        kinematic_bound_m=mpc_r.get("kinematic_bound_m", defaults_mpc.kinematic_bound_m),
        pacing_offset_m=mpc_r.get("pacing_offset_m", defaults_mpc.pacing_offset_m),
    )
    footholds = FootholdConfig(
        radius_m=mpc_r.get("foothold_radius_m", FootholdConfig().radius_m),
        angle_rad=mpc_r.get("foothold_angle_rad", FootholdConfig().angle_rad),
    )
    sw = SwingConfig()
    swing = SwingConfig(
        apex_height_m=traj_r.get("apex_height_m", sw.apex_height_m),
        freeze_before_touchdown_s=traj_r.get("freeze_before_touchdown_s", sw.freeze_before_touchdown_s),
        touchdown_depth_m=traj_r.get("touchdown_depth_m", sw.touchdown_depth_m),
        max_descent_s=traj_r.get("max_descent_s", sw.max_descent_s),
        late_retarget_speed_mps=traj_r.get("late_retarget_speed_mps", sw.late_retarget_speed_mps),
        late_retarget_until_s=traj_r.get("late_retarget_until_s", sw.late_retarget_until_s),
    )
    pl = PlannerConfig()
    planner = PlannerConfig(
        gait=gait_cfg,
        mpc=mpc_cfg,
        footholds=footholds,
        swing=swing,
        base_height_m=traj_r.get("base_height_m", pl.base_height_m),
        control_period_s=period,
        max_yaw_error_rad=traj_r.get("max_yaw_error_rad", pl.max_yaw_error_rad),
        kind=mpc_r.get("planner", pl.kind.value),
        velocity_integral=VelocityIntegralConfig(**{
            f.name: mpc_r.get(f"velocity_integral_{f.name}", getattr(pl.velocity_integral, f.name))
            for f in fields(VelocityIntegralConfig)
        }),
        step_timing=StepTimingConfig(**{
            f.name: mpc_r.get(f"step_timing_{f.name}", getattr(pl.step_timing,
                                                               f.name)) for f in fields(StepTimingConfig)
        }),
    )
    c = ControllerConfig()
    qp = ConstraintQpConfig(
        friction_coefficient=ctrl_r.get("friction_coefficient", c.qp.friction_coefficient),
        min_normal_force_n=ctrl_r.get("min_normal_force_n", c.qp.min_normal_force_n),
        torque_limit_nm=ctrl_r.get("torque_limit_nm", c.qp.torque_limit_nm),
        max_joint_speed_radps=ctrl_r.get("max_joint_speed_radps", c.qp.max_joint_speed_radps),
        envelope_lookahead_s=ctrl_r.get("envelope_lookahead_s", c.qp.envelope_lookahead_s),
        objective=ctrl_r.get("qp_objective", c.qp.objective.value),
        torque_regularization=ctrl_r.get("qp_torque_regularization", c.qp.torque_regularization),
    )
    controller = ControllerConfig(
        kind=ctrl_r.get("base_controller", c.kind.value),
        linearization=ctrl_r.get("linearization", c.linearization.value),
        riccati=ctrl_r.get("riccati", c.riccati.value),
        numerics=ctrl_r.get("numerics", c.numerics.value),
        **{name: ctrl_r.get(name, getattr(c, name)) for name in _CONTROLLER_FLOATS},
        qp=qp,
        latency_compensation_cycles=ctrl_r.get("latency_compensation_cycles", c.latency_compensation_cycles),
        control_period_s=period,
    )
    e = EmulatorConfig()
    h = HardwareConfig()
    anymal_hardware = HardwareConfig(**{
        k.name: emu_r.get(f"hardware.{k.name}", getattr(h, k.name)) for k in fields(HardwareConfig) if k.name != "seed"
    })
    profile = HardwareProfile.parse(emu_r.get("hardware_profile", HardwareProfile.IDEAL.value))
    emulator = EmulatorConfig(
        control_period_s=period,
        substeps=emu_r.get("substeps", e.substeps),
        ground_friction=emu_r.get("ground_friction", e.ground_friction),
        torque_limit_nm=emu_r.get("torque_limit_nm", e.torque_limit_nm),
        hardware=anymal_hardware if profile is HardwareProfile.ANYMAL else HardwareConfig.ideal(),
    )
    ec = EstimatorConfig()
    estimator = EstimatorConfig(
        **{k.name: est_r.get("estimator_gravity_mps2" if k.name == "gravity_mps2" else k.name, getattr(ec, k.name))
           for k in fields(EstimatorConfig) if k.name != "numerics"},
        numerics=est_r.get("numerics", ec.numerics.value),
    )
    source = next((r.params["state_source"] for r in readers.values() if "state_source" in r.params), "ground_truth")
    state_source = StateSource.parse(source).value
    f = FaultConfig()
    faults = FaultConfig(**{k.name: emu_r.get(f"fault_{k.name}", getattr(f, k.name)) for k in fields(FaultConfig)})
    for r in readers.values():
        r.check_unused()
    return LocomotionParameters(planner, controller, emulator, faults, estimator, state_source, anymal_hardware)


def with_hardware(params: LocomotionParameters, profile: str | HardwareProfile) -> LocomotionParameters:
    """Same parameters with the emulator's hardware model set to ``profile`` (``ideal`` or ``anymal``: the
    file's ``hardware.*`` values), and the controller's QP bounding its torques by those drives' torque-speed
    envelope (``controller_joint_speed_limit``) at the speeds its commands act at (``controller_envelope_lookahead``),
    as ``with_friction`` gives it the ground's mu."""
    chosen = HardwareProfile.parse(profile)
    hardware = params.anymal_hardware if chosen is HardwareProfile.ANYMAL else HardwareConfig.ideal()
    qp = replace(params.controller.qp, max_joint_speed_radps=controller_joint_speed_limit(hardware),
                 envelope_lookahead_s=controller_envelope_lookahead(hardware, params.planner.control_period_s))
    return replace(params, emulator=replace(params.emulator, hardware=hardware),
                   controller=replace(params.controller, qp=qp))


def controller_joint_speed_limit(hardware: HardwareConfig) -> float:
    """The controller's ``max_joint_speed_radps`` on this hardware: its drives' maximum speed when they have a
    torque-speed envelope, else 0 (the flat torque limit; the ideal profile's torque acts as commanded)."""
    envelope = hardware.envelope
    return envelope.max_speed_radps if envelope is not None else 0.0


def hardware_controller_parameters(params: LocomotionParameters, profile: str | HardwareProfile) -> dict[str, float]:
    """The controller node's parameters that ``with_hardware`` sets for ``profile``: its QP's envelope, by name."""
    qp = with_hardware(params, profile).controller.qp
    return {"max_joint_speed_radps": qp.max_joint_speed_radps, "envelope_lookahead_s": qp.envelope_lookahead_s}


def controller_envelope_lookahead(hardware: HardwareConfig, control_period_s: float) -> float:
    """The controller's ``envelope_lookahead_s`` on this hardware [s]: from a command to the torque it becomes,
    the drives' transport delay plus their lag's time constant 1 / (2 pi f); 0 without an envelope."""
    if hardware.envelope is None:
        return 0.0
    lag_s = 1.0 / (2.0 * math.pi * hardware.actuator_bandwidth_hz) if hardware.actuator_bandwidth_hz > 0.0 else 0.0
    return hardware.actuator_delay_cycles * control_period_s + lag_s


_CONTROLLER_FLOATS = (
    "q_pose", "q_velocity", "r_stance", "r_swing_factor", "fd_step", "swing_kp", "swing_kd",
    "base_kp_linear", "base_kd_linear", "base_kp_angular", "base_kd_angular",
)


def with_friction(params: LocomotionParameters, mu: float) -> LocomotionParameters:
    """Same parameters with the ground friction and the controller's friction cones set to ``mu``."""
    if not (isinstance(mu, int | float) and math.isfinite(mu) and mu > 0.0):
        raise ConfigError(f"friction={mu!r} must be finite and > 0")
    qp = replace(params.controller.qp, friction_coefficient=mu)
    return replace(params, controller=replace(params.controller, qp=qp),
                   emulator=replace(params.emulator, ground_friction=mu))


@dataclass(frozen=True)
class ParameterSpec:
    """A declared ROS parameter: its name, description and inclusive numeric range (None: not numeric)."""

    name: str
    description: str
    low: float | None = None
    high: float | None = None


_SHARED_SPECS = (
    ParameterSpec("control_period_s", "control period of every module [s] (400 Hz)", 1e-4, 0.02),
    ParameterSpec("gait", "gait at start-up: trot, pace or stand"),
    ParameterSpec("start_delay_s", "standing time before the first lift-off [s]", 0.0, 60.0),
    ParameterSpec("com_height_m", "z_CoM of the LIPM [m]", 0.1, 1.0),
    ParameterSpec("gravity_mps2", "|g| of the LIPM [m/s^2]", 1.0, 20.0),
    *(ParameterSpec(f"{g}.swing_duration_s", f"T_s for {g} [s]", 0.05, 2.0) for g in ("trot", "pace")),
    ParameterSpec("pace.transition_steps", "trot steps that narrow the stance before pacing", 0, 100),
    ParameterSpec("state_source", "what the planner and controller read on /odom: ground_truth (the emulator "
                                  "publishes its exact state) or estimator (the state_estimator node's)"),
    ParameterSpec("numerics", "where the fast path's dynamics terms, linearisation, Newton-Kleinman, the "
                              "footstep MPC's QPs and the estimator's filter cycle run: compiled (C++) or python "
                              "(their oracle)"),
)
_HARDWARE_SPECS = (
    ParameterSpec("hardware_profile",
                  "emulated hardware: ideal (exact sensors, instant torque) or anymal (hardware.*)"),
    ParameterSpec("hardware.gyro_noise_density_radps_sqrthz", "anymal: gyro white noise [rad/s/sqrt(Hz)]", 0.0, 1.0),
    ParameterSpec("hardware.gyro_bias_radps", "anymal: std of the constant gyro bias [rad/s]", 0.0, 1.0),
    ParameterSpec("hardware.accel_noise_density_mps2_sqrthz", "anymal: accelerometer white noise [m/s^2/sqrt(Hz)]",
                  0.0, 10.0),
    ParameterSpec("hardware.accel_bias_mps2", "anymal: std of the constant accelerometer bias [m/s^2]", 0.0, 10.0),
    ParameterSpec("hardware.orientation_error_rad", "anymal: std of the IMU's roll/pitch output error [rad]", 0.0, 0.5),
    ParameterSpec("hardware.orientation_error_correlation_s", "anymal: correlation time of that error [s]", 1e-3, 1e4),
    ParameterSpec("hardware.encoder_bits", "anymal: joint encoder resolution 2 pi / 2^bits (0: exact)", 0, 32),
    ParameterSpec("hardware.joint_velocity_noise_radps", "anymal: std of joint velocity noise [rad/s]", 0.0, 10.0),
    ParameterSpec("hardware.actuator_bandwidth_hz", "anymal: first-order torque lag of the SEAs (0: none) [Hz]",
                  0.0, 1e4),
    ParameterSpec("hardware.actuator_delay_cycles", "anymal: cycles from a command to its lag", 0, 10),
    ParameterSpec("hardware.actuator_peak_torque_nm", "anymal: the drives' peak torque (0: no torque-speed "
                  "envelope) [N m]", 0.0, 1e3),
    ParameterSpec("hardware.actuator_max_speed_radps", "anymal: joint speed where a motoring drive's torque is 0 "
                  "(0: none) [rad/s]", 0.0, 1e3),
    ParameterSpec("hardware.joint_coulomb_friction_nm", "anymal: dry joint friction [N m]", 0.0, 100.0),
    ParameterSpec("hardware.joint_viscous_friction_nms_per_rad", "anymal: viscous joint friction [N m s/rad]",
                  0.0, 100.0),
)
PARAMETER_SPECS: dict[str, tuple[ParameterSpec, ...]] = {
    "footstep_mpc": _SHARED_SPECS + (
        ParameterSpec("planner", "footstep planner: robust (ours, default) or paper (Eqs. (5)-(10) as published)"),
        ParameterSpec("velocity_integral_gain_per_s", "robust planner: integral gain on the step-mean velocity "
                      "error [1/s]", 0.0, 100.0),
        ParameterSpec("velocity_integral_error_window_mps", "robust planner: step-mean velocity errors up to this "
                      "are integrated [m/s]", 1e-6, 5.0),
        ParameterSpec("velocity_integral_limit_mps", "robust planner: bound on the velocity bias [m/s]", 0.0, 2.0),
        ParameterSpec("step_timing_enabled", "robust planner: adapt the touchdown time (Khadiv et al. 2020)"),
        ParameterSpec("step_timing_candidate_spacing_s", "robust planner: spacing of the candidate touchdowns [s]",
                      1e-3, 0.5),
        ParameterSpec("step_timing_min_swing_s", "robust planner: shortest adapted swing [s]", 0.0, 5.0),
        ParameterSpec("step_timing_min_remaining_s", "robust planner: nearest candidate touchdown [s]", 0.0, 1.0),
        ParameterSpec("step_timing_time_weight", "robust planner: cost of moving a touchdown [Q (m/s)^2 / s^2]",
                      0.0, 1e9),
        ParameterSpec("step_timing_max_advance_rate", "robust planner: the gait clock runs at most (1 + this) x "
                      "time while advancing", 1e-3, 100.0),
        ParameterSpec("step_timing_min_velocity_error_mps",
                      "robust planner: adapt the touchdown only while its Eq. (6) "
                      "velocity is off the desired one by more than this [m/s]", 0.0, 10.0),
        ParameterSpec("horizon_steps", "N, steps predicted by the MPC", 1, 20),
        ParameterSpec("velocity_weight", "Q_i of Eqs. (8)-(9)", 1e-6, 1e9),
        ParameterSpec("step_weight", "R_i of Eqs. (8)-(9)", 0.0, 1e9),
        ParameterSpec("kinematic_bound_m", "d of Eq. (7) [m]", 1e-3, 2.0),
        ParameterSpec("foothold_radius_m", "r of Eq. (10) [m]", 0.1, 0.8),
        *(ParameterSpec(f"{g}.pacing_offset_m", f"r_y of Eq. (9) for {g} [m]", 0.0, 0.5) for g in ("trot", "pace")),
        *(ParameterSpec(f"{g}.foothold_angle_rad", f"theta_0 of Eq. (10) for {g} [rad]", 0.0, 1.57)
          for g in ("trot", "pace")),
    ),
    "trajectory_generator": _SHARED_SPECS + (
        ParameterSpec("apex_height_m", "swing apex above lift-off [m]", 1e-3, 0.3),
        ParameterSpec("freeze_before_touchdown_s", "the swing target stops following the foothold freely this "
                      "long before touchdown [s]", 0.0, 1.0),
        ParameterSpec("late_retarget_speed_mps", "after that it moves towards the foothold at at most this speed "
                      "[m/s] (0: frozen; robust planner only)", 0.0, 10.0),
        ParameterSpec("late_retarget_until_s", "...until this long before touchdown [s]", 0.0, 1.0),
        ParameterSpec("touchdown_depth_m", "swing spline ends this far below the ground [m]", 0.0, 0.1),
        ParameterSpec("max_descent_s", "the swing foot descends from its apex over at most this long [s]", 0.01, 5.0),
        ParameterSpec("base_height_m", "base height above the stance feet [m]", 0.25, 0.6),
        ParameterSpec("max_yaw_error_rad", "bound on the integrated yaw reference [rad]", 0.0, 3.2),
    ),
    "controller": _SHARED_SPECS + (
        ParameterSpec("base_controller", "base controller: lqr (the paper) or impedance (its baseline)"),
        ParameterSpec("q_pose", "Q for base pose states", 1e-9, 1e9),
        ParameterSpec("q_velocity", "Q for base velocity states", 1e-9, 1e9),
        ParameterSpec("r_stance", "R for base and stance-leg torques", 1e-9, 1e9),
        ParameterSpec("r_swing_factor", "R of swing legs / r_stance", 1e-9, 1e9),
        ParameterSpec("linearization", "Eqs. (19)-(21) by analytic (fast) or finite_difference (the paper's)"),
        ParameterSpec("riccati", "K every cycle by newton_kleinman (warm-started, fast) or care (fresh)"),
        ParameterSpec("fd_step", "central-difference step of Eqs. (19)-(20)", 1e-12, 1e-2),
        ParameterSpec("swing_kp", "swing Cartesian stiffness [1/s^2]", 1e-9, 1e6),
        ParameterSpec("swing_kd", "swing Cartesian damping [1/s]", 1e-9, 1e4),
        *(ParameterSpec(n, "baseline impedance gain", 1e-9, 1e6)
          for n in ("base_kp_linear", "base_kd_linear", "base_kp_angular", "base_kd_angular")),
        ParameterSpec("friction_coefficient", "mu of the constraint QP's friction cones", 1e-3, 5.0),
        ParameterSpec("min_normal_force_n", "minimum stance normal force [N]", 0.0, 1e4),
        ParameterSpec("torque_limit_nm", "joint torque limit [N m]", 1e-3, 1e3),
        ParameterSpec("max_joint_speed_radps", "the constraint QP's torque-speed envelope: the drives' maximum joint "
                      "speed [rad/s] (0: the flat torque limit)", 0.0, 1e3),
        ParameterSpec("envelope_lookahead_s", "the envelope also at the joint speeds predicted this far ahead: the "
                      "drives' delay and lag [s] (0: at the state's speeds only)", 0.0, 0.1),
        ParameterSpec("latency_compensation_cycles", "act on the state predicted this many cycles ahead", 0, 10),
        ParameterSpec("qp_objective", "constraint QP distance to tau_m: acceleration (Gauss) or torque"),
        ParameterSpec("qp_torque_regularization", "eps on ||tau - tau_m||^2 in the acceleration objective",
                      1e-12, 1e3),
    ),
    "emulator": _SHARED_SPECS + _HARDWARE_SPECS + (
        ParameterSpec("substeps", "MuJoCo steps per control period", 1, 100),
        ParameterSpec("ground_friction", "MuJoCo ground/foot friction", 1e-3, 5.0),
        ParameterSpec("torque_limit_nm", "actuator clamp [N m]", 1e-3, 1e3),
        ParameterSpec("fault_seed", "fault injection: seed of the drop and noise streams", 0, 2**31 - 1),
        ParameterSpec("fault_state_drop_probability", "fault injection: probability a state is lost", 0.0, 0.99),
        ParameterSpec("fault_command_delay_cycles", "fault injection: apply the command this many cycles late",
                      0, 10),
        *(ParameterSpec(f"fault_{name}", f"fault injection: noise std on {what}", 0.0, limit)
          for name, what, limit in (
              ("joint_position_noise_rad", "joint positions [rad]", 0.5),
              ("joint_velocity_noise_radps", "joint velocities [rad/s]", 10.0),
              ("base_position_noise_m", "/odom position [m]", 1.0),
              ("base_orientation_noise_rad", "/odom and /imu/data orientation [rad]", 0.5),
              ("base_linear_velocity_noise_mps", "/odom linear velocity [m/s]", 10.0),
              ("base_angular_velocity_noise_radps", "/odom and /imu/data angular velocity [rad/s]", 10.0),
              ("accelerometer_noise_mps2", "/imu/data linear acceleration [m/s^2]", 50.0),
          )),
    ),
    "state_estimator": _SHARED_SPECS + (
        ParameterSpec("accel_noise_mps2_sqrthz", "process noise of the base velocity [m/s^2/sqrt(Hz)]", 1e-9, 1e3),
        ParameterSpec("position_noise_m_sqrts", "process noise of the base position [m/sqrt(s)]", 1e-9, 10.0),
        ParameterSpec("stance_foot_noise_mps_sqrthz", "a stance foot's drift [m/s/sqrt(Hz)]", 1e-9, 10.0),
        ParameterSpec("swing_foot_noise_mps_sqrthz", "a swing foot's unmodelled motion [m/s/sqrt(Hz)]", 1e-9, 1e3),
        ParameterSpec("kinematic_position_noise_m", "std of a foot position from kinematics [m]", 1e-9, 1.0),
        ParameterSpec("kinematic_velocity_noise_mps", "std of the base velocity from one stance leg [m/s]", 1e-9, 10.0),
        ParameterSpec("foot_height_noise_m", "std of a stance foot's height on flat ground [m]", 1e-9, 1.0),
        ParameterSpec("contact_settle_s", "a foot is trusted this long after it entered stance [s]", 0.0, 1.0),
        ParameterSpec("contact_gate_chi2", "a stance foot's velocity beyond this chi^2 (3 dof) is dropped", 1e-3, 1e12),
        ParameterSpec("estimator_gravity_mps2", "|g| of the accelerometer model [m/s^2]", 1.0, 20.0),
        ParameterSpec("max_joint_step_rad", "a larger joint change within one cycle is a jump [rad]", 1e-6, 10.0),
        ParameterSpec("max_orientation_step_rad", "a larger orientation change within one cycle is a jump [rad]",
                      1e-6, 3.2),
        ParameterSpec("initial_velocity_std_mps", "prior std of the base velocity [m/s]", 1e-9, 10.0),
        ParameterSpec("initial_position_std_m", "prior std of the base and foot positions [m]", 1e-9, 10.0),
        ParameterSpec("imu_timeout_s", "an IMU reading this much older than the joint state is stale [s]", 1e-4, 1.0),
    ),
    "viewer": (),
    "bridge": (
        ParameterSpec("namespace", "zenoh key prefix: topic /odom is the key <namespace>/odom"),
        ParameterSpec("listen_endpoint", "zenoh listen endpoint, PROTOCOL/HOST:PORT (loopback by default)"),
        ParameterSpec("forward_topics", "ROS topics forwarded (raw CDR) to zenoh; the schema lists the allowed ones"),
        ParameterSpec("forward_rates_hz", "wall-time rate limit of each forwarded topic [Hz], same order"),
        ParameterSpec("cmd_vel_max_rate_hz", "operator cmd_vel accepted at most this often [Hz]", 0.1, 1000.0),
        ParameterSpec("gait_max_rate_hz", "operator gait accepted at most this often [Hz]", 0.1, 1000.0),
        ParameterSpec("max_payload_bytes", "larger operator payloads are dropped unread [bytes]", 16, 1_000_000),
        ParameterSpec("auth_dictionary_file", "zenoh user:password file ('' = no authentication)"),
        ParameterSpec("acl_enabled", "zenoh access control: acl_users may only put cmd_vel/gait, read telemetry"),
        ParameterSpec("acl_users", "user names the access control allows"),
    ),
}


def _realtime_priority(default: int) -> tuple[int, str]:
    """The shell parameter ``realtime_priority`` (``nodes.shells.base.GraphNode``) with its default for one node."""
    return default, ("realtime: SCHED_FIFO priority 1..98 of every thread of the node (its 400 Hz loop and the "
                     "DDS threads feeding it), as a robot's control processes run; needs CAP_SYS_NICE or an "
                     "rtprio limit, without which the node warns and runs with normal scheduling; 0 = normal "
                     "scheduling. Defaults follow the data flow: emulator (the hardware) 80, state_estimator "
                     "75, controller 70, trajectory_generator 60, footstep_mpc 50")


SHELL_PARAMETERS: dict[str, dict[str, tuple[Any, str]]] = {
    "viewer": {
        "rate_hz": (20.0, "publish the plan markers (and the Foxglove stream) this often, wall time [Hz]"),
        "params_file": ("", "parameter file whose swing parameters draw the swing paths ('' = params/anymal_lqr.yaml)"),
        "foxglove": (False, "run a Foxglove WebSocket server (foxglove-sdk)"),
        "foxglove_host": ("127.0.0.1", "address the Foxglove server listens on (loopback by default)"),
        "foxglove_port": (8765, "TCP port of the Foxglove server (0: any free one)"),
    },
    "footstep_mpc": {
        "command": ([0.0, 0.0, 0.0], "fixed velocity command [vx m/s, vy m/s, yaw_rate rad/s] until /cmd_vel"),
        "cmd_timeout_s": (0.5, "a /cmd_vel older than this ramps to zero [s]"),
        "realtime_plan_period_s": (0.0025, "realtime mode: plan at most this often (simulated time) [s]; "
                                           "0.0025 plans from every state it can take, as the paper's 400 Hz "
                                           "MPC; lockstep plans every cycle"),
        "realtime_priority": _realtime_priority(50),
    },
    "trajectory_generator": {
        "realtime_priority": _realtime_priority(60),
    },
    "controller": {
        "reference_timeout_s": (0.1, "realtime: references older than this (simulated time) engage "
                                     "the safe stand [s]"),
        "reference_wait_s": (1.0, "lockstep: a state whose references have not come within this "
                                  "wall time is controlled in the safe stand [s]"),
        "realtime_gain_period_s": (0.025, "realtime: publish K and the contact forces at most this often "
                                          "(simulated time) [s]; lockstep publishes them every cycle"),
        "realtime_priority": _realtime_priority(70),
    },
    "state_estimator": {
        "realtime_priority": _realtime_priority(75),
    },
    "emulator": {
        "seed": (0, "seed of the initial joint-angle perturbation (as anymal-lqr run --seed)"),
        "initial_joint_noise_rad": (0.005, "std of the initial joint-angle perturbation [rad]"),
        "watchdog_timeout_s": (0.05, "command age (simulated time) after which joints go to damping [s]"),
        "watchdog_damping_nms": (5.0, "joint damping of the watchdog [N m s/rad]"),
        "lockstep_wait_s": (10.0, "lockstep: wall time to wait for a command before the watchdog path [s]"),
        "push_duration_s": (0.1, "duration of a push received on /emulator/push [s]"),
        "start_wait_s": (10.0, "wait at most this long for the graph's subscribers before starting [s]"),
        "min_state_subscribers": (3, "start once /joint_states and /odom have this many subscribers "
                                     "(the 3 graph nodes; the launcher adds its recorder)"),
        "real_time_factor": (1.0, "realtime: simulated seconds per wall second of the physics clock (1 = "
                                  "hardware speed; below 1 leaves CPU headroom on a slow machine)"),
        "clock_period_s": (0.05, "publish /clock this often (simulated time) [s]; 0.0025 (or 0): every step. "
                                 "The nodes' clocks need it only to date their diagnostics and to judge stamps "
                                 "from the future (0.1 s tolerance); each /clock costs every process that reads "
                                 "it a callback"),
        "realtime_max_catch_up_s": (0.0, "realtime: a physics tick this much late or less runs the missed "
                                         "steps back to back, so simulated time keeps up with the wall "
                                         "clock as real hardware's does; 0 drops late ticks like a ROS "
                                         "timer (the simulation then runs slower than real_time_factor) [s]"),
        "min_odom_subscribers": (-1, "start once /odom has this many subscribers (-1: min_state_subscribers;"
                                    " the launcher adds the bridge, which reads /odom only)"),
        "realtime_priority": _realtime_priority(80),
    },
}
"""Parameters only a node shell reads (timing, watchdog, start-up), with (default, description): declared by the
node, settable in the parameter file like the core's, and validated where the node reads them."""


def default_node_parameters(node: str) -> ParameterDict:
    """The declared parameters of ``node`` with their values in the default parameter file."""
    values = load_parameter_file().node(node)
    missing = [s.name for s in PARAMETER_SPECS[node] if s.name not in values]
    if missing:
        raise ConfigError(f"{DEFAULT_PARAMS_PATH} lacks parameters {missing} of node {node}")
    return {s.name: values[s.name] for s in PARAMETER_SPECS[node]}
