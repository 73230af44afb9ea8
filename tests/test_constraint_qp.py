"""Constraint-space QP (friction pyramids, unilateral contact, torque limits) against oracles built here:
rigid-contact forces from pin.constraintDynamics and a second solver (SciPy SLSQP)."""

import math

import numpy as np
import pinocchio as pin
import pytest
from oracles import pinocchio_contact_dynamics
from scipy.optimize import minimize

from anymal_lqr.control import constraint_qp
from anymal_lqr.control.constraint_qp import ConstraintQp, ConstraintQpConfig, contact_force_map
from anymal_lqr.errors import ConfigError
from anymal_lqr.model import NOMINAL_JOINT_POSITION, NV, Leg
from anymal_lqr.projected_dynamics import ProjectedDynamics

ALL = np.array([True, True, True, True])
TROT = np.array([True, False, False, True])
LIMIT = 40.0
CONE_MARGIN = getattr(constraint_qp, "CONE_MARGIN", 0.0)
"""Design constant of the QP: its pyramid is shrunk by this fraction (a parameter, not a result)."""


@pytest.fixture(scope="module")
def standing(robot):
    q, v = robot.to_pinocchio(robot.standing_state())
    return q, v


def _kkt_forces(robot, q, v, stance, tau_joints):
    """Stance forces (k, 3), world axes, of M qdd + h = S tau + J^T lam, J qdd + Jdot v = 0 (pinocchio)."""
    return pinocchio_contact_dynamics(robot, q, v, tau_joints, stance)[1].reshape(-1, 3)


def _oracle_affine_map(robot, q, v, stance):
    """(offset, matrix) with lam = offset + matrix tau, by 13 constraintDynamics solves (lam is affine)."""
    offset = _kkt_forces(robot, q, v, stance, np.zeros(12)).reshape(-1)
    matrix = np.empty((offset.size, 12))
    for j in range(12):
        e = np.zeros(12)
        e[j] = 1.0
        matrix[:, j] = _kkt_forces(robot, q, v, stance, e).reshape(-1) - offset
    return offset, matrix


def _true_friction_ratio(forces, mu):
    return float(np.max(np.linalg.norm(forces[:, :2], axis=1) / (mu * forces[:, 2])))


def _slsqp(offset, matrix, tau_m, mu, f_min, limit):
    """Second solver: min 1/2||tau - tau_m||^2 s.t. inscribed 8-face pyramid, f_n >= f_min, |tau| <= limit.

    The pyramid n_k . f_t <= mu cos(pi/8) (1 - CONE_MARGIN) f_n, n_k = (cos(k pi/4), sin(k pi/4)).
    """
    k = offset.size // 3
    angles = 2.0 * np.pi * np.arange(8) / 8
    inner = mu * math.cos(math.pi / 8) * (1.0 - CONE_MARGIN)
    faces = np.column_stack([np.cos(angles), np.sin(angles), -inner * np.ones(8)])
    rows = []
    rhs = []
    for i in range(k):
        blk = slice(3 * i, 3 * i + 3)
        rows.append(-faces @ matrix[blk])  # -(faces lam) >= 0
        rhs.append(-faces @ offset[blk])
        rows.append(matrix[blk][2:3])  # lam_n - f_min >= 0
        rhs.append(np.array([offset[blk][2] - f_min]))
    g_mat = np.vstack(rows)
    g_off = np.concatenate(rhs)
    norms = np.linalg.norm(g_mat, axis=1)  # unit rows: SLSQP is sensitive to constraint scaling
    g_mat = g_mat / norms[:, None]
    g_off = g_off / norms
    res = minimize(
        lambda t: 0.5 * np.sum((t - tau_m) ** 2),
        np.clip(tau_m, -limit, limit),
        jac=lambda t: t - tau_m,
        bounds=[(-limit, limit)] * 12,
        constraints=[{"type": "ineq", "fun": lambda t: g_mat @ t + g_off, "jac": lambda t: g_mat}],
        method="SLSQP",
        options={"ftol": 1e-10, "maxiter": 1000},
    )
    assert res.success, res.message
    return res.x


def _random_config(robot, rng, stance, dynamics):
    q = robot.to_pinocchio(robot.standing_state())[0]
    rot = pin.rpy.rpyToMatrix(rng.uniform(-0.2, 0.2, 3))
    quat = pin.Quaternion(rot)
    q[3:7] = (quat.x, quat.y, quat.z, quat.w)
    q[7:] = robot.joints_to_pinocchio(NOMINAL_JOINT_POSITION + rng.uniform(-0.3, 0.3, 12))
    v = dynamics.compute(q, np.zeros(NV), stance).projector @ rng.standard_normal(NV)
    return q, v


def test_contact_force_map_matches_kkt(robot, dynamics):
    """lambda(tau) = offset + matrix tau equals pin.constraintDynamics' contact forces for random tau."""
    rng = np.random.default_rng(21)
    for stance in (ALL, TROT, np.array([False, True, True, False])):
        for _ in range(3):
            q, v = _random_config(robot, rng, stance, dynamics)
            fmap = contact_force_map(dynamics.compute(q, v, stance))
            for _ in range(3):
                tau = rng.uniform(-40.0, 40.0, 12)
                expected = _kkt_forces(robot, q, v, stance, tau).reshape(-1)
                actual = fmap.offset + fmap.matrix @ tau
                np.testing.assert_allclose(actual, expected, atol=1e-8 * np.abs(expected).max())


def test_feasible_motion_torque_is_returned_unchanged(robot, dynamics, standing):
    """A gravity-compensation torque that meets every constraint is returned bit-for-bit, active False."""
    q, v = standing
    terms = dynamics.compute(q, v, ALL)
    tau_g = ProjectedDynamics.inverse_dynamics(terms, np.zeros(NV))[6:]
    forces = _kkt_forces(robot, q, v, ALL, tau_g)
    # Preconditions checked with the oracle: inside the limits, the pyramid and f_n >= 5 N.
    assert np.all(np.abs(tau_g) <= LIMIT)
    assert _true_friction_ratio(forces, 0.8) < 0.9 * math.cos(math.pi / 8)
    assert np.all(forces[:, 2] >= 5.0)
    result = ConstraintQp(ConstraintQpConfig(friction_coefficient=0.8)).solve(terms, tau_g)
    assert np.array_equal(result.joint_torque, tau_g)
    assert result.ok and not result.active
    np.testing.assert_allclose(result.contact_forces, forces, atol=1e-8 * np.abs(forces).max())


def _violating_cases(robot, dynamics, standing):
    """(name, terms, q, v, stance, tau_m, config): motion torques that break at least one constraint."""
    q, v = standing
    rng = np.random.default_rng(8)
    cases = []
    terms = dynamics.compute(q, v, ALL)
    tau_g = ProjectedDynamics.inverse_dynamics(terms, np.zeros(NV))[6:]
    haa = np.zeros(12)
    for leg in Leg:
        haa[robot.pin_leg_v_index[leg][0] - 6] = 10.0  # a lateral push through every HAA joint
    low_mu = ConstraintQpConfig(friction_coefficient=0.1)
    cases.append(("low_friction_push", terms, q, v, ALL, tau_g + haa, low_mu))
    cases.append(("large_random", terms, q, v, ALL, rng.uniform(-80.0, 80.0, 12), ConstraintQpConfig()))
    terms_trot = dynamics.compute(q, v, TROT)
    tau_trot = ProjectedDynamics.inverse_dynamics(terms_trot, np.zeros(NV))[6:] + rng.uniform(-30.0, 30.0, 12)
    mid_mu = ConstraintQpConfig(friction_coefficient=0.3)
    cases.append(("trot_random", terms_trot, q, v, TROT, tau_trot, mid_mu))
    q2, v2 = _random_config(robot, rng, ALL, dynamics)
    terms2 = dynamics.compute(q2, v2, ALL)
    cases.append(("moving_random", terms2, q2, v2, ALL, rng.uniform(-60.0, 60.0, 12), ConstraintQpConfig()))
    return cases


def _violates(forces, tau, cfg):
    inner = cfg.friction_coefficient * math.cos(math.pi / 8)
    fr = np.linalg.norm(forces[:, :2], axis=1) > inner * forces[:, 2]
    limits = np.any(np.abs(tau) > cfg.torque_limit_nm)
    return bool(limits or np.any(forces[:, 2] < cfg.min_normal_force_n) or fr.any())


def test_violating_torque_result_satisfies_constraints(robot, dynamics, standing):
    """Violating motion torques: the command meets |tau| <= limit, the cone and f_n >= f_min."""
    for name, terms, q, v, stance, tau_m, cfg in _violating_cases(robot, dynamics, standing):
        assert _violates(_kkt_forces(robot, q, v, stance, tau_m), tau_m, cfg), name
        result = ConstraintQp(cfg).solve(terms, tau_m)
        assert result.ok and result.active, name
        tau = result.joint_torque
        assert np.all(np.abs(tau) <= cfg.torque_limit_nm + 1e-7), name
        forces = _kkt_forces(robot, q, v, stance, tau)
        assert np.all(forces[:, 2] >= cfg.min_normal_force_n - 1e-6), name
        assert _true_friction_ratio(forces, cfg.friction_coefficient) <= 1.0 + 1e-6, name
        tol = 1e-7 * np.abs(forces).max()
        np.testing.assert_allclose(result.contact_forces, forces, atol=tol, err_msg=name)
        ratio = _true_friction_ratio(forces, cfg.friction_coefficient)
        assert result.max_friction_ratio == pytest.approx(ratio, rel=1e-6)


def test_violating_torque_matches_slsqp_optimum(robot, dynamics, standing):
    """The QP optimum equals SciPy SLSQP's on the same problem built from the oracle force map (1e-4)."""
    for name, terms, q, v, stance, tau_m, cfg in _violating_cases(robot, dynamics, standing):
        offset, matrix = _oracle_affine_map(robot, q, v, stance)
        mu, f_min, limit = cfg.friction_coefficient, cfg.min_normal_force_n, cfg.torque_limit_nm
        expected = _slsqp(offset, matrix, tau_m, mu, f_min, limit)
        result = ConstraintQp(cfg).solve(terms, tau_m)
        np.testing.assert_allclose(result.joint_torque, expected, atol=1e-4, err_msg=name)
        assert np.linalg.norm(result.joint_torque - tau_m) > 1e-3, name  # the QP really moved the torques


def test_warm_started_qp_matches_fresh_qp(robot, dynamics, standing):
    """Reusing one ConstraintQp across different problems (warm start) gives the fresh-instance optimum."""
    cases = _violating_cases(robot, dynamics, standing)
    default = [c for c in cases if c[6] == ConstraintQpConfig()]
    shared = ConstraintQp(ConstraintQpConfig())
    for name, terms, q, v, stance, tau_m, cfg in default + default[::-1]:
        fresh = ConstraintQp(cfg).solve(terms, tau_m).joint_torque
        np.testing.assert_allclose(shared.solve(terms, tau_m).joint_torque, fresh, atol=1e-6, err_msg=name)


def test_infeasible_qp_falls_back_safely(dynamics, standing):
    """An unreachable f_min (1e5 N with 40 N m) makes the QP fail quickly (< 1 s, far from the 2.5 ms
    cycle's worst case it used to reach: 15 s): finite, clipped tau_m, ok False."""
    q, v = standing
    terms = dynamics.compute(q, v, ALL)
    tau_m = np.random.default_rng(2).uniform(-70.0, 70.0, 12)
    result = ConstraintQp(ConstraintQpConfig(min_normal_force_n=1e5)).solve(terms, tau_m)
    assert not result.ok
    assert np.all(np.isfinite(result.joint_torque)) and np.all(np.isfinite(result.contact_forces))
    assert np.all(np.abs(result.joint_torque) <= LIMIT)
    np.testing.assert_array_equal(result.joint_torque, np.clip(tau_m, -LIMIT, LIMIT))
    assert result.solve_time_us < 1e6


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_motion_torque_gives_finite_output(dynamics, standing, bad):
    """A NaN/inf motion torque never reaches the motors: the output is finite, within limits, ok False."""
    q, v = standing
    terms = dynamics.compute(q, v, ALL)
    tau_m = np.full(12, 1.0)
    tau_m[4] = bad
    result = ConstraintQp(ConstraintQpConfig()).solve(terms, tau_m)
    assert not result.ok
    assert np.all(np.isfinite(result.joint_torque))
    assert np.all(np.abs(result.joint_torque) <= LIMIT)
    assert np.all(np.isfinite(result.contact_forces))


@pytest.mark.parametrize(
    ("field", "value"),
    [("friction_coefficient", 0.0), ("friction_coefficient", np.nan), ("torque_limit_nm", -1.0),
     ("min_normal_force_n", -1.0), ("min_normal_force_n", np.inf)],
)
def test_bad_config_raises(field, value):
    """Invalid QP settings raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=field):
        ConstraintQpConfig(**{field: value})
