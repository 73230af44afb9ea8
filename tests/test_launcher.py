"""anymal-lqr-launch and anymal-lqr-teleop as separate processes over real DDS.

Every test takes its own ROS domain from domain_coordinator and passes it with ``--domain-id``;
every wait is bounded by a deadline.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from spinning import spin_until

import msgs_schema

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
REPORT_FIELDS = (
    "fell",
    "sim_time_s",
    "mean_vx",
    "mean_vy",
    "mean_yaw_rate",
    "min_base_height_m",
    "max_abs_torque_nm",
    "max_friction_ratio",
    "max_stance_slip_m",
    "control_cycle_ms",
    "qp_failures",
    "lqr_failures",
    "real_time_factor",
    "node_cycle_ms",
    "node_stage_times_us",
    "deadline_miss_rate",
    "mode",
    "command",
    "gait",
)


class LineReader:
    """Collects a process stream line by line in a thread, so tests can wait for a line with a deadline."""

    def __init__(self, stream: Any) -> None:
        self.lines: list[str] = []
        self._queue: queue.Queue[str] = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: Any) -> None:
        for line in stream:
            self._queue.put(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match[str] | None:
        regex = re.compile(pattern)
        for line in self.lines:
            if match := regex.search(line):
                return match
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=0.05)
            except queue.Empty:
                continue
            self.lines.append(line)
            if match := regex.search(line):
                return match
        return None

    def text(self, join_timeout_s: float = 5.0) -> str:
        self._thread.join(join_timeout_s)
        while not self._queue.empty():
            self.lines.append(self._queue.get_nowait())
        return "\n".join(self.lines)


@pytest.fixture
def ros(domain_id: int) -> Iterator[tuple[Any, Any]]:
    """(node, executor) in their own Context on the test's domain."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("launcher_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield node, executor
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    context.try_shutdown()


def launcher_argv(domain_id: int, *options: str) -> list[str]:
    return [PY, "-m", "nodes.launch", "--domain-id", str(domain_id), *options]


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(pid_alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if pid_alive(p)]


# ---------------------------------------------------------------------------------------------- launcher
@pytest.mark.slow
def test_lockstep_run_reproduces_the_in_process_loop(tmp_path: Path, domain_id: int) -> None:
    """A 2 s lockstep trot at 0.5 m/s through four node processes completes (exit 0) with a full report
    whose mean velocities equal those of the in-process loop (`run_simulation`, the reference behaviour)."""
    report_path = tmp_path / "report.json"
    proc = subprocess.run(
        launcher_argv(
            domain_id,
            "--mode",
            "lockstep",
            "--duration",
            "2",
            "--cmd",
            "0.5,0,0",
            "--report",
            str(report_path),
            "--quiet",
            "--timeout-s",
            "100",
        ),
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    report = json.loads(report_path.read_text())
    assert json.loads(proc.stdout) == report
    missing = [f for f in REPORT_FIELDS if f not in report]
    assert not missing, f"report lacks {missing}"
    assert report["fell"] is False
    assert report["sim_time_s"] == pytest.approx(2.0, abs=1e-9)
    assert report["real_time_factor"] is not None and report["real_time_factor"] > 0
    assert set(report["node_cycle_ms"]) == set(msgs_schema.NODE_NAMES)
    for node, cycle in report["node_cycle_ms"].items():
        assert cycle["median"] is not None and 0 < cycle["median"] <= cycle["p99"], (node, cycle)
        assert 0 < cycle["cpu_median"] <= cycle["cpu_p99"], (node, cycle)
        assert cycle["cpu_median"] <= cycle["median"] * 1.05, (node, cycle)  # a thread's CPU time within its wall time
    assert report["control_cycle_ms"] == report["node_cycle_ms"]["controller"]
    stages = report["node_stage_times_us"]
    assert set(stages["controller"]) == {
        "dynamics_us", "linearization_us", "riccati_us", "constraint_qp_us", "controller_us"}
    assert set(stages["footstep_mpc"]) == {"footstep_plan_us", "mpc_us"}
    assert set(stages["trajectory_generator"]) == {"references_us"}
    # Lockstep: every node that acts on states acted on every one of the 2 s (800 states), skipping none.
    skipped = report["node_skipped_states"]
    assert set(skipped) == {"footstep_mpc", "trajectory_generator", "controller"}
    for node, counts in skipped.items():
        assert counts["skipped"] == 0 and counts["fraction"] == 0.0, (node, counts)
        assert counts["processed"] >= report["cycles"] - 1, (node, counts, report["cycles"])
    for stage, p in stages["controller"].items():
        assert 0.0 < p["median"] <= stages["controller"]["controller_us"]["median"] or stage == "dynamics_us", stage
    assert report["mode"] == "lockstep" and report["gait"] == "trot"
    assert report["command"] == {"vx": 0.5, "vy": 0.0, "yaw_rate": 0.0}
    assert report["qp_failures"] == 0 and report["lqr_failures"] == 0
    assert 0.0 < report["max_abs_torque_nm"] <= 40.0
    assert report["deadline_miss_rate"] == 0.0
    for when in ("before", "after"):  # the machine yardstick, without the graph's load
        speed = report["machine_speed"][when]
        assert set(speed) == {"python_loop_us", "schur_12x12_us"}
        assert all(math.isfinite(v) and v > 0.0 for v in speed.values()), speed

    assert report["layout"] == "composed"
    assert report["processes"]["stack"]["nodes"] == ["footstep_mpc", "trajectory_generator", "controller"]
    assert report["graph_cpu_ms_per_cycle"] > 0.0
    oracle = in_process_run("--vx", "0.5", "--duration", "2")
    for field in EQUIVALENT_FIELDS:
        assert report[field] == getattr(oracle, field), field


EQUIVALENT_FIELDS = ("mean_vx", "mean_vy", "mean_yaw_rate", "min_base_height_m", "max_abs_torque_nm")
"""Report fields of a lockstep launch that equal `anymal-lqr run`'s to the bit (the graph adds no behaviour)."""


def in_process_run(*options: str) -> Any:
    """The report of ``anymal-lqr run OPTIONS`` (its own configuration from its own command line)."""
    from anymal_lqr.cli import build_parser, config_from_args
    from anymal_lqr.sim.loop import run_simulation

    return run_simulation(config_from_args(build_parser().parse_args(["run", *options])))


@pytest.mark.slow
@pytest.mark.parametrize(("layout", "hardware"), [("processes", "ideal"), ("composed", "anymal"),
                                                  ("processes", "anymal")])  # composed-ideal: the test above
def test_lockstep_launch_equals_the_in_process_run_on_either_layout(layout: str, hardware: str, tmp_path: Path,
                                                                     domain_id: int) -> None:
    """The equivalence test: a 1.5 s (ANYmal hardware: 4 s) lockstep trot through the composed container or one
    process per node, on ideal hardware or on the emulated ANYmal's (with the state_estimator node), reports the same
    largest torque, lowest base, mean velocities, stance slip and envelope ratio as `anymal-lqr run` with the same
    options, to the bit (the means on the ANYmal hardware to 4 ulp, see below)."""
    # 4 s on the ANYmal hardware: there the emulator's stance slip still grows after 4.0 s (see the asserts below).
    duration = "1.5" if hardware == "ideal" else "4"
    report_path = tmp_path / "report.json"
    proc = subprocess.run(
        launcher_argv(domain_id, "--mode", "lockstep", "--duration", duration, "--cmd", "0.5,0,0", "--hardware",
                      hardware, "--layout", layout, "--report", str(report_path), "--quiet", "--timeout-s", "100"),
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    report = json.loads(report_path.read_text())
    assert report["layout"] == layout and report["sim_time_s"] == pytest.approx(float(duration), abs=1e-9)
    oracle = in_process_run("--vx", "0.5", "--duration", duration, "--hardware", hardware)
    assert report["max_abs_torque_nm"] == oracle.max_abs_torque_nm
    assert report["min_base_height_m"] == oracle.min_base_height_m
    for field in ("mean_vx", "mean_vy", "mean_yaw_rate"):
        # On the ANYmal hardware the launcher takes the base velocity from /emulator/ground_truth/odom (its twist
        # in the base frame, rotated back): mean_vy came out 1 ulp off the loop's world-frame mean, on both layouts.
        tolerance = 0.0 if hardware == "ideal" else 4 * math.ulp(abs(getattr(oracle, field)))
        assert abs(report[field] - getattr(oracle, field)) <= tolerance, (field, report[field], getattr(oracle, field))
    # The emulator's metrics as of the run's end: its later diagnostics cover the cycles it steps while the graph
    # stops (over 4 s with the anymal hardware they reported the slip of 4.1 s, 0.009491 against 0.009395 m).
    assert report["emulator_metrics_sim_time_s"] == pytest.approx(float(duration), abs=1e-9)
    assert report["max_stance_slip_m"] == oracle.max_stance_slip_m
    assert report["max_torque_envelope_ratio"] == oracle.max_torque_envelope_ratio


@contextlib.contextmanager
def _running_graph(ros: tuple[Any, Any], domain_id: int, *options: str
                   ) -> Iterator[tuple[subprocess.Popen[str], LineReader]]:
    """A launcher with a long run whose graph is up and whose simulated time advances; killed on exit."""
    from rosgraph_msgs.msg import Clock

    node, executor = ros
    sim_time = [0.0]
    node.create_subscription(
        Clock,
        msgs_schema.CLOCK,
        lambda m: sim_time.__setitem__(0, m.clock.sec + m.clock.nanosec * 1e-9),
        msgs_schema.load()[msgs_schema.CLOCK].qos(),
    )
    proc = subprocess.Popen(
        launcher_argv(domain_id, "--duration", "600", *options),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        start_new_session=True,
    )
    stderr = LineReader(proc.stderr)
    try:
        assert stderr.wait_for(r"graph running", 90.0), stderr.text(0.1)
        assert spin_until(executor, lambda: sim_time[0] >= 0.02, 30.0), "sim time never advanced"
        yield proc, stderr
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


def started_processes(lines: list[str]) -> dict[str, int]:
    """Process name -> pid from the launcher's ``started NAME pid N`` notes."""
    return {m.group(1): int(m.group(2)) for line in lines if (m := re.search(r"started (\w+) pid (\d+)", line))}


@pytest.mark.slow
@pytest.mark.parametrize(("layout", "victim", "label"), [("processes", "controller", "node controller"),
                                                         ("composed", "stack", "container stack")])
def test_killed_process_stops_the_graph_with_exit_3(layout: str, victim: str, label: str, ros: tuple[Any, Any],
                                                     domain_id: int) -> None:
    """SIGKILL of the controller's process (its own, or the container) while the graph runs: the launcher names it,
    stops the other processes (no orphan left) and exits 3."""
    with _running_graph(ros, domain_id, "--layout", layout) as (proc, stderr):
        pids = started_processes(stderr.lines)
        expected = (set(msgs_schema.NODE_NAMES) if layout == "processes" else {"stack", "emulator"})
        assert set(pids) == expected
        os.kill(pids[victim], signal.SIGKILL)
        assert proc.wait(timeout=30) == 3
        text = stderr.text()
        assert f"anymal-lqr-launch: {label} died (exit code -9)" in text, text[-3000:]
        assert not wait_gone(list(pids.values()), 5.0), "node processes outlived the launcher"


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_every_node_cleanly(sig: int, code: int, ros: tuple[Any, Any], domain_id: int) -> None:
    """SIGINT/SIGTERM to the launcher while the composed graph runs: every process gets SIGINT and exits 0 (no
    escalation), each node of the container reports its counts, none outlives the launcher, and the launcher exits
    128 + signal number."""
    with _running_graph(ros, domain_id) as (proc, stderr):
        pids = list(started_processes(stderr.lines).values())
        proc.send_signal(sig)
        assert proc.wait(timeout=20) == code
        text = stderr.text()
        for name in ("stack", "emulator"):
            assert f"stopped {name} (exit code 0)" in text, text[-3000:]
        for name in msgs_schema.NODE_NAMES:
            assert f"anymal-lqr-node: {name}: published messages per topic" in text, (name, text[-3000:])
        assert "did not stop" not in text
        assert not wait_gone(pids, 5.0), "node processes outlived the launcher"


@pytest.mark.parametrize(
    ("cmd", "field", "reason"),
    [
        ("0.5,nan,0", "vy", "not finite"),
        ("2.0,0,0", "vx", "outside the limit"),
        ("0,0,inf", "yaw_rate", "not finite"),
        ("0.5,0", "VX,VY,YAW_RATE", "must be"),
    ],
)
def test_bad_cmd_exits_2_naming_the_field(cmd: str, field: str, reason: str, domain_id: int) -> None:
    """--cmd that is not finite, beyond CommandLimits or malformed: exit 2 before any node starts."""
    proc = subprocess.run(
        launcher_argv(domain_id, f"--cmd={cmd}"), capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert proc.returncode == 2
    assert field in proc.stderr and reason in proc.stderr, proc.stderr
    assert "started" not in proc.stderr


# ---------------------------------------------------------------------------------------------- teleop
def test_teleop_one_shot_streams_the_twist_then_zero(ros: tuple[Any, Any], domain_id: int) -> None:
    """teleop --vx 0.3 --duration 0.5: Twists with linear.x == 0.3 at about 20 Hz, then a final zero Twist."""
    node, executor = ros
    spec = msgs_schema.load()[msgs_schema.CMD_VEL]
    received: list[Any] = []
    node.create_subscription(spec.msg_class, spec.name, received.append, spec.qos())
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "nodes.tools.teleop",
            "--vx",
            "0.3",
            "--duration",
            "0.5",
            "--domain-id",
            str(domain_id),
            "--wait-s",
            "10",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:

        def zero_after_motion() -> bool:
            return any(m.linear.x == 0.3 for m in received) and received[-1].linear.x == 0.0

        assert spin_until(executor, lambda: proc.poll() is not None and zero_after_motion(), 30.0), received
        assert proc.returncode == 0, proc.stderr.read() if proc.stderr else ""
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    *moving, last = received
    assert len(moving) >= 5  # 10 are sent in 0.5 s; discovery may cost the first few
    assert all(m.linear.x == 0.3 and m.linear.y == 0.0 and m.angular.z == 0.0 for m in moving)
    assert (last.linear.x, last.linear.y, last.linear.z, last.angular.x, last.angular.y, last.angular.z) == (
        0.0,
    ) * 6


@pytest.mark.parametrize(
    ("options", "field"),
    [(["--vx", "nan"], "--vx"), (["--yaw-rate", "1.5"], "--yaw-rate"), (["--push", "0,inf,0"], "fy")],
)
def test_teleop_refuses_bad_values_with_exit_2(options: list[str], field: str, domain_id: int) -> None:
    """Non-finite or out-of-limit teleop values are refused (exit 2) with a message naming the field."""
    proc = subprocess.run(
        [PY, "-m", "nodes.tools.teleop", *options, "--domain-id", str(domain_id)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert field in proc.stderr, proc.stderr


@pytest.mark.slow
def test_respawned_footstep_mpc_mid_trot_the_robot_stands_then_walks_on(tmp_path: Path, domain_id: int) -> None:
    """SIGKILL of footstep_mpc mid-trot with ``--respawn footstep_mpc`` (out of the container, ``--standalone``):
    the launcher restarts it and the
    run completes (exit 0) without a fall; meanwhile the controller stood in its safe mode, and the
    report counts the respawn."""
    report_path = tmp_path / "report.json"
    proc = subprocess.Popen(
        launcher_argv(domain_id, "--mode", "lockstep", "--duration", "20", "--cmd", "0.5,0,0", "--respawn",
                      "footstep_mpc", "--standalone", "footstep_mpc", "--report", str(report_path), "--timeout-s",
                      "300"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True,
    )
    stderr = LineReader(proc.stderr)
    try:
        started = stderr.wait_for(r"started footstep_mpc pid (\d+)", 90.0)
        assert started, stderr.text(0.1)
        assert stderr.wait_for(r"graph running", 90.0), stderr.text(0.1)
        # The kill must come after the trot has begun: on CI the emulator's start gate once opened more than 6 s
        # after "graph running", the kill came before the first state and no safe mode was needed.
        assert stderr.wait_for(r"robot stepping", 90.0), stderr.text(0.1)
        # 1-6 s of simulated trot (lockstep runs at 0.3-2 of real time here). The robot then stands in the safe
        # mode, where lockstep runs faster (no plans, no references to wait for); the respawned planner takes a
        # few seconds to start under load and must be back before the end (at 10 s it once was not, under pytest -n 2).
        time.sleep(3.0)
        os.kill(int(started.group(1)), signal.SIGKILL)
        assert stderr.wait_for(r"node footstep_mpc died \(exit code -9\); respawning \(1/3\)", 30.0), stderr.text(0.1)
        assert proc.wait(timeout=300) == 0, stderr.text()[-4000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    report = json.loads(report_path.read_text())
    text = stderr.text()
    assert report["respawns"] == {"footstep_mpc": 1}
    assert report["fell"] is False
    assert "safe mode:" in text and "back to the planner's" in text, text[-4000:]
    assert report["sim_time_s"] == pytest.approx(20.0, abs=1e-9)


def test_respawn_of_the_emulator_or_an_unknown_node_is_refused(domain_id: int) -> None:
    for name, reason in (("emulator", "cannot respawn"), ("planner", "not a node")):
        proc = subprocess.run(launcher_argv(domain_id, "--respawn", name, "--duration", "1"),
                              capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert proc.returncode == 2 and reason in proc.stderr, proc.stderr


@pytest.mark.parametrize(
    ("options", "reason"),
    [
        (["--mode", "realtime", "--max-catch-up-s", "nan"], "--max-catch-up-s=nan must be in [0, 1] s"),
        (["--mode", "realtime", "--max-catch-up-s", "2"], "--max-catch-up-s=2.0 must be in [0, 1] s"),
        (["--max-catch-up-s", "0.05"], "applies to --mode realtime only"),
    ],
)
def test_bad_catch_up_is_refused_before_any_node_starts(options: list[str], reason: str, domain_id: int) -> None:
    proc = subprocess.run(launcher_argv(domain_id, *options), capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2 and reason in proc.stderr, proc.stderr
    assert "started" not in proc.stderr


@pytest.mark.parametrize(
    ("options", "layout"),
    [
        (["--mode", "lockstep"], "composed"),
        (["--mode", "lockstep", "--hardware", "anymal"], "composed"),
        (["--mode", "realtime"], "processes"),
        (["--mode", "realtime", "--hardware", "anymal"], "composed"),  # the estimator runs
        (["--mode", "realtime", "--hardware", "anymal", "--layout", "processes"], "processes"),
        (["--mode", "lockstep", "--layout", "processes"], "processes"),
    ],
)
def test_layout_auto_composes_in_lockstep_and_with_the_estimator(options: list[str], layout: str) -> None:
    from nodes.launch.cli import build_parser, config_from_args

    assert config_from_args(build_parser().parse_args(options)).layout == layout
