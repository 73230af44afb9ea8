"""The fast path (analytic KKT derivatives, warm-started Newton-Kleinman) against the paper's
reference path (central differences at 1e-5, a fresh CARE), at sampled trot states and in closed loop.

The oracles are the reference implementations and SciPy: the fast path must reproduce them, not
approximate them (K to 1e-6 relative, closed-loop base trajectories to 1e-6 m over 2 s).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg
from test_base_linearization import _points

from anymal_lqr.control.base_linearization import AnalyticBaseLinearizer, BaseDynamics
from anymal_lqr.control.controller import ControllerConfig
from anymal_lqr.control.lqr import (
    LqrError,
    LqrSolver,
    RiccatiMethod,
    newton_kleinman,
    solve_lqr,
    solve_lyapunov,
)
from anymal_lqr.model import NV
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.projected_dynamics import ProjectedDynamics
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig

RELATIVE = 1e-6


def _assert_relative(actual, expected, tol, msg=""):
    scale = np.abs(expected).max()
    assert scale > 0.0, msg
    err = np.abs(actual - expected).max() / scale
    assert err <= tol, f"{msg}: relative error {err:.3g} > {tol}"


def test_analytic_linearization_matches_finite_differences(robot):
    """A and B from Pinocchio's constraint-dynamics derivatives equal the paper's central differences."""
    fd = BaseDynamics(ProjectedDynamics(robot))
    analytic = AnalyticBaseLinearizer(robot)
    for name, q, v, stance, tau0 in _points(robot):
        ref = fd.linearize(q, v, stance, tau0)
        fast = analytic.linearize(q, v, stance, tau0)
        _assert_relative(fast.a_matrix, ref.a_matrix, RELATIVE, f"A at {name}")
        _assert_relative(fast.b_matrix, ref.b_matrix, RELATIVE, f"B at {name}")
        np.testing.assert_array_equal(fast.a_matrix[:, 0:3], 0.0)  # base position does not enter f


def test_analytic_linearization_without_stance_feet_matches_finite_differences(robot):
    """With no stance foot the constrained dynamics is ABA; both linearisations still agree."""
    name, q, v, _, _ = _points(robot)[2]
    flight = np.zeros(4, dtype=bool)
    tau0 = np.r_[np.zeros(6), np.linspace(-5.0, 5.0, 12)]
    ref = BaseDynamics(ProjectedDynamics(robot)).linearize(q, v, flight, tau0)
    fast = AnalyticBaseLinearizer(robot).linearize(q, v, flight, tau0)
    _assert_relative(fast.a_matrix, ref.a_matrix, RELATIVE, "A in flight")
    _assert_relative(fast.b_matrix, ref.b_matrix, RELATIVE, "B in flight")


def test_lyapunov_solver_matches_scipy():
    """solve_lyapunov (LAPACK gees + trsyl) equals scipy.linalg.solve_continuous_lyapunov."""
    rng = np.random.default_rng(3)
    a = rng.standard_normal((12, 12)) - 6.0 * np.eye(12)
    m = rng.standard_normal((12, 12))
    q = m @ m.T + np.eye(12)
    s = solve_lyapunov(a, q)
    np.testing.assert_allclose(a.T @ s + s @ a + q, 0.0, atol=1e-10 * np.abs(q).max())
    _assert_relative(s, scipy.linalg.solve_continuous_lyapunov(a.T, -q), 1e-10, "S")


@pytest.fixture(scope="module")
def trot_samples(robot):
    """(A_fd, B_fd, Q, R, K_fast, A_fast, B_fast) at every 20th cycle of 2 s of trotting at 0.5 m/s.

    The loop runs the fast path (its Newton-Kleinman is warm-started by the trajectory itself); the
    reference linearisation is recomputed here at the same (q, v, tau0).
    """
    loop = LocomotionLoop(SimulationConfig(duration_s=2.0, command=VelocityCommand(0.5, 0.0, 0.0)), robot)
    fd = BaseDynamics(ProjectedDynamics(robot))
    ctrl = loop.controller
    samples = []
    for cycle in range(int(2.0 / loop.dt)):
        state = loop.state
        record = loop.step()
        if cycle % 20 or not record.reference.phase.swing_legs and cycle < 200:
            continue
        q, v = robot.to_pinocchio(state)
        stance = record.reference.phase.stance
        terms = ctrl.dynamics.compute(q, v, stance)
        tau0 = ProjectedDynamics.inverse_dynamics(terms, np.zeros(NV))
        ref = fd.linearize(q, v, stance, tau0, terms)
        fast = ctrl.linearizer.linearize(q, v, stance, tau0, terms)
        k_fast = record.output.gain[np.argsort(ctrl._canonical_rows)]  # back to Pinocchio row order
        samples.append((ref, fast, ctrl.torque_weight(stance), k_fast))
    assert len(samples) >= 30
    return samples


def test_fast_gain_matches_reference_gain_along_a_trot(trot_samples):
    """At sampled trot states the controller's K (fast path) equals CARE on the central-difference
    linearisation to 1e-6 relative, and so do the fast A and B."""
    q = ControllerConfig().state_weight
    for i, (ref, fast, r, k_fast) in enumerate(trot_samples):
        _assert_relative(fast.a_matrix, ref.a_matrix, RELATIVE, f"A sample {i}")
        _assert_relative(fast.b_matrix, ref.b_matrix, RELATIVE, f"B sample {i}")
        k_ref = solve_lqr(ref.a_matrix, ref.b_matrix, q, r).gain
        _assert_relative(k_fast, k_ref, RELATIVE, f"K sample {i}")


def test_newton_kleinman_from_a_neighbouring_gain_matches_care(trot_samples):
    """Started from the previous sample's K (same stance set), Newton-Kleinman converges to CARE's K."""
    q = ControllerConfig().state_weight
    checked = 0
    for (ref0, _, r0, _), (ref1, _, r1, _) in zip(trot_samples, trot_samples[1:], strict=False):
        if not np.array_equal(r0, r1):
            continue
        k0 = solve_lqr(ref0.a_matrix, ref0.b_matrix, q, r0).gain
        nk = newton_kleinman(ref1.a_matrix, ref1.b_matrix, q, r1, k0)
        care = solve_lqr(ref1.a_matrix, ref1.b_matrix, q, r1)
        assert nk.method is RiccatiMethod.NEWTON_KLEINMAN and nk.iterations >= 1
        _assert_relative(nk.gain, care.gain, RELATIVE, "K")
        _assert_relative(nk.riccati, care.riccati, RELATIVE, "S")
        checked += 1
    assert checked >= 5


def test_newton_kleinman_rejects_a_non_stabilising_start():
    """From K = 0 on an unstable plant Newton-Kleinman diverges or ends at a non-stabilising solution: LqrError."""
    a = np.array([[0.0, 1.0], [2.0, 0.0]])  # unstable
    b = np.array([[0.0], [1.0]])
    with pytest.raises(LqrError, match="did not converge|non-stabilising"):
        newton_kleinman(a, b, np.eye(2), np.eye(1), np.zeros((1, 2)))


def test_solver_falls_back_to_care_and_counts_it():
    """LqrSolver: the first call of a key uses CARE; a bad warm start falls back to CARE and is counted."""
    a = np.array([[0.0, 1.0], [2.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    q, r = np.eye(2), np.eye(1)
    solver = LqrSolver(RiccatiMethod.NEWTON_KLEINMAN)
    first = solver.solve(a, b, q, r, key="k")
    assert first.method is RiccatiMethod.CARE and solver.fallbacks == 0
    second = solver.solve(a, b, q, r, key="k")
    assert second.method is RiccatiMethod.NEWTON_KLEINMAN
    np.testing.assert_allclose(second.gain, first.gain, rtol=1e-9)
    solver._last_gain["k"] = np.zeros((1, 2))  # a start that does not stabilise
    third = solver.solve(a, b, q, r, key="k")
    assert third.method is RiccatiMethod.CARE and solver.fallbacks == 1
    np.testing.assert_allclose(third.gain, first.gain, rtol=1e-12)


@pytest.mark.slow
def test_closed_loop_fast_and_reference_paths_agree_over_2s(robot):
    """Two 2 s trots at 0.5 m/s, one per path: MuJoCo's base positions stay within 1e-6 m."""
    base = SimulationConfig(duration_s=2.0, command=VelocityCommand(0.5, 0.0, 0.0))
    fast_cfg = base
    ref_cfg = replace(base, controller=base.controller.reference_path())
    assert ref_cfg.controller.is_reference_path and not fast_cfg.controller.is_reference_path
    loops = [LocomotionLoop(cfg, robot) for cfg in (fast_cfg, ref_cfg)]
    worst = 0.0
    travelled = 0.0
    for _ in range(int(2.0 / loops[0].dt)):
        states = [loop.step().state for loop in loops]
        worst = max(worst, float(np.abs(states[0].base_position_world - states[1].base_position_world).max()))
        travelled = float(states[0].base_position_world[0])
    assert travelled > 0.3  # it walked
    assert worst <= 1e-6, f"base positions differ by {worst:.3g} m"


@pytest.mark.slow
def test_bench_cli_reports_both_paths_and_their_agreement(tmp_path):
    """`anymal-lqr bench` (short) writes JSON with every stage for both paths, ratios, and a gain
    difference between the paths below 1e-6 (speed is the benchmark's business, not the test's)."""
    import json

    from anymal_lqr.cli import main
    from anymal_lqr.control.cycle import STAGE_NAMES

    out = tmp_path / "bench.json"
    assert main(["bench", "--duration", "1.5", "--warmup", "0.8", "--quiet", "--output", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["scenario"]["timed_cycles"] == 280
    for path in ("reference", "fast"):
        assert set(report["stages_us"][path]) == set(STAGE_NAMES)
        for stage in STAGE_NAMES:
            p = report["stages_us"][path][stage]
            assert 0.0 <= p["median"] <= p["p99"] <= p["max"], (path, stage, p)
    assert report["equality"]["max_gain_relative_difference"] <= RELATIVE
    assert report["equality"]["max_joint_torque_difference_nm"] <= 1e-4
    assert set(report["targets"]) and all(isinstance(v, bool) for v in report["targets"].values())
    estimator = report["estimator"]  # the Python filter against the compiled one, on the same measurements
    for numerics in ("python", "compiled"):
        p = estimator["update_us"][numerics]
        assert 0.0 < p["median"] <= p["p99"] <= p["max"], (numerics, p)
    assert estimator["max_relative_difference"] <= 1e-9
    for when in ("before", "after"):  # the machine yardstick beside the run
        speed = report["machine_speed"][when]
        assert set(speed) == {"python_loop_us", "schur_12x12_us"}
        assert all(math.isfinite(v) and v > 0.0 for v in speed.values()), speed


def test_bench_rejects_a_reference_path_config():
    """The benchmark times the fast path against the reference; configuring the reference twice is an error."""
    from anymal_lqr.errors import ConfigError
    from anymal_lqr.experiments.bench import BenchConfig

    sim = SimulationConfig(duration_s=2.0)
    with pytest.raises(ConfigError, match="fast path"):
        BenchConfig(replace(sim, controller=sim.controller.reference_path()))
    with pytest.raises(ConfigError, match="warmup_s"):
        BenchConfig(sim, warmup_s=2.0)
