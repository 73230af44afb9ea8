"""Constraint-space QP (friction pyramids, unilateral contact, torque limits) against oracles built here:
rigid-contact forces and accelerations from pin.constraintDynamics, M from pin.crba, and a second
solver (SciPy trust-constr)."""

import math
import time
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from oracles import pinocchio_contact_dynamics
from scipy.optimize import Bounds, LinearConstraint, minimize

from anymal_lqr.control import constraint_qp
from anymal_lqr.control.constraint_qp import (
    SLACK_WEIGHT,
    ConstraintQp,
    ConstraintQpConfig,
    QpObjective,
    contact_force_map,
)
from anymal_lqr.errors import ConfigError
from anymal_lqr.model import NOMINAL_JOINT_POSITION, NV, Leg
from anymal_lqr.projected_dynamics import ProjectedDynamics

ALL = np.array([True, True, True, True])
TROT = np.array([True, False, False, True])
LIMIT = 40.0
CONE_MARGIN = getattr(constraint_qp, "CONE_MARGIN", 0.0)
"""Design constant of the QP: its pyramid is shrunk by this fraction (a parameter, not a result)."""


@pytest.fixture(params=["python", "compiled"])
def make_qp(request):
    """Both paths of ``ConstraintQp.solve`` meet every oracle below: Python and its C++ twin."""
    compiled = request.param == "compiled"
    return lambda config: ConstraintQp(config, compiled=compiled)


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


def _oracle_hessian(robot, q, v, stance, cfg):
    """H of the QP objective from Pinocchio alone: I (``torque``) or A^T M A + eps I (``acceleration``),
    A = d qdd / d tau by 13 constraintDynamics solves (qdd is affine in tau), M = pin.crba."""
    if cfg.objective is QpObjective.TORQUE:
        return np.eye(12)
    qdd0 = pinocchio_contact_dynamics(robot, q, v, np.zeros(12), stance)[0]
    a = np.column_stack([pinocchio_contact_dynamics(robot, q, v, e, stance)[0] - qdd0 for e in np.eye(12)])
    m = pin.crba(robot.model, robot.model.createData(), q)
    m = np.triu(m) + np.triu(m, 1).T
    return a.T @ m @ a + cfg.torque_regularization * np.eye(12)


def _true_friction_ratio(forces, mu):
    return float(np.max(np.linalg.norm(forces[:, :2], axis=1) / (mu * forces[:, 2])))


def _contact_rows(offset, matrix, mu, f_min):
    """(G, g) with G tau + g >= 0 for the inscribed 8-face pyramid and f_n >= f_min, rows scaled to unit.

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
    return np.vstack(rows), np.concatenate(rhs)


def _second_solver(offset, matrix, tau_m, mu, f_min, limit, hessian, slack_weight=None, extra_rows=None):
    """SciPy's trust-constr (interior point): min 1/2 (tau - tau_m)^T H (tau - tau_m) s.t. the pyramid,
    f_n >= f_min, |tau| <= limit (a number; or a pair (lower, upper) of per-joint bounds) and, if given,
    ``extra_rows`` (G, g): G tau + g >= 0.

    With ``slack_weight`` rho, the relaxed problem instead: every contact row G_i tau + g_i + s_i >= 0
    with s >= 0 [N] and + rho/2 ||s||^2 in the objective. (SLSQP, used before, stalls in its line
    search on the ``acceleration`` objective, whose H has a condition number of ~1e6.)"""
    g_mat, g_off = _contact_rows(offset, matrix, mu, f_min)
    if extra_rows is not None:
        g_mat, g_off = np.vstack([g_mat, extra_rows[0]]), np.r_[g_off, extra_rows[1]]
    rows = g_mat.shape[0]
    n = 12 if slack_weight is None else 12 + rows
    h = np.zeros((n, n))
    h[:12, :12] = hessian
    joint_low, joint_high = (np.full(12, -limit), np.full(12, limit)) if np.isscalar(limit) else limit
    if slack_weight is None:
        norms = np.linalg.norm(g_mat, axis=1)
        a_mat, a_off = g_mat / norms[:, None], g_off / norms
        low, high = joint_low, joint_high
    else:
        h[12:, 12:] = slack_weight * np.eye(rows)
        a_mat, a_off = np.hstack([g_mat, np.eye(rows)]), g_off
        low, high = np.r_[joint_low, np.zeros(rows)], np.r_[joint_high, np.full(rows, np.inf)]
    target = np.r_[tau_m, np.zeros(n - 12)]
    scale = 1.0 / np.max(np.diag(h))
    clipped = np.clip(tau_m, joint_low, joint_high)
    start = np.r_[clipped, np.maximum(0.0, -(g_mat @ clipped + g_off)) if slack_weight is not None else np.zeros(0)]
    res = minimize(
        lambda x: 0.5 * scale * (x - target) @ h @ (x - target), start,
        jac=lambda x: scale * h @ (x - target), hess=lambda x: scale * h, method="trust-constr",
        constraints=[LinearConstraint(a_mat, -a_off, np.inf)], bounds=Bounds(low, high),
        options={"gtol": 1e-12, "xtol": 1e-14, "maxiter": 5000},
    )
    assert res.status in (1, 2), res.message
    return res.x[:12]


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


def test_feasible_motion_torque_is_returned_unchanged(make_qp, robot, dynamics, standing):
    """A gravity-compensation torque that meets every constraint is returned bit-for-bit, active False."""
    q, v = standing
    terms = dynamics.compute(q, v, ALL)
    tau_g = ProjectedDynamics.inverse_dynamics(terms, np.zeros(NV))[6:]
    forces = _kkt_forces(robot, q, v, ALL, tau_g)
    # Preconditions checked with the oracle: inside the limits, the pyramid and f_n >= 5 N.
    assert np.all(np.abs(tau_g) <= LIMIT)
    assert _true_friction_ratio(forces, 0.8) < 0.9 * math.cos(math.pi / 8)
    assert np.all(forces[:, 2] >= 5.0)
    result = make_qp(ConstraintQpConfig(friction_coefficient=0.8)).solve(terms, tau_g)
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
    torque = ConstraintQpConfig(objective=QpObjective.TORQUE)
    cases.append(("low_friction_push_torque", terms, q, v, ALL, tau_g + haa, replace(low_mu, objective="torque")))
    cases.append(("trot_random_torque", terms_trot, q, v, TROT, tau_trot, replace(mid_mu, objective="torque")))
    cases.append(("moving_random_torque", terms2, q2, v2, ALL, rng.uniform(-60.0, 60.0, 12), torque))
    return cases


def _violates(forces, tau, cfg):
    inner = cfg.friction_coefficient * math.cos(math.pi / 8)
    fr = np.linalg.norm(forces[:, :2], axis=1) > inner * forces[:, 2]
    limits = np.any(np.abs(tau) > cfg.torque_limit_nm)
    return bool(limits or np.any(forces[:, 2] < cfg.min_normal_force_n) or fr.any())


def test_violating_torque_result_satisfies_constraints(make_qp, robot, dynamics, standing):
    """Violating motion torques: the command meets |tau| <= limit, the cone and f_n >= f_min."""
    for name, terms, q, v, stance, tau_m, cfg in _violating_cases(robot, dynamics, standing):
        assert _violates(_kkt_forces(robot, q, v, stance, tau_m), tau_m, cfg), name
        result = make_qp(cfg).solve(terms, tau_m)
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


def test_violating_torque_matches_second_solver_optimum(make_qp, robot, dynamics, standing):
    """The QP optimum equals SciPy trust-constr's on the same problem built from the oracle force map and, for
    the ``acceleration`` objective, the oracle's A^T M A (1e-4), for both objectives."""
    for name, terms, q, v, stance, tau_m, cfg in _violating_cases(robot, dynamics, standing):
        offset, matrix = _oracle_affine_map(robot, q, v, stance)
        mu, f_min, limit = cfg.friction_coefficient, cfg.min_normal_force_n, cfg.torque_limit_nm
        hessian = _oracle_hessian(robot, q, v, stance, cfg)
        expected = _second_solver(offset, matrix, tau_m, mu, f_min, limit, hessian)
        result = make_qp(cfg).solve(terms, tau_m)
        np.testing.assert_allclose(result.joint_torque, expected, atol=1e-4, err_msg=name)
        assert np.linalg.norm(result.joint_torque - tau_m) > 1e-3, name  # the QP really moved the torques


def test_warm_started_qp_matches_fresh_qp(make_qp, robot, dynamics, standing):
    """Reusing one ConstraintQp across different problems (warm start) gives the fresh-instance optimum."""
    cases = _violating_cases(robot, dynamics, standing)
    default = [c for c in cases if c[6] == ConstraintQpConfig()]
    shared = make_qp(ConstraintQpConfig())
    for name, terms, _q, _v, _stance, tau_m, cfg in default + default[::-1]:
        fresh = make_qp(cfg).solve(terms, tau_m).joint_torque
        np.testing.assert_allclose(shared.solve(terms, tau_m).joint_torque, fresh, atol=1e-6, err_msg=name)


def _infeasible_cases(robot, dynamics, standing):
    """(name, terms, q, v, stance, tau_m, config) whose constraints no torque within the limits meets."""
    q, v = standing
    rng = np.random.default_rng(2)
    return [
        ("heavy_stand", dynamics.compute(q, v, ALL), q, v, ALL, rng.uniform(-30.0, 30.0, 12),
         ConstraintQpConfig(torque_limit_nm=10.0, min_normal_force_n=100.0, friction_coefficient=0.1)),
        ("weak_trot", dynamics.compute(q, v, TROT), q, v, TROT, rng.uniform(-30.0, 30.0, 12),
         ConstraintQpConfig(torque_limit_nm=20.0, min_normal_force_n=200.0, friction_coefficient=0.3)),
    ]


def test_infeasible_qp_gives_the_least_violating_torques(make_qp, robot, dynamics, standing):
    """Infeasible constraints: the command is the relaxed QP's (slack on every contact row, rho/2 ||s||^2),
    equal to the second solver's optimum of that problem, within the limits, ok False and relaxed True,
    and it violates the contact rows less than tau_m clipped to the limits (the old fallback). Quick
    (< 1 s of the thread's CPU; an infeasible solve once took 15 s)."""
    for name, terms, q, v, stance, tau_m, cfg in _infeasible_cases(robot, dynamics, standing):
        qp = make_qp(cfg)
        cpu_start = time.thread_time()
        result = qp.solve(terms, tau_m)
        assert time.thread_time() - cpu_start < 1.0, name
        assert not result.ok and result.relaxed, name
        tau = result.joint_torque
        assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= cfg.torque_limit_nm + 1e-9), name
        offset, matrix = _oracle_affine_map(robot, q, v, stance)
        hessian = _oracle_hessian(robot, q, v, stance, cfg)
        rho = SLACK_WEIGHT * float(np.mean(np.diag(hessian)))
        limit = cfg.torque_limit_nm
        expected = _second_solver(offset, matrix, tau_m, cfg.friction_coefficient, cfg.min_normal_force_n, limit,
                                  hessian, slack_weight=rho)
        np.testing.assert_allclose(tau, expected, atol=1e-4 * max(1.0, limit), err_msg=name)
        g_mat, g_off = _contact_rows(offset, matrix, cfg.friction_coefficient, cfg.min_normal_force_n)
        violation = [float(np.sum(np.minimum(0.0, g_mat @ t + g_off) ** 2)) for t in (tau, np.clip(tau_m, -limit,
                                                                                                   limit))]
        assert violation[0] < violation[1], name


def test_unsolvable_relaxed_qp_falls_back_to_clipped_motion_torque(make_qp, dynamics, standing):
    """An unreachable f_min (1e5 N with 40 N m): neither QP converges within its iteration caps, so the
    command is tau_m clipped to the limits, finite, ok False, relaxed False, within 1 s of CPU (the caps bound the
    work; the thread's CPU time, not the wall time, which a loaded machine stretches: CI once saw 2.3 s of wall)."""
    q, v = standing
    terms = dynamics.compute(q, v, ALL)
    tau_m = np.random.default_rng(2).uniform(-70.0, 70.0, 12)
    qp = make_qp(ConstraintQpConfig(min_normal_force_n=1e5))
    cpu_start = time.thread_time()
    result = qp.solve(terms, tau_m)
    cpu_s = time.thread_time() - cpu_start
    assert not result.ok and not result.relaxed
    assert np.all(np.isfinite(result.joint_torque)) and np.all(np.isfinite(result.contact_forces))
    np.testing.assert_array_equal(result.joint_torque, np.clip(tau_m, -LIMIT, LIMIT))
    assert cpu_s < 1.0


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_motion_torque_gives_finite_output(make_qp, dynamics, standing, bad):
    """A NaN/inf motion torque never reaches the motors: the output is finite, within limits, ok False."""
    q, v = standing
    terms = dynamics.compute(q, v, ALL)
    tau_m = np.full(12, 1.0)
    tau_m[4] = bad
    result = make_qp(ConstraintQpConfig()).solve(terms, tau_m)
    assert not result.ok
    assert np.all(np.isfinite(result.joint_torque))
    assert np.all(np.abs(result.joint_torque) <= LIMIT)
    assert np.all(np.isfinite(result.contact_forces))


@pytest.mark.parametrize(
    ("field", "value"),
    [("friction_coefficient", 0.0), ("friction_coefficient", np.nan), ("torque_limit_nm", -1.0),
     ("min_normal_force_n", -1.0), ("min_normal_force_n", np.inf), ("objective", "gauss"),
     ("torque_regularization", 0.0), ("torque_regularization", np.nan), ("envelope_lookahead_s", -0.001),
     ("envelope_lookahead_s", 0.5), ("envelope_lookahead_s", np.nan)],
)
def test_bad_config_raises(field, value):
    """Invalid QP settings raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=field):
        ConstraintQpConfig(**{field: value})


def test_the_same_problem_gives_the_same_bits_in_fresh_solvers(make_qp, robot, dynamics, standing):
    """Lockstep needs a QP to be a function of its problem: the violating cases solved by 12 fresh
    ConstraintQp instances, with the heap disturbed in between (ProxQP's own answers differed in the
    last bits with its workspace's alignment), agree bit for bit."""
    rng = np.random.default_rng(0)
    for name, terms, _q, _v, _stance, tau_m, cfg in _violating_cases(robot, dynamics, standing):
        answers = set()
        for _ in range(12):
            clutter = [np.empty(int(rng.integers(1, 80))) for _ in range(int(rng.integers(0, 30)))]
            answers.add(make_qp(cfg).solve(terms, tau_m.copy()).joint_torque.tobytes())
            del clutter
        assert len(answers) == 1, name


def _envelope_bounds(joint_speed, peak, max_speed):
    """The drives' torque bounds at these joint speeds, written out: motoring (torque along the speed) falls on the
    line from (0, peak) to (max_speed, 0) and is 0 beyond; braking has the peak."""
    motoring = peak * np.maximum(0.0, 1.0 - np.abs(joint_speed) / max_speed)
    lower = np.where(joint_speed < 0.0, -motoring, -peak)
    upper = np.where(joint_speed > 0.0, motoring, peak)
    return lower, upper


def test_torque_speed_envelope_bounds_the_qp(make_qp, robot, dynamics, standing):
    """With ``max_joint_speed_radps``, each torque stays within its drive's envelope at the state's joint speed: the
    optimum equals SciPy trust-constr's with those bounds written out (1e-4), and a motion torque inside the flat
    limit but beyond the envelope is not sent unchanged."""
    rng = np.random.default_rng(34)
    q, v = _random_config(robot, rng, ALL, dynamics)
    v = v.copy()
    v[6:] = rng.uniform(-9.0, 9.0, 12)  # a drive has 10-100 % of its peak left to motor at these speeds
    terms = dynamics.compute(q, v, ALL)
    tau_g = ProjectedDynamics.inverse_dynamics(terms, np.zeros(NV))[6:]
    flat = ConstraintQpConfig()
    cfg = replace(flat, max_joint_speed_radps=12.0)
    lower, upper = _envelope_bounds(v[6:], cfg.torque_limit_nm, 12.0)
    offset, matrix = _oracle_affine_map(robot, q, v, ALL)
    hessian = _oracle_hessian(robot, q, v, ALL, cfg)
    along = np.sign(v[6:])  # motoring: the torque the way each joint turns
    for tau_m in (tau_g + 15.0 * along, tau_g + along * rng.uniform(5.0, 25.0, 12)):
        tau_m = np.clip(tau_m, -cfg.torque_limit_nm, cfg.torque_limit_nm)
        outside = (tau_m > upper + 1e-3) | (tau_m < lower - 1e-3)
        assert outside.any()  # the case tests the envelope, not only the flat limit
        result = make_qp(cfg).solve(terms, tau_m, v[6:])
        assert result.ok and result.active
        tau = result.joint_torque
        assert np.all(tau <= upper + 1e-7) and np.all(tau >= lower - 1e-7)
        expected = _second_solver(offset, matrix, tau_m, cfg.friction_coefficient, cfg.min_normal_force_n,
                                  (lower, upper), hessian)
        np.testing.assert_allclose(tau, expected, atol=1e-4)
        assert not np.allclose(tau, make_qp(flat).solve(terms, tau_m, v[6:]).joint_torque, atol=1e-3)


def test_without_max_speed_the_joint_speed_does_not_matter(make_qp, robot, dynamics, standing):
    """``max_joint_speed_radps`` 0 is the paper's flat limit: any joint speed gives the bits of the QP at rest."""
    q, v = standing
    terms = dynamics.compute(q, v, ALL)
    tau_m = np.random.default_rng(3).uniform(-80.0, 80.0, 12)
    at_rest = make_qp(ConstraintQpConfig()).solve(terms, tau_m).joint_torque
    moving = make_qp(ConstraintQpConfig()).solve(terms, tau_m, np.full(12, 20.0)).joint_torque
    assert at_rest.tobytes() == moving.tobytes()
    assert np.max(np.abs(at_rest)) == pytest.approx(LIMIT)


LOOKAHEAD_S = 0.0025 + 1.0 / (2.0 * math.pi * 70.0)
"""The ANYmal hardware's command-to-torque time: one cycle's delay and the 70 Hz lag's time constant."""


def _predicted_speed(robot, q, v, stance, tau, lookahead_s):
    """The joint speeds lookahead_s after the state under tau, by pin.constraintDynamics' acceleration."""
    qdd = pinocchio_contact_dynamics(robot, q, v, tau, stance)[0]
    return v[6:] + lookahead_s * qdd[6:]


@pytest.mark.parametrize("stance", [ALL, TROT, np.array([False] * 4)], ids=["stand", "trot", "flight"])
def test_envelope_rows_bound_the_torque_at_the_predicted_speed(robot, dynamics, stance):
    """Each predicted-envelope row's margin is the envelope line's at the speed pin.constraintDynamics predicts: for
    random torques, u - (C tau) = tau_p - tau - k w and (C tau) - l = tau + tau_p + k w, k = tau_p / w_max."""
    rng = np.random.default_rng(7)
    cfg = ConstraintQpConfig(max_joint_speed_radps=12.0, envelope_lookahead_s=LOOKAHEAD_S)
    qp = ConstraintQp(cfg)
    for _ in range(3):
        q, v = _random_config(robot, rng, stance, dynamics)
        v = v.copy()
        v[6:] = rng.uniform(-10.0, 10.0, 12)
        terms = dynamics.compute(q, v, stance)
        minv = np.linalg.inv(terms.mass_matrix)
        c, lower, upper = qp.envelope_rows(terms, contact_force_map(terms, minv), minv, v[6:])
        assert c.shape == (24, 12)
        for _ in range(3):
            tau = rng.uniform(-40.0, 40.0, 12)
            speed = _predicted_speed(robot, q, v, stance, tau, LOOKAHEAD_S)
            k = LIMIT / 12.0
            rows = c @ tau
            np.testing.assert_allclose(upper[:12] - rows[:12], LIMIT - tau - k * speed, atol=1e-7)
            np.testing.assert_allclose(rows[12:] - lower[12:], tau + LIMIT + k * speed, atol=1e-7)


def test_predictive_envelope_keeps_the_command_within_the_envelope_when_it_acts(make_qp, robot, dynamics):
    """With ``envelope_lookahead_s``, the torques are within the envelope at the state's speed and at the speed
    pin.constraintDynamics predicts that much later (1e-6), where without it the second is exceeded; the optimum
    equals SciPy trust-constr's with those rows written out from the oracle's affine acceleration (1e-4)."""
    rng = np.random.default_rng(35)
    q, v = _random_config(robot, rng, TROT, dynamics)
    v = v.copy()
    v[6:] = rng.uniform(-8.0, 8.0, 12)
    terms = dynamics.compute(q, v, TROT)
    tau_g = ProjectedDynamics.inverse_dynamics(terms, np.zeros(NV))[6:]
    now = replace(ConstraintQpConfig(), max_joint_speed_radps=12.0)
    ahead = replace(now, envelope_lookahead_s=LOOKAHEAD_S)
    lower, upper = _envelope_bounds(v[6:], LIMIT, 12.0)
    tau_m = np.clip(tau_g + 20.0 * np.sign(v[6:]), lower, upper)  # motoring hard, within the envelope now
    k = LIMIT / 12.0

    def worst_margin(tau):
        speed = _predicted_speed(robot, q, v, TROT, tau, LOOKAHEAD_S)
        return float(np.min(np.r_[LIMIT - tau - k * speed, tau + LIMIT + k * speed]))

    assert worst_margin(make_qp(now).solve(terms, tau_m, v[6:]).joint_torque) < -1.0
    result = make_qp(ahead).solve(terms, tau_m, v[6:])
    assert result.ok and result.active
    tau = result.joint_torque
    assert worst_margin(tau) >= -1e-6
    assert np.all(tau <= upper + 1e-7) and np.all(tau >= lower - 1e-7)
    # The oracle's rows: w(tau) = v + dt (qdd0 + A tau), both from constraintDynamics.
    qdd0 = pinocchio_contact_dynamics(robot, q, v, np.zeros(12), TROT)[0][6:]
    a = np.column_stack([pinocchio_contact_dynamics(robot, q, v, e, TROT)[0][6:] - qdd0 for e in np.eye(12)])
    w0 = v[6:] + LOOKAHEAD_S * qdd0
    row = np.eye(12) + k * LOOKAHEAD_S * a  # -tau_p <= tau + k w(tau) <= tau_p
    env, env_off = np.vstack([-row, row]), np.r_[LIMIT - k * w0, LIMIT + k * w0]
    offset, matrix = _oracle_affine_map(robot, q, v, TROT)
    expected = _second_solver(offset, matrix, tau_m, ahead.friction_coefficient, ahead.min_normal_force_n,
                              (lower, upper), _oracle_hessian(robot, q, v, TROT, ahead), extra_rows=(env, env_off))
    np.testing.assert_allclose(tau, expected, atol=1e-4)


def test_predictive_envelope_rows_need_a_max_speed(make_qp, robot, dynamics, standing):
    """``envelope_lookahead_s`` without a torque-speed envelope is the flat limit: the bits of the QP without it."""
    q, v = standing
    terms = dynamics.compute(q, v, ALL)
    tau_m = np.random.default_rng(4).uniform(-80.0, 80.0, 12)
    flat = make_qp(ConstraintQpConfig()).solve(terms, tau_m, np.full(12, 5.0)).joint_torque
    looking = make_qp(ConstraintQpConfig(envelope_lookahead_s=LOOKAHEAD_S)).solve(terms, tau_m, np.full(12, 5.0))
    assert flat.tobytes() == looking.joint_torque.tobytes()
