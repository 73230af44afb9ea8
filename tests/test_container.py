"""The container (``nodes.shells.host``): several graph nodes in one process, each with its own arguments, and the
launcher's layouts of the graph. Oracles: the launch file itself, a node's own traceback, a faulty node class whose
fault we inject (``tests/plugins/faulty_nodes.py``) and the processes the launcher reports."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from nodes.launch.description import DEFAULT_LAUNCH_FILE, LaunchDescription, LaunchError, NodeEntry
from nodes.shells.host import HostUsageError, NodeSpec, container_argv, parse_container_argv, raising_node

ROOT = Path(__file__).resolve().parent.parent
PLUGINS = Path(__file__).resolve().parent / "plugins"
PY = sys.executable


def test_container_command_line_round_trips_each_nodes_own_arguments() -> None:
    """``container_argv`` and ``parse_container_argv`` are inverses, and each node keeps its own arguments."""
    specs = [NodeSpec("footstep_mpc", ("--params-file", "p.yaml", "-p", "command:=[0.5,0.0,0.0]")),
             NodeSpec("controller", (), "faulty_nodes:RaisingController"),
             NodeSpec("trajectory_generator", ("-p", "mode:=realtime"))]
    argv = container_argv("stack", specs)
    assert argv[0] == "container"
    assert parse_container_argv(argv[1:]) == ("stack", specs)


@pytest.mark.parametrize(("argv", "reason"), [
    ([], "expected a container name"),
    (["stack"], "names no node"),
    (["stack", "controller", "--ros-args", "--", "controller"], "listed twice"),
    (["stack", "-p", "x:=1"], "expected a node name"),
])
def test_bad_container_command_lines_are_refused_naming_the_cause(argv: list[str], reason: str) -> None:
    with pytest.raises(HostUsageError, match=reason):
        parse_container_argv(argv)


def test_unknown_node_or_plugin_exits_2_before_ros_starts() -> None:
    """``anymal-lqr-node container`` with an unknown node, or a plugin that does not load, exits 2 naming it."""
    for argv, text in ((["container", "stack", "planner"], "unknown node 'planner'"),
                       (["container", "stack", "controller=no_such_module:Cls"], "no_such_module"),
                       (["controller=nodes.shells.graph:NoSuchClass"], "NoSuchClass")):
        proc = subprocess.run([PY, "-m", "nodes.shells.main", *argv], capture_output=True, text=True, cwd=ROOT,
                              timeout=60)
        assert proc.returncode == 2 and text in proc.stderr, (argv, proc.stderr)


def test_raising_node_is_the_innermost_node_on_the_traceback() -> None:
    """The node named for an exception is the innermost of the hosted nodes whose method raised it."""

    class Fake:
        def __init__(self, name: str, inner: Fake | None = None) -> None:
            self.name, self.inner = name, inner

        def get_name(self) -> str:
            return self.name

        def work(self) -> None:
            if self.inner is None:
                raise ValueError("boom")
            self.inner.work()

    inner = Fake("controller")
    outer = Fake("footstep_mpc", inner)
    with pytest.raises(ValueError) as info:
        outer.work()
    assert raising_node(info.value, [outer, inner]) == "controller"
    assert raising_node(info.value, [outer]) == "footstep_mpc"
    assert raising_node(info.value, []) is None


def test_a_containers_realtime_triggers_run_in_one_thread_the_controller_first(ros, robot) -> None:
    """Realtime nodes built in ``collecting_triggers`` (as a container's host builds them) start no trigger thread
    of their own: their triggers go to one ``ProcessTriggers``, ordered controller before planner, whose one thread
    then runs both nodes' cycles from the states a sender publishes, charging each node its own CPU time."""
    import threading

    import numpy as np
    from rclpy.parameter import Parameter

    import msgs_schema
    from anymal_lqr.model import NUM_JOINTS
    from nodes.shells.controller_node import ControllerNode
    from nodes.shells.footstep_mpc_node import FootstepMpcNode
    from nodes.shells.triggers import collecting_triggers, collector
    from nodes.wire import conversions as cv
    from tests.spinning import realtime_probe, spin_until

    overrides = [Parameter("mode", value="realtime"), Parameter("use_sim_time", value=False)]
    executor, sender = ros
    with collecting_triggers() as triggers:
        planner = FootstepMpcNode(context=sender.context, parameter_overrides=overrides)
        controller = ControllerNode(context=sender.context, parameter_overrides=overrides)
    assert collector() is None
    assert not planner._loops and not controller._loops
    # The controller's two (its references, the state), then the planner's one (the state).
    assert triggers.dispatch_order() == ["controller", "controller", "footstep_mpc"]

    probe = realtime_probe(sender, (msgs_schema.ODOM, msgs_schema.JOINT_STATES), msgs_schema.FOOTHOLDS)
    pubs, footholds = probe.publishers, probe.received
    stop = threading.Event()
    thread = threading.Thread(target=triggers.run, args=(stop,), daemon=True)
    thread.start()
    try:
        # Both nodes read the state: two subscribers of each publisher.
        assert spin_until(executor, lambda: probe.connected()
                          and all(p.get_subscription_count() >= 2 for p in pubs.values()), 20.0)
        state = robot.standing_state()
        for k in range(1, 11):
            joints, odom = cv.state_to_cdr(state, k * 0.0025, np.zeros(NUM_JOINTS))
            count = len(footholds)
            pubs[msgs_schema.ODOM].publish(odom)
            pubs[msgs_schema.JOINT_STATES].publish(joints)
            assert spin_until(executor, lambda n=count: len(footholds) > n, 10.0), k
        assert controller.cycles_without_reference >= 1  # its state trigger ran too (no references were sent)
        assert planner.callback_cpu_s > 0.0 and controller.callback_cpu_s > 0.0
    finally:
        stop.set()
        thread.join(timeout=5.0)
        assert not thread.is_alive()
        for node in (planner, controller):
            node.destroy_node()


def test_default_launch_composes_the_stack_and_keeps_the_robot_alone() -> None:
    """The project's launch file: composed, one container with the stack's nodes in start order and the emulator in
    its own process after it; ``processes`` and ``--standalone`` give a node its own process."""
    launch = LaunchDescription.load(DEFAULT_LAUNCH_FILE)
    composed = launch.processes()
    assert [(p.name, p.node_names, p.container) for p in composed] == [
        ("stack", ("footstep_mpc", "trajectory_generator", "controller"), True), ("emulator", ("emulator",), False)]
    assert composed[1].clock_source and composed[1].wait_for_previous and not composed[0].clock_source
    assert [p.node_names for p in launch.processes("processes")] == [(n,) for n in launch.names]
    assert [p.name for p in launch.processes("composed", ("footstep_mpc",))] == ["footstep_mpc", "stack", "emulator"]
    # Optional nodes the container lists join it when they are launched.
    with_estimator = launch.with_estimator().with_optional("viewer", last=True).with_optional("bridge")
    processes = {p.name: p.node_names for p in with_estimator.processes()}
    assert processes == {"stack": ("footstep_mpc", "trajectory_generator", "controller", "state_estimator", "viewer"),
                         "bridge": ("bridge",), "emulator": ("emulator",)}


def test_a_container_restarts_whole_if_one_of_its_nodes_may_respawn() -> None:
    launch = LaunchDescription((NodeEntry("footstep_mpc", respawn=True, respawn_max=2), NodeEntry("controller"),
                                NodeEntry("emulator", use_sim_time=False)),
                               LaunchDescription.load(DEFAULT_LAUNCH_FILE).containers)
    stack = launch.processes()[0]
    assert stack.respawn and stack.respawn_max == 2
    assert not launch.processes("processes")[1].respawn


@pytest.mark.parametrize(("containers", "reason"), [
    ([{"name": "stack", "nodes": ["emulator"]}], "the emulator is the robot"),
    ([{"name": "a", "nodes": ["controller"]}, {"name": "b", "nodes": ["controller"]}], "already in container a"),
    ([{"name": "controller", "nodes": ["footstep_mpc"]}], "not a node's name"),
    ([{"name": "stack", "nodes": []}], "non-empty list"),
    ([{"name": "stack", "nodes": ["planner"]}], "not a node a container can host"),
    ([{"name": "stack"}], "exactly 'name' and 'nodes'"),
])
def test_bad_containers_in_the_launch_file_are_refused_naming_the_field(tmp_path: Path, containers: list,
                                                                         reason: str) -> None:
    path = tmp_path / "launch.yaml"
    path.write_text(yaml.safe_dump({"nodes": [{"name": "controller"}], "containers": containers}))
    with pytest.raises(LaunchError, match=reason):
        LaunchDescription.load(path)


# ---------------------------------------------------------------------------------------------- faults
def faulty_launch_file(tmp_path: Path, respawn: bool = False, emulator_args: list[str] | None = None) -> Path:
    """The project's launch file with the controller replaced by ``RaisingController`` (and respawning), the
    emulator with ``emulator_args``."""
    raw = yaml.safe_load(DEFAULT_LAUNCH_FILE.read_text())
    for entry in raw["nodes"]:
        if entry["name"] == "controller":
            entry["plugin"] = "faulty_nodes:RaisingController"
            entry["respawn"] = respawn
        if entry["name"] == "emulator":
            entry["ros_args"] = list(emulator_args or [])
    path = tmp_path / "launch.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def launch(domain_id: int, tmp_path: Path, env: dict[str, str], *options: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PLUGINS), str(ROOT)]), **env)
    return subprocess.run([PY, "-m", "nodes.launch", "--domain-id", str(domain_id), "--cmd", "0.5,0,0", "--layout",
                           "composed", "--report", str(tmp_path / "report.json"), *options], capture_output=True,
                          text=True, cwd=ROOT,
                          env=env, timeout=200)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_node_that_raises_stops_the_container_and_the_graph_naming_it(mode: str, tmp_path: Path,
                                                                        domain_id: int) -> None:
    """A controller that raises inside the container (lockstep: in the executor; realtime: in the container's trigger
    thread): the container exits 1 naming the node and its exception, the launcher stops the graph (exit 3) and says
    why, and every other node still reports what it published."""
    proc = launch(domain_id, tmp_path, {"ANYMAL_TEST_FAULT_AFTER_CYCLES": "100"}, "--mode", mode, "--duration", "20",
                  "--launch-file", str(faulty_launch_file(tmp_path)))
    assert proc.returncode == 3, proc.stderr[-4000:]
    assert ("container stack died (exit code 1): node controller raised InjectedFault: injected fault after 100 "
            "cycles") in proc.stderr, proc.stderr[-4000:]
    assert "Traceback" in proc.stderr and "faulty_nodes.py" in proc.stderr
    for name in ("footstep_mpc", "trajectory_generator", "controller"):
        assert f"anymal-lqr-node: {name}: published messages per topic" in proc.stderr, name
    assert not (tmp_path / "report.json").exists()


@pytest.mark.slow
def test_a_respawning_container_comes_back_and_the_run_goes_on(tmp_path: Path, domain_id: int) -> None:
    """The same fault with ``respawn: true`` (lockstep, the emulator waiting 0.5 s for a command): the launcher
    restarts the container (every node of it); meanwhile the emulator free-runs with its watchdog damping the joints,
    and commands come back from the new container: the run reaches its end (or the fall the damping let happen)
    with the respawn counted."""
    once = tmp_path / "raised"
    proc = launch(domain_id, tmp_path, {"ANYMAL_TEST_FAULT_AFTER_CYCLES": "400",
                                        "ANYMAL_TEST_FAULT_ONCE_FILE": str(once)},
                  "--mode", "lockstep", "--duration", "3",
                  "--launch-file", str(faulty_launch_file(tmp_path, respawn=True, emulator_args=["-p",
                                                                                                 "lockstep_wait_s:=0.5"])))
    assert proc.returncode in (0, 1), proc.stderr[-4000:]  # 1: it fell while damped; still a completed run
    assert once.exists()
    assert "container stack died (exit code 1); respawning (1/3)" in proc.stderr, proc.stderr[-4000:]
    assert "node controller raised InjectedFault" in proc.stderr
    assert "[emulator]" in proc.stderr and "joints switched to damping" in proc.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["respawns"] == {"stack": 1}
    assert report["watchdog_engaged_at_s"] >= 1.0
    assert report["node_cycle_ms"]["controller"]["median"] is not None  # the new controller's diagnostics came
