"""The four nodes in one process on spun executors, each test in its own ROS domain and context.

Oracles: the in-process loop (``anymal_lqr.sim.loop.LocomotionLoop``) for the lockstep graph, MuJoCo's
state for the Twist-driven trot, the schema file for the graph introspection.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Twist
from lockstep_equivalence import assert_same_steps, loop_steps, record_emulator_steps
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.parameter import Parameter
from spinning import spin_until

import msgs_schema
from anymal_lqr.params import hardware_controller_parameters, load_parameter_file, locomotion_parameters, with_hardware
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig
from anymal_lqr.sim.metrics import LocomotionMetrics
from nodes.shells.base import NodeStartupError
from nodes.shells.footstep_mpc_node import FootstepMpcNode
from nodes.shells.graph import make_graph

pytestmark = pytest.mark.slow
SCHEMA = msgs_schema.load()



def _start(context, executor_cls, overrides=None, estimator=False):
    nodes = make_graph(context, overrides, estimator)
    executor = executor_cls(context=context)
    for node in nodes.values():
        executor.add_node(node)
    return nodes, executor


def _stop(nodes, executor) -> None:
    executor.shutdown()
    for node in nodes.values():
        node.destroy_node()


@pytest.mark.parametrize("estimator", [False, True], ids=["ground_truth", "estimator_on_anymal_hardware"])
def test_lockstep_graph_reproduces_the_in_process_loop(context, estimator) -> None:
    """Over 2 s of simulated trot at 0.5 m/s the lockstep graph gives the same base positions and joint
    torques as `anymal-lqr run` (in-process loop, same command and seed) to 1e-9; also with the state_estimator
    node and the emulated ANYmal hardware (`anymal-lqr run --hardware anymal`)."""
    duration = 2.0
    emulator_overrides = {"seed": 7, **({"hardware_profile": "anymal"} if estimator else {})}
    params = locomotion_parameters(load_parameter_file())
    # As anymal-lqr-launch --hardware anymal: the controller's QP bounds its torques by the drives' envelope.
    controller_overrides = hardware_controller_parameters(params, "anymal") if estimator else {}
    if estimator:
        params = with_hardware(params, "anymal")
    nodes, executor = _start(context, SingleThreadedExecutor,
                             {"footstep_mpc": {"command": [0.5, 0.0, 0.0]}, "emulator": emulator_overrides,
                              "controller": controller_overrides}, estimator)
    emulator = nodes["emulator"]
    graph_steps = record_emulator_steps(emulator)
    try:
        assert spin_until(executor, lambda: emulator.now_s >= duration - 1e-12, timeout_s=240.0)
    finally:
        _stop(nodes, executor)
    loop = LocomotionLoop(SimulationConfig(duration_s=duration, command=VelocityCommand(0.5, 0.0, 0.0), seed=7,
                                           planner=params.planner, controller=params.controller,
                                           emulator=params.emulator, estimator=params.estimator,
                                           state_source="estimator" if estimator else "ground_truth"))
    assert len(graph_steps.torques) == int(round(duration / loop.dt))
    assert_same_steps(graph_steps, loop_steps(loop, len(graph_steps.torques)))
    # The emulator's own metrics too: they read MuJoCo state that the order of its calls can change. (Session 24
    # blamed such an order for another slip over 4 s with the anymal hardware, measured through the launcher; that
    # report then took the emulator's diagnostics from past the run's end, see ``RunRecorder.emulator_at_end``.)
    assert emulator.slip.max_slip_m == loop.slip.max_slip_m > 0.0
    assert emulator.sim.max_torque_envelope_ratio == loop.emulator.max_torque_envelope_ratio > 0.0
    # Per-stage timing reaches the diagnostics; the controller's stages are parts of its step.
    diag = nodes["controller"].diagnostic_snapshot()
    for stage in ("linearization_us", "riccati_us", "constraint_qp_us"):
        assert 0.0 < diag[f"{stage}_median"] <= diag["controller_us_median"], (stage, diag)
    assert 0.0 < nodes["footstep_mpc"].diagnostic_snapshot()["mpc_us_median"]
    assert 0.0 < nodes["trajectory_generator"].diagnostic_snapshot()["references_us_median"]
    if estimator:
        assert loop.estimator is not None and not loop.emulator.config.hardware.is_ideal
        assert 0.0 < nodes["state_estimator"].diagnostic_snapshot()["estimator_us_median"]


@pytest.mark.parametrize("executor_cls", [SingleThreadedExecutor, MultiThreadedExecutor])
def test_graph_trots_at_the_twist_velocity(context, executor_cls) -> None:
    """Publishing Twist vx=0.5 on /cmd_vel makes the graph trot: MuJoCo's mean base vx over the second half of
    5 s of simulated time is within 0.1 of 0.5."""
    duration = 5.0
    nodes, executor = _start(context, executor_cls)
    teleop = rclpy.create_node("test_teleop", context=context)
    spec = SCHEMA[msgs_schema.CMD_VEL]
    pub = teleop.create_publisher(spec.msg_class, spec.name, spec.qos())
    emulator = nodes["emulator"]
    metrics = LocomotionMetrics(int(round(duration / 0.0025)))
    advance = emulator._advance

    def recording_advance() -> None:
        advance()
        metrics.add_state(emulator.state)

    emulator._advance = recording_advance
    twist = Twist()
    twist.linear.x = 0.5
    last = [0.0]

    def publish() -> None:
        if time.monotonic() - last[0] > 0.05:
            pub.publish(twist)
            last[0] = time.monotonic()

    try:
        assert spin_until(executor, lambda: emulator.now_s >= duration - 1e-12, timeout_s=600.0, each=publish)
    finally:
        teleop.destroy_node()
        _stop(nodes, executor)
    assert emulator.lockstep_timeouts == 0  # every step used the command computed from its state
    assert not metrics.fell
    assert abs(metrics.mean_heading_velocity[0] - 0.5) <= 0.1


def test_running_graph_matches_the_schema(context) -> None:
    """Introspected publishers and subscriptions of every node equal msgs_schema's, with the schema's types."""
    nodes, executor = _start(context, SingleThreadedExecutor)
    observer = rclpy.create_node("test_observer", context=context)
    ignored = {"/rosout", "/parameter_events"}

    def endpoints(kind: str, name: str) -> dict[str, str]:
        getter = (observer.get_publisher_names_and_types_by_node if kind == "pub"
                  else observer.get_subscriber_names_and_types_by_node)
        return {t: types[0] for t, types in getter(name, "/") if t not in ignored}

    def expected(kind: str, name: str) -> dict[str, str]:
        topics = SCHEMA.published_by(name, "ground_truth") if kind == "pub" else SCHEMA.subscribed_by(name)
        return {t.name: t.type for t in topics}

    def all_match() -> bool:
        return all(endpoints(k, n) == expected(k, n) for n in msgs_schema.NODE_NAMES for k in ("pub", "sub"))

    try:
        matched = spin_until(executor, all_match, timeout_s=20.0)
        report = {(n, k): (endpoints(k, n), expected(k, n)) for n in msgs_schema.NODE_NAMES for k in ("pub", "sub")}
    finally:
        observer.destroy_node()
        _stop(nodes, executor)
    assert matched, {key: v for key, v in report.items() if v[0] != v[1]}


def test_watchdog_engages_within_50_ms_of_simulated_time(context) -> None:
    """When the controller disappears, the emulator switches to damping within 50 ms of simulated time after the
    last command it received."""
    nodes, executor = _start(context, SingleThreadedExecutor)
    emulator = nodes["emulator"]
    try:
        assert spin_until(executor, lambda: emulator.now_s >= 0.3, timeout_s=120.0)
        executor.remove_node(nodes["controller"])
        nodes["controller"].destroy_node()
        last_command_s = emulator.command_time_s
        assert spin_until(executor, lambda: emulator.watchdog_engaged_at_s is not None, timeout_s=60.0)
    finally:
        del nodes["controller"]
        _stop(nodes, executor)
    assert not np.isnan(last_command_s) and last_command_s > 0.25
    assert 0.0 < emulator.watchdog_engaged_at_s - last_command_s <= 0.05 + 0.0025 + 1e-9
    assert emulator.watchdog_active


@pytest.mark.parametrize(
    ("node", "name", "value"),
    [("controller", "q_pose", -1.0), ("footstep_mpc", "horizon_steps", 0), ("emulator", "mode", "fast"),
     ("controller", "base_controller", "pid"), ("footstep_mpc", "command", [5.0, 0.0, 0.0]),
     ("controller", "realtime_priority", 99), ("emulator", "realtime_priority", -1)],
)
def test_invalid_parameter_stops_the_node_naming_it(context, node, name, value) -> None:
    """An invalid parameter value makes the node fail at start-up with a message naming the parameter or field."""
    from rclpy.parameter import Parameter

    from nodes.shells.graph import NODE_CLASSES

    with pytest.raises(NodeStartupError) as info:
        NODE_CLASSES[node](context=context, parameter_overrides=[Parameter(name, value=value)])
    text = str(info.value)
    assert node in text
    assert name in text or {"base_controller": "controller", "command": "vx"}[name] in text


def test_push_on_the_topic_moves_the_robot(context) -> None:
    """A WrenchStamped on /emulator/push is applied to the base: MuJoCo's lateral velocity jumps by about the
    impulse over the mass (150 N for 0.1 s on 30.5 kg ~ 0.49 m/s), and the trotting robot recovers within 1.5 s."""
    from geometry_msgs.msg import WrenchStamped

    nodes, executor = _start(context, SingleThreadedExecutor)
    emulator = nodes["emulator"]
    operator = rclpy.create_node("test_operator", context=context)
    spec = SCHEMA[msgs_schema.PUSH]
    pub = operator.create_publisher(spec.msg_class, spec.name, spec.qos())
    lateral: list[tuple[float, float]] = []
    advance = emulator._advance

    def recording_advance() -> None:
        advance()
        lateral.append((emulator.now_s, float(emulator.state.base_linear_velocity_world[1])))

    emulator._advance = recording_advance
    try:
        assert spin_until(executor, lambda: emulator.now_s >= 1.0 and pub.get_subscription_count() > 0, 120.0)
        push = WrenchStamped()
        push.header.frame_id = SCHEMA.world_frame
        push.wrench.force.y = 150.0
        pub.publish(push)
        pushed_at = emulator.now_s
        assert spin_until(executor, lambda: emulator.now_s >= pushed_at + 2.0, 240.0)
    finally:
        operator.destroy_node()
        _stop(nodes, executor)
    times, vy = np.array(lateral).T
    before = np.max(np.abs(vy[times <= pushed_at]))
    after = np.max(vy[(times > pushed_at) & (times < pushed_at + 0.3)])
    assert before < 0.2
    assert after > 0.3
    assert np.max(np.abs(vy[times > pushed_at + 1.5])) < 0.2  # recovered within 1.5 s


def _diagnostic_values(msg) -> dict[str, dict[str, float]]:
    return {status.name: {kv.key: float(kv.value) for kv in status.values} for status in msg.status}


def test_planner_dies_mid_trot_the_controller_stands_and_resumes_when_it_is_back(context) -> None:
    """footstep_mpc disappears while trotting at 0.5 m/s (lockstep): after reference_wait_s the controller
    enters the safe stand (published at once in /diagnostics, level WARN), ANYmal does not fall and comes
    to rest in MuJoCo; a new footstep_mpc brings the references back and the controller leaves the safe mode."""
    nodes, executor = _start(context, SingleThreadedExecutor,
                             {"footstep_mpc": {"command": [0.5, 0.0, 0.0]}, "controller": {"reference_wait_s": 0.3}})
    emulator, controller = nodes["emulator"], nodes["controller"]
    observer = rclpy.create_node("test_observer", context=context)
    levels: list[bytes] = []
    observer.create_subscription(SCHEMA[msgs_schema.DIAGNOSTICS].msg_class, msgs_schema.DIAGNOSTICS,
                                 lambda m: levels.extend(s.level for s in m.status if s.name == "controller"),
                                 SCHEMA[msgs_schema.DIAGNOSTICS].qos())
    executor.add_node(observer)
    metrics = LocomotionMetrics(4000)
    advance = emulator._advance

    def recording_advance() -> None:
        advance()
        metrics.add_state(emulator.state)

    emulator._advance = recording_advance
    try:
        assert spin_until(executor, lambda: emulator.now_s >= 1.6, timeout_s=240.0)
        executor.remove_node(nodes["footstep_mpc"])
        nodes.pop("footstep_mpc").destroy_node()
        killed_s = emulator.now_s
        speed_at_kill = float(np.linalg.norm(emulator.state.base_linear_velocity_world[:2]))
        assert spin_until(executor, lambda: emulator.now_s >= killed_s + 2.0, timeout_s=240.0)
        assert controller.safe.active and controller.safe_mode_engagements == 1
        speed_standing = float(np.linalg.norm(emulator.state.base_linear_velocity_world[:2]))
        assert not emulator.watchdog_engaged_at_s  # commands never stopped
        nodes["footstep_mpc"] = FootstepMpcNode(context=context,
                                                parameter_overrides=[Parameter("command", value=[0.5, 0.0, 0.0])])
        executor.add_node(nodes["footstep_mpc"])
        assert spin_until(executor, lambda: not controller.safe.active, timeout_s=120.0)
        resumed_s = emulator.now_s
        assert spin_until(executor, lambda: emulator.now_s >= resumed_s + 1.5, timeout_s=240.0)
    finally:
        observer.destroy_node()
        _stop(nodes, executor)
    assert not metrics.fell
    assert speed_at_kill > 0.3 and speed_standing < 0.05
    assert DiagnosticStatus.WARN in levels  # the transition was published
    assert not controller.safe.active and controller.safe_mode_engagements == 1
    assert float(np.linalg.norm(emulator.state.base_linear_velocity_world[:2])) > 0.2  # walking again


@pytest.mark.parametrize("node", ["footstep_mpc", "controller", "emulator"])
def test_every_declared_parameter_can_be_set_in_the_parameter_file(context, tmp_path, node) -> None:
    """A node's own (shell) parameters set in the parameter file reach the running node, as the core's do;
    the launcher's ROS-free validation of the same file accepts them."""
    import yaml

    from anymal_lqr.params import (
        DEFAULT_PARAMS_PATH,
        SHELL_PARAMETERS,
        load_parameter_file,
        locomotion_parameters,
    )
    from nodes.shells.graph import NODE_CLASSES

    data = yaml.safe_load(DEFAULT_PARAMS_PATH.read_text())
    wanted = {}  # a valid value that is not the default: half a positive float, one more for an int
    for name, (default, _) in SHELL_PARAMETERS[node].items():
        if isinstance(default, float) and default > 0.0:
            wanted[name] = 0.5 * default
        elif isinstance(default, int) and not isinstance(default, bool) and default >= 0:
            wanted[name] = default + 1
    assert wanted
    data[node]["ros__parameters"].update(wanted)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(data))
    locomotion_parameters(load_parameter_file(path))  # the launcher's check: no "unknown parameter"
    instance = NODE_CLASSES[node](context=context, cli_args=["--ros-args", "--params-file", str(path)])
    try:
        for name, value in wanted.items():
            assert instance.extra[name] == value, name
    finally:
        instance.destroy_node()
