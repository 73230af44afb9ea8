"""State estimation and the emulated hardware (issue 17), against oracles the code did not produce:
batch least squares for the Kalman filter, the emulator's ground truth for the estimator, the closed-form
first-order step response for the actuators, sample statistics for the sensor noise."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest
from spinning import realtime_probe, spin_until

from anymal_lqr.errors import ConfigError
from anymal_lqr.estimation.kalman import LinearKalmanFilter
from anymal_lqr.estimation.measurements import ImuReading, JointReading
from anymal_lqr.estimation.state_estimator import EstimatorConfig, EstimatorInput, StateEstimator
from anymal_lqr.model import NUM_JOINTS, RobotModel
from anymal_lqr.params import load_parameter_file, locomotion_parameters, with_hardware
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.sim.emulator import EmulatorConfig, Measurement, MujocoEmulator
from anymal_lqr.sim.hardware import ActuatorModel, HardwareConfig, SensorModel
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig, run_simulation

DT = 0.0025


# ----------------------------------------------------------------------------- the filter against batch LS
def test_kalman_filter_equals_the_batch_least_squares_marginal() -> None:
    """For a linear Gaussian model the filtered mean and covariance of x_K are the marginal of the MAP
    solution over x_0..x_K of the stacked problem (prior, dynamics and measurement residuals)."""
    rng = np.random.default_rng(3)
    n, m, steps = 4, 2, 12
    f = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    u = rng.normal(size=(steps, n))
    q = np.diag(rng.uniform(0.01, 0.1, n))
    h = rng.normal(size=(m, n))
    r = np.diag(rng.uniform(0.05, 0.2, m))
    x0 = rng.normal(size=n)
    p0 = np.diag(rng.uniform(0.5, 1.0, n))
    ys = rng.normal(size=(steps, m))

    kf = LinearKalmanFilter(x0, p0)
    for k in range(steps):
        kf.predict(f, u[k], q)
        kf.update(h, ys[k], r)

    # Batch: unknowns X = [x_0, ..., x_K]; information form A^T W A X = A^T W b.
    size = n * (steps + 1)
    rows, rhs, weights = [], [], []

    def block(k: int) -> slice:
        return slice(n * k, n * (k + 1))

    a = np.zeros((n, size))
    a[:, block(0)] = np.eye(n)
    rows.append(a)
    rhs.append(x0)
    weights.append(np.linalg.inv(p0))
    for k in range(steps):
        a = np.zeros((n, size))
        a[:, block(k + 1)] = np.eye(n)
        a[:, block(k)] = -f
        rows.append(a)
        rhs.append(u[k])
        weights.append(np.linalg.inv(q))
        a = np.zeros((m, size))
        a[:, block(k + 1)] = h
        rows.append(a)
        rhs.append(ys[k])
        weights.append(np.linalg.inv(r))
    info = sum(a.T @ w @ a for a, w in zip(rows, weights, strict=True))
    vector = sum(a.T @ w @ b for a, w, b in zip(rows, weights, rhs, strict=True))
    mean = np.linalg.solve(info, vector)
    covariance = np.linalg.inv(info)
    np.testing.assert_allclose(kf.x, mean[block(steps)], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(kf.p, covariance[block(steps), block(steps)], rtol=1e-8, atol=1e-11)


# ----------------------------------------------------------------------------- the estimator in the loop
def _config(duration_s: float, hardware: str = "anymal", vx: float = 0.5, **kw: object) -> SimulationConfig:
    params = with_hardware(locomotion_parameters(load_parameter_file()), hardware)
    return SimulationConfig(duration_s=duration_s, command=VelocityCommand(vx, 0.0, 0.0), planner=params.planner,
                            controller=params.controller, emulator=params.emulator, estimator=params.estimator,
                            state_source="estimator", **kw)


def test_estimator_on_emulated_anymal_hardware_tracks_the_ground_truth() -> None:
    """Walking on its own estimate with ANYmal's sensors and actuators: issue 17's accuracy targets."""
    report = run_simulation(_config(8.0))
    est = report.estimation
    assert not report.fell and est is not None and est.samples == report.cycles
    assert est.velocity_rms_mps <= 0.05
    assert est.roll_pitch_max_deg <= 1.0
    assert est.height_max_error_m <= 0.02
    assert est.drift_fraction is not None and est.drift_fraction <= 0.03
    assert abs(report.mean_vx - 0.5) <= 0.05
    assert report.max_abs_torque_nm <= 40.0 + 1e-9


TrotCycle = tuple[LocomotionLoop, float, Measurement, np.ndarray]


def _ground_truth_trot(seconds: float, robot: RobotModel) -> Iterator[TrotCycle]:
    """Each cycle of a trot controlled on the exact state, with ANYmal's emulated sensors: the loop (its state the
    cycle's ground truth), the cycle's time, the sensors' measurement and the previous cycle's stance set. The loop
    steps once the consumer has taken them, so side estimators fed from it never act on the robot."""
    loop = LocomotionLoop(replace(_config(seconds), state_source="ground_truth"), robot)
    stance = np.ones(4, dtype=bool)
    for _ in range(int(seconds / DT)):
        t = loop.next_time_s()
        yield loop, t, loop.emulator.measure(), stance
        result = loop.cycle_compute.run(t, loop.state, loop.command)
        loop.apply(t, result)
        stance = result.reference.phase.stance


def _side_estimator(stance_override: np.ndarray | None, gate_chi2: float, seconds: float) -> float:
    """Velocity RMS error of a second estimator fed from a ground-truth trot, told ``stance_override``."""
    robot = RobotModel()
    est = StateEstimator(EstimatorConfig(contact_gate_chi2=gate_chi2), robot, DT)
    errors = []
    for loop, t, m, stance in _ground_truth_trot(seconds, robot):
        out = est.update(EstimatorInput(t, m.imu, m.joints, stance if stance_override is None else stance_override))
        errors.append(out.state.base_linear_velocity_world - loop.state.base_linear_velocity_world)
    return float(np.sqrt(np.mean(np.sum(np.array(errors) ** 2, axis=1))))


def test_a_foot_wrongly_marked_in_contact_is_gated_out() -> None:
    """Every foot claimed in stance while trotting: the swing feet's velocities must be rejected by the
    chi-squared gate; without the gate the estimate is corrupted."""
    wrong = np.ones(4, dtype=bool)
    gated = _side_estimator(wrong, EstimatorConfig().contact_gate_chi2, 3.0)
    ungated = _side_estimator(wrong, 1e12, 3.0)
    scheduled = _side_estimator(None, EstimatorConfig().contact_gate_chi2, 3.0)
    assert ungated > 2.0 * gated, (gated, ungated)
    assert gated <= 2.0 * scheduled + 0.02, (gated, scheduled)


def test_skipped_inputs_still_advance_the_position_by_the_time_that_passed() -> None:
    """The realtime estimator node skips the states it falls behind on. Two estimators on one ground-truth trot's
    emulated ANYmal sensors, one fed every cycle, one missing a third of them (seeded): against MuJoCo's base, the
    second's forward position must drift no more than the first's, plus 1 cm (a skipped cycle's v dt was lost:
    0.50 m in these 4 s)."""
    robot = RobotModel()
    every, skipping = (StateEstimator(EstimatorConfig(), robot, DT) for _ in range(2))
    rng = np.random.default_rng(3)
    errors: dict[StateEstimator, list[float]] = {every: [], skipping: []}
    skipped = 0
    for k, (loop, t, m, stance) in enumerate(_ground_truth_trot(4.0, robot)):
        fed = [every] if k > 40 and rng.random() < 1.0 / 3.0 else [every, skipping]
        skipped += len(fed) == 1
        for est in fed:
            out = est.update(EstimatorInput(t, m.imu, m.joints, stance))
            errors[est].append(out.state.base_position_world[0] - loop.state.base_position_world[0])
    drift = {est: abs(e[-1] - e[40]) for est, e in errors.items()}
    assert skipped > 400
    assert drift[skipping] <= drift[every] + 0.01, (drift[every], drift[skipping], skipped)


@pytest.mark.parametrize("claimed", ["scheduled", "every foot"])
def test_compiled_filter_cycle_equals_the_python_one(claimed: str) -> None:
    """numerics: compiled (anymal_lqr._native.KalmanCycle) against its oracle, the Python filter, fed the same
    emulated ANYmal sensors of a ground-truth trot: every cycle's mean and covariance to 1e-9 relative, the
    same trusted feet and gate rejections. "every foot" claims the swing feet in contact, so the gate rejects."""
    robot = RobotModel()
    estimators = {n: StateEstimator(EstimatorConfig(numerics=n), robot, DT) for n in ("compiled", "python")}
    worst = 0.0
    for _loop, t, m, stance in _ground_truth_trot(2.0, robot):
        told = stance if claimed == "scheduled" else np.ones(4, dtype=bool)
        out = {n: e.update(EstimatorInput(t, m.imu, m.joints, told)) for n, e in estimators.items()}
        np.testing.assert_array_equal(out["compiled"].trusted_feet, out["python"].trusted_feet)
        fast, oracle = estimators["compiled"].filter, estimators["python"].filter
        assert fast is not None and oracle is not None
        for a, b in ((fast.x, oracle.x), (fast.p, oracle.p)):
            worst = max(worst, float(np.abs(a - b).max() / np.abs(b).max()))
    assert worst <= 1e-9, worst
    rejected = {n: e.rejected_contacts for n, e in estimators.items()}
    assert rejected["compiled"] == rejected["python"]
    if claimed == "every foot":
        assert rejected["python"] > 0  # the gate's branch was taken


# ----------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel()


def _standing_input(robot: RobotModel, t: float) -> EstimatorInput:
    state = robot.standing_state()
    imu = ImuReading(state.base_quaternion_xyzw, np.zeros(3), np.array([0.0, 0.0, 9.81]))
    return EstimatorInput(t, imu, JointReading(state.joint_position, np.zeros(NUM_JOINTS)), np.ones(4, dtype=bool))


@pytest.mark.parametrize("kind,corrupt", [
    ("non_finite", lambda i: replace(i, imu=replace(i.imu, angular_velocity_body=np.array([np.nan, 0.0, 0.0])))),
    ("shape", lambda i: replace(i, joints=JointReading(i.joints.position_rad[:11], i.joints.velocity_radps))),
    ("quaternion", lambda i: replace(i, imu=replace(i.imu, orientation_xyzw=np.array([0.0, 0.0, 0.0, 1.2])))),
    ("stale", lambda i: replace(i, stamp_s=i.stamp_s - 2 * DT)),
    ("stale_imu", lambda i: replace(i, imu_stamp_s=i.stamp_s - 0.05)),
    ("jump", lambda i: replace(i, joints=JointReading(i.joints.position_rad + 0.5, i.joints.velocity_radps))),
])
def test_bad_input_is_counted_and_the_last_good_estimate_held(robot: RobotModel, kind: str, corrupt) -> None:
    est = StateEstimator(EstimatorConfig(), robot, DT)
    good = None
    for k in range(5):
        good = est.update(_standing_input(robot, k * DT))
    bad = corrupt(_standing_input(robot, 5 * DT))
    out = est.update(bad)
    assert out.held and out.rejection is not None and out.rejection.kind == kind
    assert est.input_rejections[kind] == 1
    np.testing.assert_array_equal(out.state.base_position_world, good.state.base_position_world)
    np.testing.assert_array_equal(out.state.base_linear_velocity_world, good.state.base_linear_velocity_world)
    after = est.update(_standing_input(robot, 6 * DT))  # good input is used again
    assert not after.held


def test_estimator_parameters_are_validated_by_name() -> None:
    with pytest.raises(ConfigError, match="estimator.kinematic_velocity_noise_mps"):
        EstimatorConfig(kinematic_velocity_noise_mps=-1.0)
    with pytest.raises(ConfigError, match="estimator.contact_gate_chi2"):
        EstimatorConfig(contact_gate_chi2=float("nan"))
    with pytest.raises(ConfigError, match="numerics"):
        EstimatorConfig(numerics="fortran")
    with pytest.raises(ConfigError, match="hardware.actuator_bandwidth_hz"):
        HardwareConfig(actuator_bandwidth_hz=-70.0)
    with pytest.raises(ConfigError, match="hardware.encoder_bits"):
        HardwareConfig(encoder_bits=3)
    with pytest.raises(ConfigError, match="hardware_profile"):
        with_hardware(locomotion_parameters(load_parameter_file()), "hexapod")


# ----------------------------------------------------------------------------- the hardware model
def test_actuator_is_a_delayed_first_order_lag() -> None:
    """A step command: zero for the delay, then tau(t) = c (1 - exp(-2 pi f t)) at every substep."""
    hw = HardwareConfig(actuator_bandwidth_hz=70.0, actuator_delay_cycles=1)
    substeps, h = 5, DT / 5
    act = ActuatorModel(hw, h, NUM_JOINTS)
    command = np.linspace(-30.0, 30.0, NUM_JOINTS)
    still = np.zeros(NUM_JOINTS)

    def cycle() -> list[np.ndarray]:
        act.begin_cycle(command)
        return [act.substep_torque(still).copy() for _ in range(substeps)]

    assert all(np.all(t == 0.0) for t in cycle())
    applied = [t for _ in range(4) for t in cycle()]
    for k, tau in enumerate(applied, start=1):
        expected = command * (1.0 - math.exp(-2.0 * math.pi * 70.0 * k * h))
        np.testing.assert_allclose(tau, expected, rtol=1e-12, atol=1e-12)


def test_emulated_actuator_lag_slows_the_joint_response_in_mujoco() -> None:
    """The same torque pulse moves a lifted joint less with the 70 Hz lag than ideally (MuJoCo physics)."""
    moves = []
    for hw in (HardwareConfig(), HardwareConfig(actuator_bandwidth_hz=70.0, actuator_delay_cycles=1)):
        emu = MujocoEmulator(EmulatorConfig(hardware=hw))
        start = emu.state().joint_position.copy()
        tau = np.zeros(NUM_JOINTS)
        tau[0] = 20.0
        emu.step(tau)
        moves.append(abs(emu.state().joint_position[0] - start[0]))
    assert moves[1] < 0.5 * moves[0], moves


def test_encoders_quantise_within_half_a_count() -> None:
    sensors = SensorModel(HardwareConfig(encoder_bits=16), DT)
    q = np.random.default_rng(0).uniform(-2.0, 2.0, NUM_JOINTS)
    reading = sensors.measure_joints(q, np.zeros(NUM_JOINTS))
    quantum = 2.0 * math.pi / 2**16
    counts = reading.position_rad / quantum
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.max(np.abs(reading.position_rad - q)) <= 0.5 * quantum + 1e-15


def test_imu_noise_has_the_configured_statistics() -> None:
    hw = HardwareConfig(gyro_noise_density_radps_sqrthz=1.745e-4, gyro_bias_radps=4.85e-5,
                        accel_noise_density_mps2_sqrthz=5.88e-4, orientation_error_rad=4.36e-3,
                        orientation_error_correlation_s=0.2, seed=7)
    sensors = SensorModel(hw, DT)
    exact = ImuReading(np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.array([0.0, 0.0, 9.81]))
    n = 20000
    gyro = np.empty((n, 3))
    accel = np.empty((n, 3))
    tilt = np.empty((n, 2))
    for k in range(n):
        r = sensors.measure_imu(exact)
        gyro[k], accel[k] = r.angular_velocity_body, r.linear_acceleration_body
        x, y, _, w = r.orientation_xyzw
        tilt[k] = 2.0 * np.array([x, y]) * np.sign(w)  # small-angle roll and pitch
    np.testing.assert_allclose(np.std(gyro, axis=0), 1.745e-4 / math.sqrt(DT), rtol=0.05)
    np.testing.assert_allclose(np.std(accel, axis=0), 5.88e-4 / math.sqrt(DT), rtol=0.05)
    np.testing.assert_allclose(np.std(tilt, axis=0), 4.36e-3, rtol=0.25)
    lag = int(0.2 / DT)
    corr = np.mean([np.corrcoef(tilt[:-lag, i], tilt[lag:, i])[0, 1] for i in range(2)])
    assert abs(corr - math.exp(-1.0)) < 0.15, corr


def test_ideal_hardware_measures_the_exact_state() -> None:
    emu = MujocoEmulator(EmulatorConfig())
    emu.step(np.zeros(NUM_JOINTS))
    m = emu.measure()
    state = emu.state()
    np.testing.assert_array_equal(m.joints.position_rad, state.joint_position)
    np.testing.assert_array_equal(m.imu.orientation_xyzw, emu.imu().orientation_xyzw)
    np.testing.assert_array_equal(m.imu.linear_acceleration_body, emu.imu().linear_acceleration_body)


# ----------------------------------------------------------------------------- the node shells
def test_estimator_node_counts_bad_imu_holds_its_estimate_and_flags_a_stale_imu(ros, robot: RobotModel) -> None:
    """Realtime node: a NaN gyro and a non-unit quaternion are counted in /diagnostics (``rejected_estimator_*``)
    and the last estimate is published again; an IMU that stops makes the /odom orientation 'not measured'."""
    from rclpy.parameter import Parameter

    import msgs_schema
    from nodes.shells.state_estimator_node import StateEstimatorNode
    from nodes.wire import cdr_read
    from nodes.wire import conversions as cv

    executor, sender = ros
    node = StateEstimatorNode(context=sender.context, parameter_overrides=[
        Parameter("mode", value="realtime"), Parameter("state_source", value="estimator"),
        Parameter("use_sim_time", value=False)])
    executor.add_node(node)
    probe = realtime_probe(sender, (msgs_schema.IMU, msgs_schema.JOINT_STATES), msgs_schema.ODOM)
    pubs, odoms = probe.publishers, probe.received
    state = robot.standing_state()
    try:
        assert spin_until(executor, probe.connected, 20.0)

        def send(k: int, imu_k: int | None = None, corrupt=None) -> None:
            t = k * DT
            joints, _ = cv.state_to_msgs(state, t, np.zeros(NUM_JOINTS))
            imu = cv.imu_to_msg(state.base_quaternion_xyzw, np.zeros(3), np.array([0.0, 0.0, 9.81]),
                                (k if imu_k is None else imu_k) * DT)
            if corrupt is not None:
                corrupt(imu)
            if imu_k is None or corrupt is not None:
                pubs[msgs_schema.IMU].publish(imu)
            spin_until(executor, lambda: False, 0.02)
            pubs[msgs_schema.JOINT_STATES].publish(joints)
            count = len(odoms)
            assert spin_until(executor, lambda: len(odoms) > count, 10.0), k

        for k in range(1, 6):
            send(k)
        good = cdr_read.decode_odometry(odoms[-1])

        def nan_gyro(msg):
            msg.angular_velocity.x = float("nan")

        def long_quaternion(msg):
            msg.orientation.w *= 1.2

        send(6, corrupt=nan_gyro)
        send(7, corrupt=long_quaternion)
        held = cdr_read.decode_odometry(odoms[-1])
        np.testing.assert_array_equal(held.position, good.position)
        assert held.stamp_ns == int(round(7 * DT * 1e9))
        assert cv.orientation_measured(odoms[-1])
        diag = node.diagnostic_snapshot()
        assert diag["rejected_estimator_non_finite"] == 1.0 and diag["rejected_estimator_quaternion"] == 1.0
        send(8)
        assert cv.orientation_measured(odoms[-1])
        for k in range(9, 9 + 12):  # the IMU stopped after state 8: stale beyond imu_timeout_s (8 cycles)
            send(k, imu_k=8)
        assert not cv.orientation_measured(odoms[-1])
        assert node.diagnostic_snapshot()["rejected_estimator_stale_imu"] >= 1.0
        send(30)  # the IMU is back
        assert cv.orientation_measured(odoms[-1])
    finally:
        executor.remove_node(node)
        node.destroy_node()


def test_controller_stands_in_safe_mode_when_the_estimate_has_no_orientation(ros, robot: RobotModel) -> None:
    """An /odom whose orientation is marked not measured (stale IMU) sends the controller to its safe stand."""
    from rclpy.parameter import Parameter

    import msgs_schema
    from nodes.shells.controller_node import ControllerNode
    from nodes.wire import conversions as cv

    executor, sender = ros
    node = ControllerNode(context=sender.context, parameter_overrides=[
        Parameter("mode", value="realtime"), Parameter("state_source", value="estimator"),
        Parameter("use_sim_time", value=False)])
    executor.add_node(node)
    topics = (msgs_schema.ODOM, msgs_schema.JOINT_STATES, msgs_schema.GAIT_PHASE, msgs_schema.REFERENCE)
    probe = realtime_probe(sender, topics, msgs_schema.JOINT_COMMAND)
    pubs, torques = probe.publishers, probe.received
    from anymal_lqr.planning.planner import LocomotionPlanner, VelocityCommand
    from anymal_lqr.projected_dynamics import ProjectedDynamics
    from nodes.wire import plan_messages as pm

    planner = LocomotionPlanner(locomotion_parameters(load_parameter_file()).planner, robot)
    dynamics = ProjectedDynamics(robot)
    state = robot.standing_state()
    try:
        assert spin_until(executor, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 20.0)

        def send(k: int, measured: bool) -> None:
            t = k * DT
            q, v = robot.to_pinocchio(state)
            feet = dynamics.foot_positions(q)
            ref = planner.references.update(planner.footsteps.plan(t, q, v, feet, VelocityCommand()), q, v, feet)
            stamp = cv.time_to_msg(t)
            pubs[msgs_schema.GAIT_PHASE].publish(pm.gait_phase_to_msg(ref.phase, t))
            pubs[msgs_schema.REFERENCE].publish(pm.reference_to_cdr(ref.base_state_desired,
                                                                    ref.base_acceleration_desired,
                                                                    ref.swing_references, stamp, DT))
            spin_until(executor, lambda: False, 0.02)
            joints, _ = cv.state_to_cdr(state, t, np.zeros(NUM_JOINTS))
            pubs[msgs_schema.JOINT_STATES].publish(joints)  # the estimate comes after the joints it is made from
            spin_until(executor, lambda: False, 0.01)
            pubs[msgs_schema.ODOM].publish(cv.estimate_to_cdr(state, t, np.full(3, 0.01), np.full(3, 0.01), measured))
            count = len(torques)
            assert spin_until(executor, lambda: len(torques) > count, 10.0), k

        for k in range(1, 4):
            send(k, measured=True)
        assert not node.safe.active
        send(4, measured=False)
        assert node.safe.active and node.safe_mode_engagements == 1
        for k in range(5, 8):
            send(k, measured=True)
        assert not node.safe.active
    finally:
        executor.remove_node(node)
        node.destroy_node()
