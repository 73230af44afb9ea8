"""The ANYdrive envelope of the emulated hardware (``anymal_lqr.sim.hardware``): the torque-speed line and the joint
friction, held to their closed forms.

Oracles: the envelope's formula written out here; a one-joint MuJoCo model (a hinge with the rotor-free inertia I,
MuJoCo's own dry friction and damping, driven by ``ActuatorModel``) against the steady speed of
tau_p (1 - w / w_max) = c + b w and the break-away of a torque against dry friction c.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from anymal_lqr.control.actuator_envelope import TorqueEnvelope
from anymal_lqr.errors import ConfigError
from anymal_lqr.model import NUM_JOINTS
from anymal_lqr.params import load_parameter_file, locomotion_parameters
from anymal_lqr.sim.emulator import EmulatorConfig, MujocoEmulator
from anymal_lqr.sim.hardware import ActuatorModel, HardwareConfig

PEAK, MAX_SPEED, COULOMB, VISCOUS = 40.0, 12.0, 0.3, 0.05
ANYDRIVE = HardwareConfig(actuator_peak_torque_nm=PEAK, actuator_max_speed_radps=MAX_SPEED,
                          joint_coulomb_friction_nm=COULOMB, joint_viscous_friction_nms_per_rad=VISCOUS)
TIMESTEP_S = 0.0005
INERTIA = 0.01
"""kg m^2: about a lower leg about its knee."""


def test_the_envelope_is_the_peak_torque_braking_and_falls_to_zero_at_the_maximum_speed_motoring() -> None:
    envelope = TorqueEnvelope(PEAK, MAX_SPEED)
    speeds = np.array([0.0, 3.0, -3.0, 6.0, -6.0, 12.0, -12.0, 15.0])
    limits = envelope.limits(speeds)
    motoring = PEAK * np.clip(1.0 - np.abs(speeds) / MAX_SPEED, 0.0, 1.0)
    np.testing.assert_array_equal(limits.upper, np.where(speeds > 0.0, motoring, PEAK))
    np.testing.assert_array_equal(limits.lower, np.where(speeds < 0.0, -motoring, -PEAK))
    assert limits.upper[3] == 20.0 and limits.lower[3] == -40.0  # 6 rad/s: half the torque forward, all of it back
    # The ratio of a torque to what is available in its direction.
    torque = np.array([40.0, 30.0, 30.0, 10.0, 10.0, 0.0, 40.0, 1.0])
    np.testing.assert_allclose(limits.ratio(torque)[:5], [1.0, 1.0, 0.75, 0.5, 0.25])
    assert limits.ratio(torque)[6] == 1.0  # braking at full speed: all of it
    assert limits.ratio(torque)[7] >= 1e3 and limits.ratio(-torque)[6] >= 1e3  # motoring at or past w_max: none
    flat = TorqueEnvelope(PEAK).limits(speeds)
    np.testing.assert_array_equal(flat.upper, PEAK)
    np.testing.assert_array_equal(flat.lower, -PEAK)
    assert HardwareConfig(actuator_max_speed_radps=12.0).envelope is None  # no peak torque: no envelope
    with pytest.raises(ConfigError, match="actuator_peak_torque_nm"):
        HardwareConfig(actuator_peak_torque_nm=-40.0)


def test_a_stalled_drive_gives_its_peak_torque_and_a_turning_one_what_its_speed_leaves() -> None:
    """No lag: the applied torque is the command clipped to the envelope at the joint's speed; the ratio reports
    how far over it the command was."""
    act = ActuatorModel(ANYDRIVE, TIMESTEP_S, NUM_JOINTS)
    act.begin_cycle(np.full(NUM_JOINTS, PEAK))
    stalled = act.substep_torque(np.zeros(NUM_JOINTS))
    np.testing.assert_array_equal(stalled, PEAK)
    assert act.max_envelope_ratio == 1.0
    speeds = np.linspace(-12.0, 12.0, NUM_JOINTS)
    act.begin_cycle(np.full(NUM_JOINTS, PEAK))
    turning = act.substep_torque(speeds)
    np.testing.assert_allclose(turning, np.where(speeds > 0.0, PEAK * (1.0 - speeds / MAX_SPEED), PEAK), atol=1e-12)
    assert act.max_envelope_ratio > 1e3  # at 12 rad/s forward nothing was left


def _one_joint(hw: HardwareConfig) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A hinge of inertia INERTIA, no gravity, with the hardware's friction, as ``build_spec`` sets it."""
    spec = mujoco.MjSpec()
    spec.option.timestep = TIMESTEP_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, 0.0]
    body = spec.worldbody.add_body(name="link", mass=1.0, inertia=[INERTIA, INERTIA, INERTIA])
    joint = body.add_joint(name="hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 0.0, 1.0])
    joint.frictionloss = hw.joint_coulomb_friction_nm
    joint.damping = [hw.joint_viscous_friction_nms_per_rad, 0.0, 0.0]
    act = spec.add_actuator(name="drive", target="hinge", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.set_to_motor()
    model = spec.compile()
    return model, mujoco.MjData(model)


def _drive(hw: HardwareConfig, command_nm: float, seconds: float) -> np.ndarray:
    """The joint speed [rad/s] at each step of ``seconds`` under a constant command through ``ActuatorModel``."""
    model, data = _one_joint(hw)
    act = ActuatorModel(hw, TIMESTEP_S, 1)
    speeds = []
    for _ in range(int(round(seconds / TIMESTEP_S))):
        act.begin_cycle(np.array([command_nm]))
        data.ctrl[0] = act.substep_torque(data.qvel[:1])[0]
        mujoco.mj_step(model, data)
        speeds.append(float(data.qvel[0]))
    return np.array(speeds)


def test_a_free_running_joint_settles_where_the_envelope_meets_its_friction() -> None:
    """Full command, no load: the speed settles at w with tau_p (1 - w / w_max) = c + b w, below w_max."""
    speeds = _drive(ANYDRIVE, PEAK, 3.0)
    steady = (PEAK - COULOMB) / (PEAK / MAX_SPEED + VISCOUS)
    assert speeds[-1] == pytest.approx(steady, rel=2e-3)
    assert speeds.max() < MAX_SPEED
    # Without the envelope the same drive would have run on far past it.
    assert _drive(HardwareConfig(joint_coulomb_friction_nm=COULOMB), PEAK, 0.5)[-1] > 10 * MAX_SPEED


def test_a_torque_below_the_dry_friction_leaves_the_joint_stuck_and_one_above_breaks_it_away() -> None:
    """Below c the joint only creeps (MuJoCo's dry friction is a soft constraint: here some 0.03 rad/s at 80 % of c);
    above it runs up as the closed form of a dry- and viscous-friction joint under a constant torque."""
    stuck = _drive(ANYDRIVE, 0.8 * COULOMB, 1.0)
    moving = _drive(ANYDRIVE, 1.5 * COULOMB, 1.0)
    assert np.sum(np.abs(stuck)) * TIMESTEP_S < 0.05  # rad in 1 s
    assert abs(stuck[-1]) < 0.01 * moving[-1]
    # I dw/dt = tau - c - b w from rest: w(t) = (tau - c) / b (1 - exp(-b t / I)).
    expected = (1.5 * COULOMB - COULOMB) / VISCOUS * (1.0 - math.exp(-VISCOUS * 1.0 / INERTIA))
    assert moving[-1] == pytest.approx(expected, rel=1e-2)


def test_the_anymal_profile_puts_the_envelope_and_the_friction_on_the_robot_and_ideal_puts_nothing() -> None:
    params = locomotion_parameters(load_parameter_file())
    hw = params.anymal_hardware
    assert (hw.actuator_peak_torque_nm, hw.actuator_max_speed_radps) == (PEAK, MAX_SPEED)
    anymal = MujocoEmulator(EmulatorConfig(hardware=hw))
    ideal = MujocoEmulator(EmulatorConfig())
    dofs = anymal._joint_dof
    np.testing.assert_array_equal(anymal.model.dof_frictionloss[dofs], hw.joint_coulomb_friction_nm)
    np.testing.assert_array_equal(anymal.model.dof_damping[dofs], hw.joint_viscous_friction_nms_per_rad)
    assert not ideal.model.dof_frictionloss.any() and not ideal.model.dof_damping.any()
    assert anymal.actuators is not None and anymal.actuators.envelope == TorqueEnvelope(PEAK, MAX_SPEED)
    assert ideal.actuators is None and ideal.config.hardware.is_ideal
