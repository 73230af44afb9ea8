"""CI-sized closed loops: the whole stack (MPC, references, LQR, QP) driving ANYmal B in MuJoCo.

The oracle is the physics: MuJoCo's base state, not anything the controller reports about itself.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from anymal_lqr.constraint_qp import ConstraintQpConfig
from anymal_lqr.controller import ControllerConfig
from anymal_lqr.gait import GaitConfig
from anymal_lqr.model import TORQUE_LIMIT_NM
from anymal_lqr.params import load_parameter_file, locomotion_parameters
from anymal_lqr.planner import PlannerConfig, VelocityCommand
from anymal_lqr.simulation import LocomotionLoop, SimulationConfig, run_simulation

pytestmark = pytest.mark.slow


def _trot(duration_s: float, vx: float = 0.0, **kwargs) -> SimulationConfig:
    return SimulationConfig(duration_s=duration_s, command=VelocityCommand(vx, 0.0, 0.0), **kwargs)


def test_trot_in_place_5s_does_not_fall() -> None:
    """Trotting in place for 5 s keeps the base up and level, within torque and friction limits."""
    torques: list[float] = []
    report = run_simulation(_trot(5.0), on_cycle=lambda r: torques.append(float(np.max(np.abs(r.output.joint_torque)))))
    assert not report.fell
    assert report.sim_time_s == pytest.approx(5.0)
    assert report.min_base_height_m > 0.35
    assert abs(report.mean_vx) < 0.05 and abs(report.mean_vy) < 0.05
    assert max(torques) <= TORQUE_LIMIT_NM
    assert report.max_friction_ratio <= 1.0
    assert report.max_stance_slip_m < 0.02
    assert report.qp_failures == 0 and report.lqr_failures == 0


def test_trot_forward_tracks_0_4_mps() -> None:
    """Trotting at 0.4 m/s: MuJoCo's mean base velocity (second half of 6 s) is within 0.1 of it."""
    report = run_simulation(_trot(6.0, vx=0.4))
    assert not report.fell
    assert abs(report.mean_vx - 0.4) <= 0.1
    assert abs(report.mean_vy) <= 0.1


def test_gain_matrix_shape_and_selection_rows_while_trotting() -> None:
    """During a trot K is 18x12 with its first 6 rows zero (selection matrix S, paper Fig. 8), and it
    changes from cycle to cycle (re-linearised every cycle), more between the two support phases."""
    loop = LocomotionLoop(_trot(1.2))
    gains = []
    for _ in range(int(1.2 / loop.dt)):
        record = loop.step()
        if record.reference.phase.swing_legs:
            gains.append((record.reference.phase.support_sign, record.output.gain.copy()))
    assert gains
    for _, k in gains:
        assert k.shape == (18, 12)
        assert np.all(k[:6] == 0.0)
        assert np.abs(k[6:]).max() > 1.0
    successive = np.abs(gains[1][1] - gains[0][1]).max()
    assert successive > 0.0
    phase_a = next(k for s, k in gains if s == 1)
    phase_b = next(k for s, k in gains if s == -1)
    assert np.abs(phase_a - phase_b).max() > successive


def test_runs_are_deterministic_for_a_seed() -> None:
    """Two runs with the same seed give bitwise identical states; another seed differs."""

    def trajectory(seed: int) -> np.ndarray:
        loop = LocomotionLoop(replace(_trot(0.8), seed=seed))
        out = []
        for _ in range(int(0.8 / loop.dt)):
            record = loop.step()
            out.append(np.r_[loop.state.base_position_world, record.output.joint_torque])
        return np.array(out)

    a, b, c = trajectory(3), trajectory(3), trajectory(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_infeasible_constraint_qp_gives_safe_counted_commands() -> None:
    """With an unsatisfiable minimum normal force every QP fails: the fallback torques are finite and
    within limits, and the failures are counted in the report."""
    controller = ControllerConfig(qp=ConstraintQpConfig(min_normal_force_n=5000.0))
    torques: list[np.ndarray] = []
    report = run_simulation(
        _trot(0.3, controller=controller), on_cycle=lambda r: torques.append(r.output.joint_torque.copy())
    )
    assert report.qp_failures == report.cycles > 0
    stacked = np.array(torques)
    assert np.all(np.isfinite(stacked))
    assert np.max(np.abs(stacked)) <= TORQUE_LIMIT_NM


def test_impedance_baseline_trots_in_place() -> None:
    """The diagonal-impedance baseline shares the pipeline and trots in place for 3 s."""
    report = run_simulation(_trot(3.0, controller=ControllerConfig(kind="impedance")))
    assert not report.fell
    assert report.max_abs_torque_nm <= TORQUE_LIMIT_NM


def test_pace_from_parameter_file_does_not_fall() -> None:
    """Pacing with the parameter file's pace settings (after the trot transition) stays up for 4.5 s."""
    params = locomotion_parameters(load_parameter_file(), "pace")
    assert params.planner.mpc.pacing_offset_m > 0.0
    config = SimulationConfig(duration_s=4.5, planner=params.planner, controller=params.controller,
                              emulator=params.emulator)
    gait_start = params.planner.gait.start_delay_s + params.planner.gait.transition_steps * params.planner.gait.swing_duration_s
    assert gait_start < 4.0
    paced: list[bool] = []

    def check(record) -> None:
        legs = set(record.reference.phase.swing_legs)
        if record.time_s > gait_start + 0.01 and legs:
            paced.append(all(leg.is_left == next(iter(legs)).is_left for leg in legs))

    report = run_simulation(config, on_cycle=check)
    assert not report.fell
    assert paced and all(paced)


def test_push_is_rejected_when_walking() -> None:
    """A 0.1 s, 150 N lateral push while trotting in place is absorbed: the robot does not fall and its
    lateral velocity returns near zero by the end (MuJoCo's state)."""
    from anymal_lqr.simulation import Push

    config = replace(_trot(4.0), pushes=(Push(2.0, (0.0, 150.0, 0.0), 0.1),))
    lateral: list[tuple[float, float]] = []
    report = run_simulation(config, on_cycle=lambda r: lateral.append((r.time_s, r.state.base_linear_velocity_world[1])))
    assert not report.fell
    times, vy = np.array(lateral).T
    assert np.max(np.abs(vy[(times > 2.0) & (times < 2.4)])) > 0.3  # the push really happened
    assert abs(np.mean(vy[times > 3.4])) < 0.1


def test_stand_gait_holds_still() -> None:
    """Standing: no leg swings and the base barely moves."""
    params = PlannerConfig(gait=GaitConfig(gait="stand"))
    report = run_simulation(SimulationConfig(duration_s=1.0, planner=params))
    assert not report.fell
    assert math.isnan(report.mpc_solve_us.median)  # no MPC while standing
    assert abs(report.mean_vx) < 0.01 and abs(report.mean_vy) < 0.01
