"""The compiled fast path (anymal_lqr._native) against its oracle, the Python fast path.

Oracles: Pinocchio's Python bindings (the rigid-contact dynamics on the original model), the Python
``AnalyticBaseLinearizer`` and ``lqr.newton_kleinman``, SciPy's Lyapunov solver and ``control.lqr``. The
compiled code must reproduce them to 1e-9 relative, not approximate them.
"""

from __future__ import annotations

from dataclasses import replace
from itertools import product

import control
import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg

from anymal_lqr.control.base_linearization import AnalyticBaseLinearizer
from anymal_lqr.control.compiled import CompiledBaseLinearizer, newton_kleinman_compiled
from anymal_lqr.control.controller import ControllerConfig, WholeBodyController
from anymal_lqr.control.lqr import LqrError, LqrSolver, RiccatiMethod, newton_kleinman, solve_lqr
from anymal_lqr.errors import ConfigError
from anymal_lqr.model import NV, Numerics, native_module
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.projected_dynamics import ProjectedDynamics
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig

TIGHT = 1e-9
STANCE_SETS = [np.array(s, dtype=bool) for s in product((False, True), repeat=4)]


def _relative(actual, expected) -> float:
    scale = np.abs(expected).max()
    assert scale > 0.0
    return float(np.abs(np.asarray(actual) - expected).max() / scale)


def _random_states(robot, count: int, seed: int):
    """Configurations with tilted bases, bent legs and random velocities (not only the standing pose)."""
    rng = np.random.default_rng(seed)
    q_stand, _ = robot.to_pinocchio(robot.standing_state())
    out = []
    for _ in range(count):
        q = q_stand.copy()
        q[0:3] += rng.uniform(-0.2, 0.2, 3)
        quat = pin.Quaternion(pin.rpy.rpyToMatrix(rng.uniform(-0.4, 0.4, 3) * np.array([1.0, 1.0, 4.0])))
        q[3:7] = (quat.x, quat.y, quat.z, quat.w)
        q[7:] += rng.uniform(-0.4, 0.4, 12)
        v = rng.standard_normal(NV)
        tau = np.r_[np.zeros(6), rng.uniform(-40.0, 40.0, 12)]
        out.append((q, v, tau))
    return out


def _pinocchio_qdd(robot, q, v, tau, stance):
    """qdd of Pinocchio's Python bindings on the original model: ABA with no stance foot, else the KKT
    rigid-contact dynamics (constraintDynamics) with the stance feet's 3D contacts."""
    model = robot.model
    data = model.createData()
    if not stance.any():
        return pin.aba(model, data, q, v, tau)
    models = [pin.RigidConstraintModel(pin.ContactType.CONTACT_3D, model, model.frames[f].parentJoint,
                                       model.frames[f].placement, pin.LOCAL_WORLD_ALIGNED)
              for leg, f in enumerate(robot.foot_frame_ids) if stance[leg]]
    datas = [m.createData() for m in models]
    pin.initConstraintDynamics(model, data, models, datas)
    return pin.constraintDynamics(model, data, q, v, tau, models, datas, pin.ProximalSettings(1e-12, 0.0, 1))


@pytest.fixture(scope="module")
def compiled(robot) -> CompiledBaseLinearizer:
    return CompiledBaseLinearizer(robot)


def test_the_rebuilt_model_has_the_dynamics_of_pinocchios(robot, compiled):
    """The C++ copy of the model: its rigid-contact qdd equals Pinocchio's Python constraintDynamics (and ABA
    with no stance foot) on the original model, for all 16 stance sets."""
    for (q, v, tau), stance in zip(_random_states(robot, 16, seed=3), STANCE_SETS, strict=False):
        expected = _pinocchio_qdd(robot, q, v, tau, stance)
        assert _relative(compiled.forward_dynamics(q, v, tau, stance), expected) <= TIGHT, stance


TERM_FIELDS = ("mass_matrix", "nonlinear", "contact_jacobian", "contact_drift", "projector", "constraint_inertia",
               "projector_dot_v", "foot_jacobians", "foot_drifts", "foot_positions", "torque_map")


def test_compiled_contact_terms_equal_the_python_ones(robot):
    """ProjectedDynamics(compiled=True).compute equals the Python compute term by term (Eqs. (11)-(14), and the
    least-norm torque map W) for every stance set; its foot positions equal the compiled forward-kinematics-only ones
    bit for bit (the planner
    nodes use those, the in-process cycle the terms': lockstep equivalence needs the same bits); and the
    compiled projected dynamics satisfy the KKT dynamics of Pinocchio's Python constraintDynamics."""
    python = ProjectedDynamics(robot)
    compiled = ProjectedDynamics(robot, compiled=True)
    for i, (q, v, tau) in enumerate(_random_states(robot, 32, seed=8)):
        stance = STANCE_SETS[i % 16]
        expected = python.compute(q, v, stance)
        ProjectedDynamics.torque_map(expected)  # the Python path computes W on first use
        got = compiled.compute(q, v, stance)
        for name in TERM_FIELDS:
            want, have = getattr(expected, name), getattr(got, name)
            assert have.shape == want.shape, name
            if np.any(want):
                assert _relative(have, want) <= TIGHT, (i, stance, name)
            else:  # no stance foot: no contact rows, Pdot v = 0
                np.testing.assert_array_equal(have, want)
        np.testing.assert_array_equal(compiled.foot_positions(q), got.foot_positions)
        if stance.any():
            # Eq. (14) equals the KKT dynamics on the constraint manifold (J_c v = 0).
            v_c = got.projector @ v
            kkt = _pinocchio_qdd(robot, q, v_c, tau, stance)
            on_manifold = compiled.compute(q, v_c, stance)
            assert _relative(ProjectedDynamics.forward_dynamics(on_manifold, tau), kkt) <= 1e-8, (i, stance)


def test_compiled_contact_terms_reject_wrong_sizes(robot):
    compiled = ProjectedDynamics(robot, compiled=True)
    q, v, _ = _random_states(robot, 1, seed=1)[0]
    with pytest.raises(ValueError, match="sizes"):
        compiled.compute(q, v[:-1], np.ones(4, dtype=bool))
    with pytest.raises(ValueError, match="stance"):
        compiled.compute(q, v, np.ones(5, dtype=bool))


def test_compiled_linearization_equals_the_python_analytic_one(robot, compiled):
    """A and B of Eq. (18) from C++ equal AnalyticBaseLinearizer's at random states for every stance set,
    and the same linearizer gives the same result when called again (its per-stance workspaces are reused)."""
    python = AnalyticBaseLinearizer(robot)
    states = _random_states(robot, 32, seed=5)
    for i, (q, v, tau) in enumerate(states):
        stance = STANCE_SETS[i % 16]
        expected = python.linearize(q, v, stance, tau)
        got = compiled.linearize(q, v, stance, tau)
        assert _relative(got.a_matrix, expected.a_matrix) <= TIGHT, (i, stance, "A")
        assert _relative(got.b_matrix, expected.b_matrix) <= TIGHT, (i, stance, "B")
    q, v, tau = states[0]
    first = compiled.linearize(q, v, STANCE_SETS[9], tau)
    compiled.linearize(*states[1][:2], STANCE_SETS[9], states[1][2])
    again = compiled.linearize(q, v, STANCE_SETS[9], tau)
    np.testing.assert_array_equal(first.a_matrix, again.a_matrix)
    np.testing.assert_array_equal(first.b_matrix, again.b_matrix)


def test_compiled_linearization_rejects_wrong_sizes(robot, compiled):
    q, v, tau = _random_states(robot, 1, seed=1)[0]
    with pytest.raises(ValueError, match="sizes"):
        compiled.linearize(q[:-1], v, np.ones(4, dtype=bool), tau)
    with pytest.raises(ValueError, match="stance"):
        compiled.linearize(q, v, np.ones(3, dtype=bool), tau)


def test_compiled_lyapunov_solve_matches_scipy():
    rng = np.random.default_rng(2)
    for n in (2, 5, 12):
        a = rng.standard_normal((n, n)) - 3.0 * np.eye(n)
        q = rng.standard_normal((n, n))
        q = q @ q.T + np.eye(n)
        expected = scipy.linalg.solve_continuous_lyapunov(a.T, -q)
        assert _relative(native_module().solve_lyapunov(a, q), expected) <= TIGHT


@pytest.fixture(scope="module")
def trot_linearizations(robot):
    """(A, B, R) of the controller along 1 s of a closed-loop trot, every 10th cycle with a swing leg."""
    loop = LocomotionLoop(SimulationConfig(duration_s=1.0, command=VelocityCommand(0.5, 0.0, 0.0)))
    ctrl = loop.controller
    python = AnalyticBaseLinearizer(robot)
    samples = []
    for cycle in range(int(1.0 / loop.dt)):
        state = loop.state
        record = loop.step()
        if cycle % 10 or not record.reference.phase.swing_legs:
            continue
        q, v = robot.to_pinocchio(state)
        stance = record.reference.phase.stance
        tau0 = ProjectedDynamics.inverse_dynamics(ctrl.dynamics.compute(q, v, stance), np.zeros(NV))
        lin = python.linearize(q, v, stance, tau0)
        samples.append((lin.a_matrix, lin.b_matrix, ctrl.torque_weight(stance)))
    assert len(samples) >= 20
    return samples


def test_compiled_newton_kleinman_equals_the_python_iteration_and_control_lqr(trot_linearizations):
    """From the previous sample's K, the C++ iteration takes the same number of steps as lqr.newton_kleinman to
    the same K and S (1e-9), which is python-control's LQR gain."""
    q = ControllerConfig().state_weight
    checked = 0
    for (a0, b0, r0), (a1, b1, r1) in zip(trot_linearizations, trot_linearizations[1:], strict=False):
        if not np.array_equal(r0, r1):
            continue
        start = solve_lqr(a0, b0, q, r0).gain
        expected = newton_kleinman(a1, b1, q, r1, start)
        got = newton_kleinman_compiled(a1, b1, q, r1, start)
        assert got.method is RiccatiMethod.NEWTON_KLEINMAN
        assert got.iterations == expected.iterations
        assert _relative(got.gain, expected.gain) <= TIGHT
        assert _relative(got.riccati, expected.riccati) <= TIGHT
        k_control, _, _ = control.lqr(a1, b1, q, r1)
        assert _relative(got.gain, k_control) <= 1e-6
        checked += 1
    assert checked >= 5


def test_compiled_newton_kleinman_raises_as_the_python_one():
    """A non-stabilising start and a step cap reached: LqrError, as lqr.newton_kleinman (from K = 0 here A - B K
    has eigenvalues +-sqrt(2), so the first Lyapunov equation is singular: the C++ solve says so, where LAPACK's
    trsyl returns a perturbed solution and the Python iteration fails later); a non-diagonal R works."""
    a = np.array([[0.0, 1.0], [2.0, 0.0]])  # unstable
    b = np.array([[0.0], [1.0]])
    with pytest.raises(LqrError, match="did not converge|non-stabilising|Lyapunov solve failed"):
        newton_kleinman_compiled(a, b, np.eye(2), np.eye(1), np.zeros((1, 2)))
    good = solve_lqr(a, b, np.eye(2), np.eye(1)).gain
    with pytest.raises(LqrError, match="did not converge in 1 iterations"):
        newton_kleinman_compiled(a, b, np.eye(2), np.eye(1), good * 3.0, max_iterations=1)
    with pytest.raises(ValueError, match="expected"):
        newton_kleinman_compiled(a, b, np.eye(3), np.eye(1), good)
    b2 = np.array([[1.0, 0.2], [0.3, 1.0]])
    r2 = np.array([[2.0, 0.5], [0.5, 1.0]])
    care = solve_lqr(a, b2, np.eye(2), r2)
    got = newton_kleinman_compiled(a, b2, np.eye(2), r2, care.gain * 1.05)
    assert _relative(got.gain, care.gain) <= 1e-8


def test_lqr_solver_with_the_compiled_step_falls_back_to_care():
    a = np.array([[0.0, 1.0], [2.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    solver = LqrSolver(RiccatiMethod.NEWTON_KLEINMAN, newton_kleinman_compiled)
    first = solver.solve(a, b, np.eye(2), np.eye(1), key="k")
    second = solver.solve(a, b, np.eye(2), np.eye(1), key="k")
    assert (first.method, second.method) == (RiccatiMethod.CARE, RiccatiMethod.NEWTON_KLEINMAN)
    solver._last_gain["k"] = np.zeros((1, 2))
    third = solver.solve(a, b, np.eye(2), np.eye(1), key="k")
    assert third.method is RiccatiMethod.CARE and solver.fallbacks == 1


def test_controller_numerics_compiled_and_python_give_the_same_torques_and_gains(robot):
    """Both controllers fed the same states of a 1.5 s closed-loop trot (driven by the python one): every
    cycle's joint torques and K agree to 1e-9 relative."""
    loop = LocomotionLoop(SimulationConfig(duration_s=1.5, command=VelocityCommand(0.5, 0.0, 0.0),
                                           controller=replace(ControllerConfig(), numerics=Numerics.PYTHON)))
    twin = WholeBodyController(replace(loop.controller.config, numerics=Numerics.COMPILED), robot)
    assert isinstance(twin.linearizer, CompiledBaseLinearizer)
    assert isinstance(loop.controller.linearizer, AnalyticBaseLinearizer)
    worst_tau = worst_k = 0.0
    for _ in range(int(1.5 / loop.dt)):
        q, v = robot.to_pinocchio(loop.state)
        record = loop.step()
        out = twin.step(q, v, record.reference)
        worst_tau = max(worst_tau, _relative(out.joint_torque, record.output.joint_torque))
        worst_k = max(worst_k, _relative(out.gain, record.output.gain))
    assert worst_tau <= TIGHT and worst_k <= TIGHT, (worst_tau, worst_k)


def test_numerics_is_validated():
    with pytest.raises(ConfigError, match="numerics"):
        ControllerConfig(numerics="fortran")


def test_compiled_desired_acceleration_equals_the_python_one_also_at_full_stretch(robot):
    """qdd_d (base acceleration, swing impedance, stance feet held, leg Jacobian solves) from C++ equals the
    Python law at random states with random swing references, and at a knee at full stretch, where both solve
    that leg by damped least squares and count it the same."""
    from types import SimpleNamespace

    from anymal_lqr.model import LEGS

    python = WholeBodyController(replace(ControllerConfig(), numerics=Numerics.PYTHON), robot)
    compiled = WholeBodyController(ControllerConfig(), robot)
    rng = np.random.default_rng(21)
    states = _random_states(robot, 24, seed=13)
    # Per leg, the KFE angle (q index = v index + 1) of least smallest singular value of the leg's foot Jacobian,
    # searched on a grid from the standing pose.
    q_stand, v_stand = robot.to_pinocchio(robot.standing_state())
    singular_knee = {}
    for leg in LEGS:
        columns = robot.pin_leg_v_index[int(leg)]
        best = (np.inf, 0.0)
        for angle in np.linspace(-3.0, 3.0, 601):
            trial = q_stand.copy()
            trial[columns[2] + 1] = angle
            jacobian = python.dynamics.compute(trial, v_stand, STANCE_SETS[0]).foot_jacobians[int(leg)][:, columns]
            best = min(best, (np.linalg.svd(jacobian, compute_uv=False)[-1], angle))
        singular_knee[int(leg)] = best[1]
    damped_seen = 0
    for i, (q, v, _) in enumerate(states):
        if i % 3 == 0:  # put one knee where its foot Jacobian loses rank
            leg = LEGS[i % 4]
            q = q.copy()
            q[robot.pin_leg_v_index[int(leg)][2] + 1] = singular_knee[int(leg)]
        stance = STANCE_SETS[(5 * i) % 16]
        terms = python.dynamics.compute(q, v, stance)
        refs = {leg: SimpleNamespace(position=terms.foot_positions[int(leg)] + rng.uniform(-0.05, 0.05, 3),
                                     velocity=rng.uniform(-1.0, 1.0, 3), acceleration=rng.uniform(-5.0, 5.0, 3))
                for leg in LEGS if not stance[int(leg)]}
        reference = SimpleNamespace(swing_references=refs)
        base_acc = rng.uniform(-2.0, 2.0, 6)
        rotation = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        expected = python.desired_acceleration(terms, v, reference, base_acc, rotation)
        got = compiled.desired_acceleration(compiled.dynamics.compute(q, v, stance), v, reference, base_acc, rotation)
        assert compiled._damped_legs_this_cycle == python._damped_legs_this_cycle, i
        damped_seen += python._damped_legs_this_cycle
        assert _relative(got, expected) <= TIGHT, (i, stance)
    assert damped_seen >= 4 and compiled.damped_leg_jacobians == python.damped_leg_jacobians == damped_seen


@pytest.mark.parametrize(("horizon", "pacing_offset_m"), [(1, 0.0), (3, 0.0), (3, 0.08), (5, 0.08)])
def test_compiled_footstep_mpc_equals_the_python_one_solve_after_solve(horizon, pacing_offset_m):
    """``FootstepMpc(compiled=True)`` against the Python path over a sequence of warm-started solves (both carry
    their QPs' previous results): random CoM states, ZMPs, swing times, commands and support sides, with steps that
    hit the kinematic bound of Eq. (7). Plans, predicted velocities and cost agree to rounding; both report the same
    iterations and status."""
    from anymal_lqr.planning.footstep_mpc import FootstepMpc, FootstepMpcConfig

    config = FootstepMpcConfig(horizon_steps=horizon, pacing_offset_m=pacing_offset_m)
    python, compiled = FootstepMpc(config), FootstepMpc(config, compiled=True)
    rng = np.random.default_rng(horizon * 10 + int(pacing_offset_m > 0))
    bound_active = 0
    for k in range(300):
        far = k % 7 == 0  # a command far beyond what one step can reach: the bound binds
        args = (rng.normal(0, 0.03, 2), rng.normal(0, 0.4, 2), rng.normal(0, 0.05, 2),
                float(rng.uniform(0.0, config.swing_duration_s)),
                rng.normal(0, 3.0 if far else 0.5, 2), int(rng.choice([-1, 1])))
        a, b = python.solve(*args), compiled.solve(*args)
        assert b.status_ok == a.status_ok and b.iterations == a.iterations
        # Rounding only (1e-12 seen; proxsuite's wheel and our build differ in compiler flags), far below the
        # solver's 1e-9 m tolerance: the 1e-9 of the compiled path's contract.
        np.testing.assert_allclose(b.zmp_plan_xy, a.zmp_plan_xy, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.predicted_com_velocity_xy, a.predicted_com_velocity_xy, rtol=0, atol=1e-9)
        assert b.cost == pytest.approx(a.cost, rel=1e-9, abs=1e-12)
        steps = np.abs(np.diff(np.vstack([args[2], b.zmp_plan_xy]), axis=0))
        bound_active += int(np.any(steps > config.kinematic_bound_m - 1e-6))
    assert bound_active > 10  # the constrained case was exercised


def test_planner_numerics_follow_the_controller_and_agree_over_a_trot(robot):
    """The in-process cycle gives its planner the controller's numerics: compiled and Python MPCs, each fed the
    same 1.5 s trot, give the same footholds to rounding."""
    base = SimulationConfig(duration_s=1.5, command=VelocityCommand(0.5, 0.0, 0.0))
    runs = {}
    for numerics in (Numerics.COMPILED, Numerics.PYTHON):
        loop = LocomotionLoop(replace(base, controller=replace(base.controller, numerics=numerics)))
        assert loop.cycle_compute.planner.footsteps.compiled is (numerics is Numerics.COMPILED)
        footholds = []
        while loop.next_time_s() < base.duration_s - 1e-9:
            footholds.append(loop.step().reference.footholds_world.copy())
        runs[numerics] = np.array(footholds)
    np.testing.assert_allclose(runs[Numerics.COMPILED], runs[Numerics.PYTHON], rtol=0, atol=1e-9)


def test_compiled_footstep_mpc_falls_back_as_the_python_one(monkeypatch):
    """With one ProxQP iteration allowed neither solve converges: both paths report it and use the same fallback
    (the unconstrained optimum, each step clipped to the bound of Eq. (7))."""
    from anymal_lqr.planning import footstep_mpc
    from anymal_lqr.planning.footstep_mpc import FootstepMpc, FootstepMpcConfig

    monkeypatch.setattr(footstep_mpc, "QP_MAX_ITER", 1)
    config = FootstepMpcConfig(horizon_steps=3, pacing_offset_m=0.08)
    python, compiled = FootstepMpc(config), FootstepMpc(config, compiled=True)
    args = (np.zeros(2), np.array([0.3, -0.2]), np.array([0.02, 0.1]), 0.1, np.array([2.5, -1.5]), -1)
    a, b = python.solve(*args), compiled.solve(*args)
    assert not a.status_ok and not b.status_ok
    np.testing.assert_allclose(b.zmp_plan_xy, a.zmp_plan_xy, rtol=0, atol=1e-12)
    assert np.all(np.abs(np.diff(np.vstack([args[2], b.zmp_plan_xy]), axis=0)) <= config.kinematic_bound_m + 1e-12)


@pytest.mark.parametrize("objective", ["acceleration", "torque"])
def test_compiled_constraint_qp_equals_the_python_one_solve_after_solve(robot, objective):
    """``ConstraintQp(compiled=True)`` against the Python path over one sequence of warm-started problems: random
    states with 0-4 stance feet, motion torques that meet every constraint, break the cones, the normal-force bound
    or the limits (the low-friction solver's with the drives' torque-speed envelope at random joint speeds, now and
    predicted ahead), and (low friction, high f_min, low limits, the envelope) cannot be met at all, so that the
    check, the QP with its polish and the relaxed QP with the envelope rows' slack are all exercised. Torques and
    forces agree to 1e-9; flags and ratios match.

    The problems that cannot be met get fresh solvers: ProxQP warm-started from a solve that failed (iteration cap,
    infeasible) takes a path that rounding decides, and one path then converged within the cap where the other did
    not (a box-only problem, seen)."""
    from anymal_lqr.control.constraint_qp import ConstraintQp, ConstraintQpConfig

    python_dynamics = ProjectedDynamics(robot)
    rng = np.random.default_rng(11)
    ahead_s = 0.0048  # the ANYmal hardware's envelope_lookahead_s, to 2 digits
    configs = [ConstraintQpConfig(objective=objective),
               ConstraintQpConfig(friction_coefficient=0.1, max_joint_speed_radps=12.0, envelope_lookahead_s=ahead_s,
                                  objective=objective),
               ConstraintQpConfig(torque_limit_nm=12.0, min_normal_force_n=150.0, friction_coefficient=0.2,
                                  max_joint_speed_radps=12.0, envelope_lookahead_s=ahead_s, objective=objective)]
    solvers = [(ConstraintQp(c), ConstraintQp(c, compiled=True)) for c in configs]
    seen = {"unchanged": 0, "qp": 0, "relaxed": 0}
    for i, (q, v, _) in enumerate(_random_states(robot, 60, seed=5)):
        stance = STANCE_SETS[int(rng.integers(16))] if i % 3 else np.ones(4, dtype=bool)
        terms = python_dynamics.compute(q, v * 0.1, stance)
        tau_g = ProjectedDynamics.inverse_dynamics(terms, np.zeros(NV))[6:]
        tau_m = tau_g + rng.normal(0.0, [0.5, 8.0, 40.0][i % 3], 12)
        python, compiled = solvers[i % 3] if i % 3 < 2 else (ConstraintQp(configs[2]),
                                                              ConstraintQp(configs[2], compiled=True))
        joint_speed = rng.uniform(-10.0, 10.0, 12)
        a, b = python.solve(terms, tau_m, joint_speed), compiled.solve(terms, tau_m, joint_speed)
        assert (b.ok, b.active, b.relaxed) == (a.ok, a.active, a.relaxed), i
        np.testing.assert_allclose(b.joint_torque, a.joint_torque, rtol=0, atol=TIGHT, err_msg=str(i))
        np.testing.assert_allclose(b.contact_forces, a.contact_forces, rtol=0, atol=TIGHT * 100, err_msg=str(i))
        assert b.max_friction_ratio == pytest.approx(a.max_friction_ratio, rel=1e-9, abs=1e-12), i
        seen["relaxed" if a.relaxed else "qp" if a.active else "unchanged"] += 1
    assert min(seen.values()) >= 3, seen


@pytest.mark.parametrize("kind", ["robust", "paper"])
def test_compiled_references_equal_the_python_ones_over_a_turning_trot(robot, kind):
    """``ReferenceGenerator(compiled=True)`` fed, cycle after cycle, the plans, states and feet of a 2 s closed-loop
    trot that turns (driven by the Python generator): X_d, the feed-forward acceleration and every swing reference
    agree to 1e-9, through lift-offs, late retargets (robust planner) and touchdowns."""
    from anymal_lqr.planning.planner import PlannerConfig, ReferenceGenerator

    base = SimulationConfig(duration_s=2.0, command=VelocityCommand(0.4, 0.1, 0.4),
                            planner=PlannerConfig(kind=kind))
    loop = LocomotionLoop(replace(base, controller=replace(base.controller, numerics=Numerics.PYTHON)))
    python = loop.cycle_compute.planner.references
    assert not python.compiled
    twin = ReferenceGenerator(python.config, robot, compiled=True)
    worst, swings = 0.0, 0
    original = python.update

    def both(plan, q, v, feet, elapsed_s=None):
        nonlocal worst, swings
        expected = original(plan, q, v, feet, elapsed_s)
        got = twin.update(plan, q, v, feet, elapsed_s)
        assert got.swing_references.keys() == expected.swing_references.keys()
        for leg, ref in expected.swing_references.items():
            for field in ("position", "velocity", "acceleration"):
                worst = max(worst, float(np.abs(getattr(got.swing_references[leg], field) - getattr(ref, field)).max()))
        swings += len(expected.swing_references)
        worst = max(worst, float(np.abs(got.base_state_desired - expected.base_state_desired).max()),
                    float(np.abs(got.base_acceleration_desired - expected.base_acceleration_desired).max()))
        return expected

    python.update = both
    while loop.next_time_s() < base.duration_s - 1e-9:
        loop.step()
    assert swings > 500
    assert worst <= TIGHT, worst


@pytest.mark.parametrize("kind", ["robust", "paper"])
def test_compiled_footstep_plan_equals_the_python_one_through_pushes_turns_and_gait_switches(robot, kind):
    """``FootstepPlanner(compiled=True)`` (its walking plan in ``FootstepPlanCore``) fed, cycle after cycle, the
    times, states, feet and commands of a 5.5 s closed-loop run driven by the Python planner: a turning trot, two
    lateral kicks of the measured velocity (step timing searches, robust planner), a switch to pace (its narrowing
    trot steps, then pacing) and back (the widening steps), and one non-finite state (the MPC's fallback). Footholds,
    ZMP plans,
    the MPC's solution, the failures, the gait clock and the velocity integral agree to 1e-9 every cycle."""
    from anymal_lqr.params import load_parameter_file, locomotion_parameters
    from anymal_lqr.planning.gait import GaitName
    from anymal_lqr.planning.planner import FootstepPlanner, PlannerConfig

    base = SimulationConfig(duration_s=5.5, command=VelocityCommand(0.4, 0.1, 0.3), planner=PlannerConfig(kind=kind))
    loop = LocomotionLoop(replace(base, controller=replace(base.controller, numerics=Numerics.PYTHON)))
    python = loop.cycle_compute.planner.footsteps
    pace = replace(locomotion_parameters(load_parameter_file(None), GaitName.PACE).planner, kind=kind)
    python.configure_gait(pace)
    twin = FootstepPlanner(python.config, robot, {GaitName.PACE: pace}, compiled=True)
    assert not python.compiled and twin.compiled
    original = python.plan
    seen = {"walking": 0, "advanced": 0, "failed": 0, "transition": 0, "pacing": 0, "twin_in_python": 0}
    twin_python_path = twin._walking_plan

    def counted(*args):
        seen["twin_in_python"] += 1
        return twin_python_path(*args)

    twin._walking_plan = counted

    def both(time_s, q, v, feet, command):
        v = v.copy()
        if 1.2 <= time_s < 1.23 or 5.0 <= time_s < 5.03:
            v[1] += 1.0 if time_s < 2.0 else -1.0  # a kick, as the state shows it
        if abs(time_s - 2.0) < 1e-9:
            v[0] = np.nan
        twin.phase(time_s)
        advance = python.gait_clock_advance_s
        expected = original(time_s, q, v, feet, command)
        got = twin.plan(time_s, q, v, feet, command)
        np.testing.assert_allclose(got.footholds_world, expected.footholds_world, rtol=0, atol=TIGHT)
        np.testing.assert_allclose(got.zmp_plan_world, expected.zmp_plan_world, rtol=0, atol=TIGHT)
        np.testing.assert_allclose(got.current_zmp_world, expected.current_zmp_world, rtol=0, atol=TIGHT)
        assert got.ground_height_m == pytest.approx(expected.ground_height_m, abs=TIGHT)
        assert got.mpc_failed == expected.mpc_failed and twin.mpc_failures == python.mpc_failures
        assert (got.mpc is None) == (expected.mpc is None)
        if expected.mpc is not None:
            seen["walking"] += 1
            assert (got.mpc.status_ok, got.mpc.iterations) == (expected.mpc.status_ok, expected.mpc.iterations)
            np.testing.assert_allclose(got.mpc.zmp_plan_xy, expected.mpc.zmp_plan_xy, rtol=0, atol=TIGHT)
            np.testing.assert_allclose(got.mpc.predicted_com_velocity_xy, expected.mpc.predicted_com_velocity_xy,
                                       rtol=0, atol=TIGHT)
            assert got.mpc.cost == pytest.approx(expected.mpc.cost, rel=TIGHT, abs=1e-12, nan_ok=True)
        assert twin.gait_clock_advance_s == pytest.approx(python.gait_clock_advance_s, abs=TIGHT)
        np.testing.assert_allclose(twin.velocity_integral.bias_mps, python.velocity_integral.bias_mps, rtol=0,
                                   atol=TIGHT)
        assert twin.velocity_integral._step_index == python.velocity_integral._step_index
        assert twin.velocity_integral._time_s == pytest.approx(python.velocity_integral._time_s, abs=TIGHT)
        seen["advanced"] += int(python.gait_clock_advance_s > advance)
        seen["failed"] += int(expected.mpc_failed)
        seen["transition"] += int(expected.phase.transition_fraction is not None)
        seen["pacing"] += int(python.active_gait is GaitName.PACE and expected.phase.transition_fraction is None
                              and expected.mpc is not None)
        return expected

    python.plan = both
    while loop.next_time_s() < base.duration_s - 1e-9:
        t = loop.next_time_s()
        if abs(t - 1.5) < 1e-9:
            python.request_gait(GaitName.PACE)
            twin.request_gait(GaitName.PACE)
        if abs(t - 4.6) < 1e-9:
            python.request_gait(GaitName.TROT)
            twin.request_gait(GaitName.TROT)
        loop.step()
    assert seen["walking"] > 1000 and seen["failed"] >= 1 and seen["transition"] > 100 and seen["pacing"] > 100, seen
    assert seen["twin_in_python"] == 1, seen  # the non-finite state alone: every other plan was the C++ one
    assert twin.active_gait is python.active_gait
    if kind == "robust":
        assert seen["advanced"] > 0 and np.any(python.velocity_integral.bias_mps != 0.0), seen
