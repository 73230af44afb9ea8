"""Tests of the MuJoCo emulator against independent oracles (Pinocchio, free fall, impulse, statics)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from anymal_lqr.errors import ConfigError
from anymal_lqr.model import (
    FOOT_SPHERE_RADIUS_M,
    GRAVITY_MPS2,
    JOINT_NAMES,
    NOMINAL_JOINT_POSITION,
    NUM_JOINTS,
    NV,
    RobotModel,
    RobotState,
)
from anymal_lqr.sim.emulator import EmulatorConfig, MujocoEmulator

KP, KD = 200.0, 5.0


@pytest.fixture()
def emu(robot: RobotModel) -> MujocoEmulator:
    return MujocoEmulator(robot=robot)


def pd_torque(state: RobotState) -> np.ndarray:
    return KP * (NOMINAL_JOINT_POSITION - state.joint_position) - KD * state.joint_velocity


def lifted_state(robot: RobotModel, lift_m: float) -> RobotState:
    state = robot.standing_state()
    state.base_position_world[2] += lift_m
    return state


def pinocchio_linear_momentum(robot: RobotModel, state: RobotState) -> np.ndarray:
    """Total linear momentum in the world frame, from Pinocchio's centroidal momentum."""
    q, v = robot.to_pinocchio(state)
    data = robot.create_data()
    return pin.computeCentroidalMomentum(robot.model, data, q, v).linear.copy()


def random_state(robot: RobotModel, rng: np.random.Generator) -> RobotState:
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    return RobotState(
        base_position_world=rng.uniform(-1.0, 1.0, 3),
        base_quaternion_xyzw=quat,
        base_linear_velocity_world=np.zeros(3),
        base_angular_velocity_body=np.zeros(3),
        joint_position=NOMINAL_JOINT_POSITION + rng.uniform(-0.5, 0.5, NUM_JOINTS),
        joint_velocity=np.zeros(NUM_JOINTS),
    )


# ------------------------------------------------------------------ model
def test_total_mass_matches_pinocchio(emu: MujocoEmulator, robot: RobotModel) -> None:
    assert robot.total_mass_kg == pytest.approx(30.4754, abs=1e-4)
    assert emu.total_mass_kg == pytest.approx(robot.total_mass_kg, rel=1e-6)
    assert emu.model.nv == NV
    assert emu.model.opt.timestep == pytest.approx(0.0025 / 5)


def test_mass_matrix_matches_pinocchio_crba(emu: MujocoEmulator, robot: RobotModel) -> None:
    rng = np.random.default_rng(20240611)
    pdata = robot.create_data()
    # Pinocchio joint order: canonical joint i is Pinocchio joint pin_joint_index[i].
    perm = np.zeros((NUM_JOINTS, NUM_JOINTS))
    perm[robot.pin_joint_index, np.arange(NUM_JOINTS)] = 1.0
    for _ in range(5):
        state = random_state(robot, rng)
        m_mj = emu.mass_matrix_canonical(state)
        q, _ = robot.to_pinocchio(state)
        upper = pin.crba(robot.model, pdata, q).copy()
        m_pin = np.triu(upper) + np.triu(upper, 1).T
        # v_pin = T v_mj, with v_mj = (v_world, omega_body, joints canonical).
        t = np.zeros((NV, NV))
        t[:3, :3] = state.base_rotation.T
        t[3:6, 3:6] = np.eye(3)
        t[6:, 6:] = perm
        expected = t.T @ m_pin @ t
        rel = np.linalg.norm(m_mj - expected) / np.linalg.norm(expected)
        assert rel < 1e-6, rel
        np.testing.assert_array_equal(m_mj, m_mj.T)
        assert np.linalg.eigvalsh(m_mj).min() > 0.0
        # Not trivially satisfied: the un-converted Pinocchio matrix must differ noticeably.
        assert np.linalg.norm(m_mj - m_pin) / np.linalg.norm(m_pin) > 1e-3


def test_mass_matrix_does_not_disturb_simulation(emu: MujocoEmulator, robot: RobotModel) -> None:
    before = emu.state()
    emu.mass_matrix_canonical(random_state(robot, np.random.default_rng(1)))
    after = emu.state()
    np.testing.assert_array_equal(before.joint_position, after.joint_position)
    np.testing.assert_array_equal(before.base_position_world, after.base_position_world)


def test_state_round_trip(emu: MujocoEmulator, robot: RobotModel) -> None:
    rng = np.random.default_rng(3)
    state = random_state(robot, rng)
    state.base_linear_velocity_world = rng.normal(size=3)
    state.base_angular_velocity_body = rng.normal(size=3)
    state.joint_velocity = rng.normal(size=NUM_JOINTS)
    got = emu.reset(state)
    for name in ("base_position_world", "base_linear_velocity_world", "base_angular_velocity_body",
                 "joint_position", "joint_velocity"):
        np.testing.assert_allclose(getattr(got, name), getattr(state, name), atol=1e-12)
    # Quaternions equal up to sign.
    assert abs(abs(got.base_quaternion_xyzw @ state.base_quaternion_xyzw) - 1.0) < 1e-12
    assert emu.time_s == 0.0
    # Joint positions by name, independently of the emulator's index maps.
    m, d = emu.model, emu.data
    for name in ["LF_HAA", "RF_HFE", "LH_KFE", "RH_HAA"]:
        k = JOINT_NAMES.index(name)
        assert d.joint(name).qpos[0] == pytest.approx(state.joint_position[k])
    # Foot positions agree with Pinocchio: sphere centres are above the FOOT frames.
    q, _ = robot.to_pinocchio(state)
    pdata = robot.create_data()
    pin.framesForwardKinematics(robot.model, pdata, q)
    mujoco.mj_forward(m, d)
    feet = emu.foot_contacts().position_world
    for leg, fid in enumerate(robot.foot_frame_ids):
        dist = np.linalg.norm(feet[leg] - pdata.oMf[fid].translation)
        assert dist == pytest.approx(0.02325, abs=1e-6)


# ------------------------------------------------------------------ dynamics
def test_free_fall_matches_half_g_t_squared(emu: MujocoEmulator, robot: RobotModel) -> None:
    start = emu.reset(lifted_state(robot, 0.3))
    n = round(0.1 / emu.config.control_period_s)
    for _ in range(n):
        emu.step(np.zeros(NUM_JOINTS))
        assert not emu.foot_contacts().in_contact.any()
    assert emu.time_s == pytest.approx(0.1, abs=1e-12)
    drop = start.base_position_world[2] - emu.state().base_position_world[2]
    assert drop == pytest.approx(0.5 * GRAVITY_MPS2 * 0.1**2, abs=1e-3)
    # In free fall the accelerometer reads (close to) zero, at rest it reads +g.
    assert np.linalg.norm(emu.imu().linear_acceleration_body) < 1e-3


def test_standing_contacts_only_feet_and_carry_weight(emu: MujocoEmulator, robot: RobotModel) -> None:
    emu.reset()
    for _ in range(round(1.0 / emu.config.control_period_s)):
        emu.step(pd_torque(emu.state()))
    contacts = emu.foot_contacts()
    assert contacts.in_contact.all()
    m, d = emu.model, emu.data
    ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    assert d.ncon >= 4
    foot_bodies = set()
    for i in range(d.ncon):
        c = d.contact[i]
        pair = {int(c.geom1), int(c.geom2)}
        assert ground in pair
        (other,) = pair - {ground}
        # Independent identification: a sphere of the foot radius on a shank body.
        assert m.geom_type[other] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert m.geom_size[other, 0] == pytest.approx(FOOT_SPHERE_RADIUS_M)
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[other])
        assert body.endswith("_SHANK")
        foot_bodies.add(body)
    assert len(foot_bodies) == 4
    weight = emu.total_mass_kg * GRAVITY_MPS2
    normal = contacts.force_world_n[:, 2]
    assert (normal > 0.0).all()
    assert normal.sum() == pytest.approx(weight, rel=0.05)
    # Canonical leg order: LF (x>0, y>0), RF (x>0, y<0), LH (x<0, y>0), RH (x<0, y<0).
    signs = np.sign(contacts.position_world[:, :2])
    np.testing.assert_array_equal(signs, [[1, 1], [1, -1], [-1, 1], [-1, -1]])
    # Standing still, level, at a sensible height; accelerometer reads +g.
    state = emu.state()
    assert 0.35 < state.base_position_world[2] < 0.55
    assert np.linalg.norm(state.base_linear_velocity_world) < 1e-2
    imu = emu.imu()
    np.testing.assert_allclose(imu.linear_acceleration_body, [0, 0, GRAVITY_MPS2], atol=0.05)
    np.testing.assert_allclose(imu.orientation_xyzw, state.base_quaternion_xyzw, atol=1e-12)
    np.testing.assert_allclose(imu.angular_velocity_body, state.base_angular_velocity_body, atol=1e-12)


def test_torque_is_clamped(emu: MujocoEmulator) -> None:
    emu.reset()
    emu.step(np.full(NUM_JOINTS, 100.0))
    np.testing.assert_array_equal(emu.data.actuator_force, np.full(NUM_JOINTS, 40.0))
    emu.step(np.full(NUM_JOINTS, -100.0))
    np.testing.assert_array_equal(emu.data.actuator_force, np.full(NUM_JOINTS, -40.0))
    assert np.all(np.abs(emu.data.qfrc_actuator[6:]) <= 40.0)


def test_actuator_drives_named_joint(emu: MujocoEmulator, robot: RobotModel) -> None:
    """A torque on canonical joint k acts on the joint named JOINT_NAMES[k] only."""
    for k in (0, 4, 8, 11):
        emu.reset(lifted_state(robot, 0.5))
        tau = np.zeros(NUM_JOINTS)
        tau[k] = 5.0
        emu.step(tau)
        m, d = emu.model, emu.data
        assert m.actuator(k).trnid[0] == m.joint(JOINT_NAMES[k]).id
        qfrc = d.qfrc_actuator[m.joint(JOINT_NAMES[k]).dofadr[0]]
        assert qfrc == pytest.approx(5.0)
        assert np.count_nonzero(d.qfrc_actuator) == 1


def test_push_impulse_changes_momentum(emu: MujocoEmulator, robot: RobotModel) -> None:
    emu.reset(lifted_state(robot, 0.5))
    period = emu.config.control_period_s
    emu.schedule_push(start_s=0.025, force_world_n=np.array([0.0, 200.0, 0.0]), duration_s=0.1)
    zero = np.zeros(NUM_JOINTS)
    while emu.time_s < 0.025 - 1e-9:
        emu.step(zero)
    p_before = pinocchio_linear_momentum(robot, emu.state())
    assert abs(p_before[1]) < 1e-9  # nothing before the push starts
    while emu.time_s < 0.15 - 1e-9:
        emu.step(zero)
    assert not emu.foot_contacts().in_contact.any()
    p_after = pinocchio_linear_momentum(robot, emu.state())
    assert p_after[1] - p_before[1] == pytest.approx(20.0, rel=0.02)
    # Generalized-coordinate integration conserves x momentum only to O(dt) (joints flop freely).
    assert abs(p_after[0] - p_before[0]) < 1e-3
    # Cross-check with MuJoCo's own centre-of-mass velocity of the whole tree.
    mujoco.mj_subtreeVel(emu.model, emu.data)
    p_mj = emu.total_mass_kg * emu.data.subtree_linvel[emu.model.body("base").id]
    assert p_mj[1] == pytest.approx(p_after[1], rel=1e-6)
    # After the push, the momentum no longer changes horizontally.
    for _ in range(round(0.02 / period)):
        emu.step(zero)
    assert pinocchio_linear_momentum(robot, emu.state())[1] == pytest.approx(p_after[1], abs=1e-3)


def test_reset_clears_pushes_and_time(emu: MujocoEmulator, robot: RobotModel) -> None:
    emu.reset(lifted_state(robot, 0.5))
    emu.schedule_push(0.0, np.array([100.0, 0.0, 0.0]), 0.05)
    emu.step(np.zeros(NUM_JOINTS))
    assert emu.state().base_linear_velocity_world[0] > 0.0
    emu.reset(lifted_state(robot, 0.5))
    assert emu.time_s == 0.0
    for _ in range(10):
        emu.step(np.zeros(NUM_JOINTS))
    assert abs(pinocchio_linear_momentum(robot, emu.state())[0]) < 1e-9
    assert not np.any(emu.data.xfrc_applied)


@pytest.mark.parametrize(
    ("start", "force", "duration", "field"),
    [
        (-1.0, [0, 1, 0], 0.1, "start_s"),
        (math.nan, [0, 1, 0], 0.1, "start_s"),
        (0.0, [0, 1], 0.1, "force_world_n"),
        (0.0, [0, math.inf, 0], 0.1, "force_world_n"),
        (0.0, [0, 1, 0], 0.0, "duration_s"),
        (0.0, [0, 1, 0], math.nan, "duration_s"),
    ],
)
def test_schedule_push_validates(emu: MujocoEmulator, start, force, duration, field) -> None:
    with pytest.raises(ConfigError, match=field):
        emu.schedule_push(start, np.array(force, dtype=float), duration)


# ------------------------------------------------------------------ friction
def test_set_ground_friction_updates_model(emu: MujocoEmulator) -> None:
    m = emu.model
    ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    assert m.geom_friction[ground, 0] == pytest.approx(0.8)
    emu.set_ground_friction(0.3)
    assert m.geom_friction[ground, 0] == 0.3
    np.testing.assert_array_equal(m.geom_friction[emu.foot_geom_ids, 0], 0.3)
    assert emu.ground_friction == 0.3
    for bad in (0.0, -0.1, math.nan, math.inf):
        with pytest.raises(ConfigError, match="ground_friction"):
            emu.set_ground_friction(bad)
    assert m.geom_friction[ground, 0] == 0.3


def test_low_friction_limits_tangential_force_and_feet_slip(robot: RobotModel) -> None:
    """Standing with splayed legs needs |f_t|/f_n ~ 0.2; at mu = 0.05 the cone binds and feet slide."""
    spreads = {}
    for mu in (0.8, 0.05):
        emu = MujocoEmulator(EmulatorConfig(ground_friction=mu), robot=robot)
        start = emu.foot_contacts().position_world.copy()
        max_ratio = 0.0
        for _ in range(200):
            emu.step(pd_torque(emu.state()))
            f = emu.foot_contacts().force_world_n
            ratio = np.linalg.norm(f[:, :2], axis=1) / np.maximum(f[:, 2], 1e-9)
            max_ratio = max(max_ratio, float(ratio[f[:, 2] > 1.0].max()))
        assert max_ratio <= mu * (1 + 1e-3) + 1e-6
        spreads[mu] = np.abs(emu.foot_contacts().position_world[:, :2] - start[:, :2]).max()
    assert spreads[0.8] < 2e-3
    assert spreads[0.05] > 5 * spreads[0.8]


def test_standing_feet_do_not_creep(emu: MujocoEmulator) -> None:
    """Inside the friction cone a loaded foot must stick (soft contacts creep without no-slip)."""
    emu.reset()
    for _ in range(200):  # settle 0.5 s
        emu.step(pd_torque(emu.state()))
    start = emu.foot_contacts().position_world.copy()
    z0 = emu.state().base_position_world[2]
    for _ in range(600):  # 1.5 s
        emu.step(pd_torque(emu.state()))
    assert np.abs(emu.foot_contacts().position_world - start).max() < 2e-4
    assert abs(emu.state().base_position_world[2] - z0) < 2e-4


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    "bad", [np.zeros(11), np.zeros((12, 1)), np.r_[np.zeros(11), np.nan], np.r_[np.zeros(11), np.inf]]
)
def test_bad_torque_raises(emu: MujocoEmulator, bad: np.ndarray) -> None:
    with pytest.raises(ConfigError, match="joint_torque_nm"):
        emu.step(bad)
    assert emu.time_s == 0.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"control_period_s": 0.0}, "control_period_s"),
        ({"control_period_s": math.nan}, "control_period_s"),
        ({"substeps": 0}, "substeps"),
        ({"substeps": 2.5}, "substeps"),
        ({"substeps": True}, "substeps"),
        ({"ground_friction": -1.0}, "ground_friction"),
        ({"torque_limit_nm": math.inf}, "torque_limit_nm"),
    ],
)
def test_config_validation(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        EmulatorConfig(**kwargs)


def test_config_substeps_set_timestep(robot: RobotModel) -> None:
    emu = MujocoEmulator(EmulatorConfig(control_period_s=0.002, substeps=4), robot=robot)
    assert emu.model.opt.timestep == pytest.approx(0.0005)
    emu.step(np.zeros(NUM_JOINTS))
    assert emu.time_s == pytest.approx(0.002, abs=1e-15)


# ------------------------------------------------------------------ determinism
def test_determinism_bitwise_and_measurements_do_not_perturb(robot: RobotModel) -> None:
    a = MujocoEmulator(robot=robot)
    b = MujocoEmulator(robot=robot)
    rng = np.random.default_rng(7)
    noise = rng.normal(scale=5.0, size=(300, NUM_JOINTS))
    for emu in (a, b):
        emu.schedule_push(0.2, np.array([30.0, -20.0, 0.0]), 0.1)
    for k in range(300):
        sa = a.step(pd_torque(a.state()) + noise[k])
        a.imu()
        a.foot_contacts()  # b never asks for measurements: a's must not change the trajectory
        sb = b.step(pd_torque(b.state()) + noise[k])
    for name in ("base_position_world", "base_quaternion_xyzw", "base_linear_velocity_world",
                 "base_angular_velocity_body", "joint_position", "joint_velocity"):
        np.testing.assert_array_equal(getattr(sa, name), getattr(sb, name))
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    np.testing.assert_array_equal(a.data.qvel, b.data.qvel)


def test_terrain_heightfield_matches_its_height_grid_and_carries_the_robot():
    """MuJoCo ray casts onto the seeded heightfield give the interpolated heights of terrain_heights
    (within the 2.5 cm grid's linear-interpolation error), the start is flat, and a standing robot placed
    on a bump is carried by it: its foot contacts are reported as ground contacts."""
    import mujoco

    from anymal_lqr.sim.emulator import EmulatorConfig, MujocoEmulator, terrain_heights

    cfg = EmulatorConfig(terrain_amplitude_m=0.08, terrain_seed=3)
    emulator = MujocoEmulator(cfg)
    x, y, z = terrain_heights(cfg)
    assert 0.0 <= z.min() and z.max() <= 0.08 and z.max() > 0.05
    m, d = emulator.model, emulator.data
    rng = np.random.default_rng(5)
    geom = np.zeros(1, dtype=np.int32)
    for _ in range(30):
        px, py = rng.uniform(1.0, 8.0), rng.uniform(-1.5, 1.5)
        hit = 2.0 - mujoco.mj_ray(m, d, np.array([px, py, 2.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
        expected = float(np.interp(py, y, [np.interp(px, x, row) for row in z]))
        assert abs(hit - expected) < 3e-3, (px, py, hit, expected)
    start = 2.0 - mujoco.mj_ray(m, d, np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
    assert abs(start) < 1e-9  # flat where the robot starts
    state = emulator.robot.standing_state()
    state.base_position_world = state.base_position_world + np.array([5.0, 0.0, 0.1])
    emulator.reset(state)
    q0 = state.joint_position.copy()
    for _ in range(400):  # 1 s of joint PD holding the standing posture
        s = emulator.state()
        emulator.step(np.clip(200.0 * (q0 - s.joint_position) - 5.0 * s.joint_velocity, -40.0, 40.0))
    assert emulator.state().base_position_world[2] > 0.35  # standing on the bumps
    terrain = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    touched = {int(c.geom1) for c in d.contact[: d.ncon]} | {int(c.geom2) for c in d.contact[: d.ncon]}
    assert terrain in touched and emulator.ground_geom_id not in touched  # the bumps carry it, not the plane
    contacts = emulator.foot_contacts()
    weight = emulator.total_mass_kg * 9.81
    assert contacts.in_contact.all()
    assert abs(contacts.force_world_n[:, 2].sum() - weight) < 0.2 * weight


def test_terrain_config_is_validated():
    from anymal_lqr.sim.emulator import EmulatorConfig

    with pytest.raises(ConfigError, match="terrain_amplitude_m"):
        EmulatorConfig(terrain_amplitude_m=-0.01)
    with pytest.raises(ConfigError, match="terrain_seed"):
        EmulatorConfig(terrain_seed=-1)


def test_adaptive_feet_add_passive_ankles_and_stand_on_flat_soles():
    """With feet="adaptive" MuJoCo has 8 more (passive, sprung) dofs, the canonical state is unchanged in
    layout, the soles touch the ground at the start pose, and under a joint PD hold the ankles carry the
    robot's weight through the soles."""
    from anymal_lqr.sim.emulator import ADAPTIVE_FOOT, EmulatorConfig, MujocoEmulator

    emulator = MujocoEmulator(EmulatorConfig(feet="adaptive"))
    m = emulator.model
    assert (m.nq, m.nv) == (27, 26)
    ankles = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_ankle_{a}")
              for leg in ("LF", "RF", "LH", "RH") for a in ("pitch", "roll")]
    assert min(ankles) >= 0
    np.testing.assert_allclose(m.jnt_stiffness[ankles], ADAPTIVE_FOOT.stiffness_nm_per_rad)
    assert np.all(m.geom_type[emulator.foot_geom_ids] == mujoco.mjtGeom.mjGEOM_BOX)
    state = emulator.robot.standing_state()
    emulator.reset(state)
    q0 = state.joint_position.copy()
    for _ in range(400):
        s = emulator.state()
        assert s.joint_position.shape == (12,)
        emulator.step(np.clip(200.0 * (q0 - s.joint_position) - 5.0 * s.joint_velocity, -40.0, 40.0))
    contacts = emulator.foot_contacts()
    weight = emulator.total_mass_kg * 9.81
    assert contacts.in_contact.all()
    assert abs(contacts.force_world_n[:, 2].sum() - weight) < 0.2 * weight
    # Level soles on the ground: sole normals within 0.1 rad of vertical, centres at most one half-thickness
    # up (less by MuJoCo's soft-contact penetration).
    normals = emulator.data.geom_xmat[emulator.foot_geom_ids].reshape(4, 3, 3)[:, :, 2]
    assert np.all(normals[:, 2] > np.cos(0.1)), normals
    assert np.all((contacts.position_world[:, 2] > 0.0)
                  & (contacts.position_world[:, 2] <= ADAPTIVE_FOOT.sole_half_size_m[2] + 1e-4))
    with pytest.raises(ConfigError, match="feet"):
        EmulatorConfig(feet="hooves")
