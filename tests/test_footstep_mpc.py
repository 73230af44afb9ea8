"""Footstep MPC (Eqs. 5-9) against oracles built here from numerical integration of Eq. (1)."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from anymal_lqr.errors import ConfigError
from anymal_lqr.planning.footstep_mpc import FootstepMpc, FootstepMpcConfig


def _touchdown_velocities(pos, vel, p0, t0, plan, cfg):
    """CoM velocity at each future touchdown, by integrating Eq. (1) phase by phase."""
    omega2 = cfg.gravity_mps2 / cfg.com_height_m
    state = np.array([pos, vel], dtype=float)
    out = []
    for duration, zmp in [(t0, p0)] + [(cfg.swing_duration_s, p) for p in plan]:
        if duration > 0.0:
            sol = solve_ivp(
                lambda _t, s, z=zmp: [s[1], omega2 * (s[0] - z)],
                (0.0, duration),
                state,
                method="DOP853",
                rtol=1e-12,
                atol=1e-13,
            )
            state = sol.y[:, -1]
        out.append(state[1])
    return np.array(out[1:])


def _affine_velocity_map(pos, vel, p0, t0, cfg):
    """(M, v0) with touchdown velocities = M p + v0; the dynamics are affine in the ZMPs p."""
    n = cfg.horizon_steps
    v0 = _touchdown_velocities(pos, vel, p0, t0, np.zeros(n), cfg)
    m = np.column_stack([_touchdown_velocities(pos, vel, p0, t0, e, cfg) - v0 for e in np.eye(n)])
    return m, v0


def _step_targets(cfg, axis, sign):
    """Target p_i - p_{i-1}: 0 for x (Eq. 8), s (-1)^i r_y for y (Eq. 9)."""
    i = np.arange(1, cfg.horizon_steps + 1)
    return np.zeros(len(i)) if axis == 0 else sign * (-1.0) ** i * cfg.pacing_offset_m


def _steps(p0, plan):
    return np.diff(np.concatenate([[p0], plan]))


def _cost(plan, m, v0, vd, p0, targets, cfg):
    vel_err = m @ plan + v0 - vd
    step_err = _steps(p0, plan) - targets
    return 0.5 * cfg.velocity_weight * vel_err @ vel_err + 0.5 * cfg.step_weight * step_err @ step_err


def _lstsq_plan(m, v0, vd, p0, targets, cfg):
    """Unconstrained minimiser of Eq. (8)/(9) as a linear least-squares problem."""
    n = cfg.horizon_steps
    diff = np.eye(n) - np.eye(n, k=-1)
    e1 = np.eye(n)[0]
    a = np.vstack([math.sqrt(cfg.velocity_weight) * m, math.sqrt(cfg.step_weight) * diff])
    b = np.concatenate(
        [math.sqrt(cfg.velocity_weight) * (vd - v0), math.sqrt(cfg.step_weight) * (p0 * e1 + targets)]
    )
    return np.linalg.lstsq(a, b, rcond=None)[0]


CASES = [
    # pos, vel, zmp, t0, desired velocity, support sign
    ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.3, (0.5, 0.0), 1),
    ((0.05, -0.02), (0.3, 0.1), (0.02, 0.01), 0.1, (0.8, -0.2), -1),
    ((1.0, 2.0), (-0.4, 0.6), (1.03, 1.96), 0.0, (-0.3, 0.4), 1),
    ((-0.3, 0.1), (0.2, -0.5), (-0.28, 0.12), 0.237, (0.0, 0.0), -1),
]


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("pacing", [0.0, 0.08])
@pytest.mark.parametrize("horizon", [1, 3, 5])
def test_unconstrained_plan_matches_least_squares(case, pacing, horizon):
    """With a bound d that never binds, the QP optimum equals the least-squares solution."""
    cfg = FootstepMpcConfig(kinematic_bound_m=100.0, pacing_offset_m=pacing, horizon_steps=horizon)
    pos, vel, zmp, t0, vd, sign = case
    sol = FootstepMpc(cfg).solve(pos, vel, zmp, t0, vd, sign)
    assert sol.status_ok
    assert sol.zmp_plan_xy.shape == (horizon, 2)
    for axis in range(2):
        m, v0 = _affine_velocity_map(pos[axis], vel[axis], zmp[axis], t0, cfg)
        targets = _step_targets(cfg, axis, sign)
        expected = _lstsq_plan(m, v0, vd[axis], zmp[axis], targets, cfg)
        np.testing.assert_allclose(sol.zmp_plan_xy[:, axis], expected, atol=1e-6)
        np.testing.assert_allclose(sol.predicted_com_velocity_xy[:, axis], m @ expected + v0, atol=1e-5)
    np.testing.assert_array_equal(sol.next_zmp_xy, sol.zmp_plan_xy[0])


@pytest.mark.parametrize(
    ("vel", "vd", "t0"),
    [((0.6, -0.4), (2.0, -1.5), 0.2), ((-0.2, 0.9), (-1.8, 1.2), 0.05), ((0.0, 0.0), (1.5, 1.5), 0.3)],
)
def test_active_bounds_match_second_qp_solver(vel, vd, t0):
    """With small d and fast commands, the plan equals SLSQP's on the same cost and Eq. (7) bounds."""
    cfg = FootstepMpcConfig(kinematic_bound_m=0.1, pacing_offset_m=0.05)
    pos, zmp, sign = (0.1, -0.05), (0.12, -0.03), 1
    sol = FootstepMpc(cfg).solve(pos, vel, zmp, t0, vd, sign)
    assert sol.status_ok
    d = cfg.kinematic_bound_m
    any_active = False
    for axis in range(2):
        m, v0 = _affine_velocity_map(pos[axis], vel[axis], zmp[axis], t0, cfg)
        targets = _step_targets(cfg, axis, sign)
        p0 = zmp[axis]
        start = np.full(cfg.horizon_steps, p0)
        diff = np.eye(cfg.horizon_steps) - np.eye(cfg.horizon_steps, k=-1)
        # SLSQP stalls on costs of order 1e6; dividing by a constant leaves the argmin unchanged.
        scale = 1.0 / _cost(start, m, v0, vd[axis], p0, targets, cfg)

        def fun(p, m=m, v0=v0, vd_axis=vd[axis], p0=p0, targets=targets, scale=scale, diff=diff):
            vel_err = m @ p + v0 - vd_axis
            step_err = _steps(p0, p) - targets
            value = _cost(p, m, v0, vd_axis, p0, targets, cfg)
            grad = cfg.velocity_weight * m.T @ vel_err + cfg.step_weight * diff.T @ step_err
            return scale * value, scale * grad

        result = minimize(
            fun,
            x0=start,
            jac=True,
            method="SLSQP",
            constraints=[
                {"type": "ineq", "fun": lambda p, p0=p0: d - _steps(p0, p), "jac": lambda _p, D=diff: -D},
                {"type": "ineq", "fun": lambda p, p0=p0: d + _steps(p0, p), "jac": lambda _p, D=diff: D},
            ],
            options={"ftol": 1e-15, "maxiter": 500},
        )
        assert result.success, result.message
        np.testing.assert_allclose(sol.zmp_plan_xy[:, axis], result.x, atol=1e-4)
        steps = _steps(p0, sol.zmp_plan_xy[:, axis])
        assert np.all(np.abs(steps) <= d + 1e-6)
        any_active |= bool(np.any(np.abs(np.abs(steps) - d) < 1e-6))
    assert any_active


@pytest.mark.parametrize("t0", [0.0, 0.12, 0.3])
def test_pacing_offset_alternates_with_support_sign(t0):
    """With r_y > 0, zero command and the CoM at rest on the ZMP, steps have sign s (-1)^i."""
    cfg = FootstepMpcConfig(pacing_offset_m=0.08, velocity_weight=1.0, horizon_steps=4)
    mpc = FootstepMpc(cfg)
    zmp = (0.2, -0.1)
    i = np.arange(1, cfg.horizon_steps + 1)
    plans = {}
    for sign in (1, -1):
        sol = mpc.solve(zmp, (0.0, 0.0), zmp, t0, (0.0, 0.0), sign)
        assert sol.status_ok
        steps = _steps(zmp[1], sol.zmp_plan_xy[:, 1])
        np.testing.assert_array_equal(np.sign(steps), sign * (-1.0) ** i)
        assert np.all(np.abs(steps) > 1e-3)
        np.testing.assert_allclose(sol.zmp_plan_xy[:, 0], zmp[0], atol=1e-8)  # x stays put
        plans[sign] = sol.zmp_plan_xy[:, 1] - zmp[1]
    np.testing.assert_allclose(plans[-1], -plans[1], atol=1e-8)


def test_pacing_offset_ignored_when_zero():
    """With r_y = 0 (trot) the support sign does not change the plan."""
    mpc = FootstepMpc(FootstepMpcConfig())
    args = ((0.0, 0.1), (0.3, -0.2), (0.02, 0.08), 0.1, (0.5, 0.1))
    a = mpc.solve(*args, 1).zmp_plan_xy
    b = mpc.solve(*args, -1).zmp_plan_xy
    np.testing.assert_allclose(a, b, atol=1e-8)


def test_warm_started_solves_match_fresh_instances():
    """Repeated warm-started solves give the same plan as a fresh planner on the same input."""
    cfg = FootstepMpcConfig(kinematic_bound_m=0.15, pacing_offset_m=0.08)
    mpc = FootstepMpc(cfg)
    rng = np.random.default_rng(7)
    for _ in range(30):
        pos = rng.uniform(-0.5, 0.5, 2)
        args = (
            pos,
            rng.uniform(-1.0, 1.0, 2),
            pos + rng.uniform(-0.05, 0.05, 2),
            rng.uniform(0.0, cfg.swing_duration_s),
            rng.uniform(-1.5, 1.5, 2),
            int(rng.choice([-1, 1])),
        )
        warm = mpc.solve(*args)
        fresh = FootstepMpc(cfg).solve(*args)
        assert warm.status_ok and fresh.status_ok
        np.testing.assert_allclose(warm.zmp_plan_xy, fresh.zmp_plan_xy, atol=1e-7)
        np.testing.assert_allclose(warm.predicted_com_velocity_xy, fresh.predicted_com_velocity_xy, atol=1e-6)
        assert warm.solve_time_us > 0.0 and warm.iterations >= 0


def test_failed_qp_falls_back_to_feasible_plan():
    """If a QP does not converge, status_ok is False and the plan is finite and obeys Eq. (7)."""
    cfg = FootstepMpcConfig(kinematic_bound_m=0.1)
    mpc = FootstepMpc(cfg)
    for qp in mpc._qps:  # noqa: SLF001  (forcing a solver failure)
        qp.settings.max_iter = 1
    zmp = (0.4, -0.3)
    sol = mpc.solve((0.0, 0.0), (1.0, -1.0), zmp, 0.2, (2.0, -2.0), 1)
    assert not sol.status_ok
    for arr in (sol.zmp_plan_xy, sol.next_zmp_xy, sol.predicted_com_velocity_xy):
        assert np.all(np.isfinite(arr))
    for axis in range(2):
        assert np.all(np.abs(_steps(zmp[axis], sol.zmp_plan_xy[:, axis])) <= cfg.kinematic_bound_m + 1e-12)


GOOD = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.1, (0.5, 0.0), 1)


@pytest.mark.parametrize(
    ("index", "value", "name"),
    [
        (0, (0.0, float("nan")), "com_position_xy"),
        (1, (0.0, 0.0, 0.0), "com_velocity_xy"),
        (2, (float("inf"), 0.0), "zmp_xy"),
        (3, -0.01, "remaining_swing_s"),
        (3, 0.31, "remaining_swing_s"),
        (3, float("nan"), "remaining_swing_s"),
        (4, (float("nan"), 0.0), "desired_velocity_xy"),
        (4, (0.0, float("inf")), "desired_velocity_xy"),
        (5, 0, "support_sign"),
        (5, 2, "support_sign"),
        (5, True, "support_sign"),
        (5, "left", "support_sign"),
    ],
)
def test_bad_solve_input_raises_config_error(index, value, name):
    """Non-finite vectors, wrong shapes, t0 outside [0, T_s] and s not in {-1, +1} are rejected."""
    args = list(GOOD)
    args[index] = value
    with pytest.raises(ConfigError, match=name):
        FootstepMpc().solve(*args)


def test_remaining_swing_tolerates_tiny_overshoot():
    """t0 a hair outside [0, T_s] (timing jitter) is accepted and clipped."""
    mpc = FootstepMpc()
    args = list(GOOD)
    args[3] = 0.3 + 1e-9
    a = mpc.solve(*args)
    args[3] = 0.3
    b = mpc.solve(*args)
    np.testing.assert_allclose(a.zmp_plan_xy, b.zmp_plan_xy, atol=1e-9)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("swing_duration_s", 0.0),
        ("swing_duration_s", float("inf")),
        ("com_height_m", -0.42),
        ("gravity_mps2", float("nan")),
        ("horizon_steps", 0),
        ("horizon_steps", 21),
        ("horizon_steps", 2.5),
        ("velocity_weight", 0.0),
        ("step_weight", -1.0),
        ("kinematic_bound_m", 0.0),
        ("pacing_offset_m", -0.08),
        ("pacing_offset_m", "0.08"),
    ],
)
def test_bad_config_raises_config_error(field, value):
    """Invalid config values raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=field):
        replace(FootstepMpcConfig(), **{field: value})
