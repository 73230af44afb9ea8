"""``anymal-lqr-launch``: run the four-node graph as separate processes, record the run, print a report.

It stands in for ``ros2 launch`` (no PyPI wheel). The launch description (``params/launch.yaml``)
lists the nodes in start order; each runs as ``python -m nodes.main NAME --ros-args --params-file
PARAMS ... -p mode:=M -p use_sim_time:=true`` in its own process group, with ``ROS_DOMAIN_ID`` set,
and every line it prints is forwarded to the launcher's stderr prefixed with ``[name] ``.

The launcher's own node ``launcher`` (own rclpy Context, same domain) waits until every schema topic
that a launched node publishes has its publishers, then records the run from the topics:

* /odom + /joint_states of the same stamp -> ``anymal_lqr.sim.metrics.LocomotionMetrics`` (as ``anymal-lqr run``),
* /controller/joint_command -> largest commanded torque, /clock -> simulated time,
* /diagnostics -> the latest values of each node (cycle times, QP/LQR failures, slip, deadline misses).

It stops once the state of ``--duration`` arrived (or the robot fell), waits at most 1 s for a
diagnostics message of every node, stops the graph, prints the JSON report to stdout and, with
``--report``, writes it to a file. Everything else (progress bar, node output, notes) goes to stderr.

A node that dies stops the graph (fail-fast), unless its launch entry says ``respawn: true`` (or
``--respawn NAME``): then it is restarted with the same command line, up to ``respawn_max`` times,
and ``respawns`` in the report counts the restarts. The emulator cannot respawn.

With ``--record DIR`` a second launcher node (``nodes.bag_recorder``) writes the schema topics to a
rosbag2 bag (MCAP by default) from before the emulator's first state until every node has stopped,
then closes it, also on SIGINT/SIGTERM. Each node prints its publisher-side message counts when it
stops; the report's ``recording`` section compares them with the recorded counts per topic
(``lost`` = published - recorded: 0 in lockstep, counted drops in realtime).

Exit codes: 0 the run completed, 1 the robot fell, 2 bad usage, 3 a node died while the graph
should run, 4 the graph did not come up or the run exceeded ``--timeout-s``, 130 SIGINT, 143 SIGTERM.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

import yaml

import msgs_schema
from anymal_lqr.errors import AnymalLqrError, ConfigError
from anymal_lqr.params import DEFAULT_PARAMS_PATH, load_parameter_file, locomotion_parameters
from anymal_lqr.planning.gait import GaitName
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.sim.loop import CommandLimits
from anymal_lqr.sim.metrics import LocomotionMetrics
from nodes.bag_recorder import PUBLISHED_PREFIX, BagRecorder, RecordConfig
from nodes.cli_args import parse_finite_numbers

PROG = "anymal-lqr-launch"
DEFAULT_LAUNCH_FILE = DEFAULT_PARAMS_PATH.with_name("launch.yaml")
MODES = msgs_schema.MODES
MAX_DOMAIN_ID = 232  # Fast DDS port mapping limit
LAUNCHABLE_NODES = msgs_schema.NODE_NAMES + msgs_schema.OPTIONAL_NODE_NAMES

EXIT_OK = 0
EXIT_FELL = 1
EXIT_USAGE = 2
EXIT_NODE_DIED = 3
EXIT_TIMEOUT = 4
EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM

SIGINT_GRACE_S = 5.0
SIGTERM_GRACE_S = 2.0
FINAL_DIAGNOSTICS_WAIT_S = 1.0
LOST_FINAL_STATE_WAIT_S = 0.5  # /clock reached the end but the last state never arrived (realtime drops)
SUPERVISE_PERIOD_S = 0.05
PROGRESS_PERIOD_S = 0.1
RECORDER_QUEUE_DEPTH = 1000
REALTIME_SAMPLE_PERIOD_S = 0.1
"""Realtime: the launcher's metrics sample the state and command at 10 Hz of wall time."""

# Started as ``python -c BOOTSTRAP PARENT_PID -m nodes.main ...``: asks the kernel to SIGKILL the node if
# the launcher dies without cleaning up (even by SIGKILL), then becomes the node by exec (same pid).
_BOOTSTRAP = """\
import ctypes, os, signal, sys
try:
    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
except (OSError, AttributeError):
    pass
if os.getppid() != int(sys.argv[1]):
    sys.exit(1)
os.execv(sys.executable, [sys.executable, *sys.argv[2:]])
"""


class LaunchError(AnymalLqrError):
    """Bad launcher input (option, launch file, parameter file); the message names the field."""


# ---------------------------------------------------------------------------------------------- launch file
@dataclass(frozen=True)
class NodeEntry:
    """One node process of the launch description.

    Attributes:
        name: graph node name (``msgs_schema.NODE_NAMES``, or ``OPTIONAL_NODE_NAMES``: bridge).
        ros_args: extra ROS arguments, after ``--params-file`` and before the launcher's ``-p`` options.
        use_sim_time: pass ``-p use_sim_time:=true`` (false for a clock source, whose timers need wall time).
        wait_for_previous: start only once every node listed before it publishes all its schema topics.
        respawn: restart the node when it dies, up to ``respawn_max`` times (like ``ros2 launch``'s
            ``respawn=True``); otherwise (the default) a dying node stops the graph (fail-fast).
        respawn_max: how many restarts ``respawn`` allows before the graph is stopped.
    """

    name: str
    ros_args: tuple[str, ...] = ()
    use_sim_time: bool = True
    wait_for_previous: bool = False
    respawn: bool = False
    respawn_max: int = 3


@dataclass(frozen=True)
class LaunchDescription:
    nodes: tuple[NodeEntry, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n.name for n in self.nodes)

    def with_bridge(self, ros_args: tuple[str, ...] = ()) -> LaunchDescription:
        """This description with the bridge started just before the emulator (kept if already listed; the
        ``ros_args`` are appended to its entry)."""
        if "bridge" in self.names:
            return LaunchDescription(tuple(
                replace(e, ros_args=e.ros_args + ros_args) if e.name == "bridge"
                else e for e in self.nodes))
        entries = list(self.nodes)
        at = self.names.index("emulator") if "emulator" in self.names else len(entries)
        entries.insert(at, NodeEntry("bridge", ros_args))
        return LaunchDescription(tuple(entries))

    @classmethod
    def load(cls, path: str | Path) -> LaunchDescription:
        path = Path(path)
        try:
            raw = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise LaunchError(f"--launch-file {path}: {exc}") from None
        if not isinstance(raw, dict) or not isinstance(raw.get("nodes"), list) or not raw["nodes"]:
            raise LaunchError(f"--launch-file {path}: expected a mapping with a non-empty list 'nodes'")
        unknown_top = set(raw) - {"nodes"}
        if unknown_top:
            raise LaunchError(f"--launch-file {path}: unknown keys {sorted(unknown_top)}")
        entries: list[NodeEntry] = []
        for i, item in enumerate(raw["nodes"]):
            where = f"--launch-file {path}: nodes[{i}]"
            if not isinstance(item, dict) or "name" not in item:
                raise LaunchError(f"{where} must be a mapping with a 'name'")
            unknown = set(item) - {"name", "ros_args", "use_sim_time", "wait_for_previous", "respawn", "respawn_max"}
            if unknown:
                raise LaunchError(f"{where} has unknown keys {sorted(unknown)}")
            name = item["name"]
            if name not in LAUNCHABLE_NODES:
                raise LaunchError(f"{where}.name={name!r} is not one of {LAUNCHABLE_NODES}")
            if name in (e.name for e in entries):
                raise LaunchError(f"{where}.name={name!r} is listed twice")
            ros_args = item.get("ros_args") or []
            if not isinstance(ros_args, list) or not all(isinstance(a, str | int | float) for a in ros_args):
                raise LaunchError(f"{where}.ros_args={ros_args!r} must be a list of strings")
            flags = {}
            for key, default in (("use_sim_time", True), ("wait_for_previous", False), ("respawn", False)):
                flags[key] = item.get(key, default)
                if not isinstance(flags[key], bool):
                    raise LaunchError(f"{where}.{key}={flags[key]!r} must be true or false")
            respawn_max = item.get("respawn_max", 3)
            if isinstance(respawn_max, bool) or not isinstance(respawn_max, int) or not 0 <= respawn_max <= 100:
                raise LaunchError(f"{where}.respawn_max={respawn_max!r} must be an integer in 0..100")
            if flags["respawn"] and name == "emulator":
                raise LaunchError(f"{where}: the emulator cannot respawn (a new one would restart the simulation)")
            entries.append(NodeEntry(name, tuple(str(a) for a in ros_args), respawn_max=respawn_max, **flags))
        return cls(tuple(entries))


# ---------------------------------------------------------------------------------------------- options
def parse_command(text: str, limits: CommandLimits | None = None) -> VelocityCommand:
    """``VX,VY,YAW_RATE`` -> ``VelocityCommand``; raises ``LaunchError`` naming the bad field."""
    limits = limits or CommandLimits()
    values = parse_finite_numbers("--cmd", text, ("vx", "vy", "yaw_rate"), LaunchError)
    command = VelocityCommand(*values)
    try:
        limits.check(command)
    except ConfigError as exc:
        raise LaunchError(f"--cmd {str(exc).removeprefix('command.')}") from None
    return command


@dataclass(frozen=True)
class LaunchConfig:
    """The validated options of one launch."""

    mode: str
    duration_s: float
    command: VelocityCommand
    gait: str | None  # None: the parameter file's
    gait_resolved: str
    params_path: Path
    launch: LaunchDescription
    seed: int
    report_path: Path | None
    domain_id: int | None  # None: ROS_DOMAIN_ID, else a free one from domain_coordinator
    timeout_s: float
    startup_timeout_s: float
    quiet: bool
    control_period_s: float
    real_time_factor: float = 1.0
    max_catch_up_s: float = 0.0
    record: RecordConfig | None = None  # --record: the bag to write

    @property
    def total_cycles(self) -> int:
        return int(round(self.duration_s / self.control_period_s))

    @property
    def period_ns(self) -> int:
        return int(round(self.control_period_s * 1e9))


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends ``(default: X)`` unless the help already states the default or there is none."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (
            "default" in text
            or action.default is None
            or action.default is False
            or action.default == argparse.SUPPRESS
        ):
            return text
        return super()._get_help_string(action) or text


def build_parser() -> argparse.ArgumentParser:
    limits = CommandLimits()
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Launch the anymal_lqr ROS 2 node graph (emulator, footstep_mpc, trajectory_generator, "
        "controller) as separate processes, record the run from its topics and print a JSON report "
        "(the fields of `anymal-lqr run`, plus real_time_factor, node_cycle_ms, node_stage_times_us and deadline_miss_rate).",
        epilog="Exit codes: 0 completed, 1 the robot fell, 2 bad usage, 3 a node died, 4 start-up or wall "
        "timeout, "
        "130 SIGINT, 143 SIGTERM. Node output goes to stderr prefixed with [name]; stdout carries only the "
        "report. A negative first value needs '=': --cmd=-0.3,0,0.",
        formatter_class=_HelpFormatter,
    )
    parser.add_argument(
        "--mode",
        choices=MODES,
        default="lockstep",
        help="lockstep: deterministic, sim time advances with each command; "
        "realtime: the emulator steps at 400 Hz of wall time",
    )
    parser.add_argument(
        "--duration", type=float, default=10.0, metavar="SIM_SECONDS", help="simulated time [s]"
    )
    parser.add_argument(
        "--cmd",
        default="0,0,0",
        metavar="VX,VY,YAW_RATE",
        help=f"fixed velocity command in the heading frame [m/s, m/s, rad/s]; |vx| <= "
        f"{limits.max_vx_mps}, |vy| <= {limits.max_vy_mps}, |yaw rate| <= {limits.max_yaw_rate_radps}",
    )
    parser.add_argument(
        "--gait",
        choices=[g.value for g in GaitName],
        default=None,
        help="gait (default: the parameter file's)",
    )
    parser.add_argument(
        "--params",
        type=Path,
        default=DEFAULT_PARAMS_PATH,
        metavar="PATH",
        help="ROS 2 parameter file given to every node",
    )
    parser.add_argument(
        "--launch-file",
        type=Path,
        default=DEFAULT_LAUNCH_FILE,
        metavar="PATH",
        help="launch description: the nodes, their start order and extra ROS args",
    )
    parser.add_argument(
        "--real-time-factor",
        type=float,
        default=1.0,
        metavar="F",
        help="realtime mode: simulated seconds per wall second of the emulator's physics clock, in [0.01, 1] "
        "(1 = hardware speed; e.g. 0.25 leaves CPU headroom on a loaded machine)",
    )
    parser.add_argument(
        "--max-catch-up-s",
        type=float,
        default=0.0,
        metavar="S",
        help="realtime mode: the emulator runs physics steps it is at most S late for back to back, so "
        "simulated time keeps the wall clock's pace as real hardware does (0: late steps are dropped, like "
        "a ROS timer's ticks, and the reached real_time_factor can fall below F)",
    )
    parser.add_argument(
        "--respawn",
        default="",
        metavar="NODE[,NODE]",
        help="restart these nodes when they die (as the launch file's respawn: true); the emulator "
        "cannot respawn (default: none, a dying node stops the graph)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="seed of the emulator's initial joint-angle perturbation",
    )
    parser.add_argument(
        "--report", type=Path, default=None, metavar="PATH", help="also write the JSON report here"
    )
    parser.add_argument(
        "--domain-id",
        type=int,
        default=None,
        metavar="N",
        help=f"ROS domain id 0..{MAX_DOMAIN_ID} (default: $ROS_DOMAIN_ID if set, else a free one "
        "reserved with domain_coordinator for the launcher's lifetime)",
    )
    parser.add_argument(
        "--timeout-s",
        type=float,
        default=None,
        metavar="S",
        help="wall-time limit of the whole launch (default: 60 + 20 * duration)",
    )
    parser.add_argument(
        "--startup-timeout-s",
        type=float,
        default=60.0,
        metavar="S",
        help="wall time for the graph to come up (every schema topic has its publishers)",
    )
    parser.add_argument(
        "--quiet", action="store_true", help="no progress bar and no launcher notes on stderr"
    )
    parser.add_argument(
        "--bridge",
        action="store_true",
        help="also run the zenoh bridge node (parameters: the 'bridge' section of --params), for "
        "`anymal-lqr operator --connect ...`; it listens on 127.0.0.1:7447 unless --bridge-param changes it",
    )
    parser.add_argument(
        "--bridge-param",
        action="append",
        default=[],
        metavar="NAME:=VALUE",
        help="override a bridge parameter, e.g. listen_endpoint:=tcp/127.0.0.1:7450 (repeatable; implies --bridge)",
    )
    parser.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="DIR",
        help="record the run into a new ROS 2 bag directory DIR (inspect it with `anymal-lqr bag info DIR`)",
    )
    parser.add_argument(
        "--record-storage",
        choices=("mcap", "sqlite3"),
        default="mcap",
        help="bag storage format of --record",
    )
    parser.add_argument(
        "--record-topics",
        default=None,
        metavar="TOPIC[,TOPIC]",
        help="topics --record writes (default: every topic of msgs_schema/topics.yaml)",
    )
    return parser


def parse_bridge_params(items: list[str]) -> tuple[str, ...]:
    """``NAME:=VALUE`` items -> ROS args; the name must be a declared bridge parameter."""
    from anymal_lqr.params import PARAMETER_SPECS

    names = [spec.name for spec in PARAMETER_SPECS["bridge"]]
    args: list[str] = []
    for item in items:
        name, sep, value = item.partition(":=")
        if not sep or name not in names:
            raise LaunchError(f"--bridge-param {item!r} must be NAME:=VALUE with NAME one of {names}")
        if name == "listen_endpoint":
            from anymal_lqr.remote.zenoh_link import check_endpoint

            check_endpoint(value, "--bridge-param listen_endpoint")
        # node-qualified: a plain -p does not override a value set in the file's bridge section
        args += ["-p", f"bridge:{name}:={value}"]
    return tuple(args)


def config_from_args(args: argparse.Namespace) -> LaunchConfig:
    """Validate everything before a process starts; ``LaunchError``/``AnymalLqrError`` name the bad field."""
    if not (math.isfinite(args.duration) and 0.0 < args.duration <= 3600.0):
        raise LaunchError(f"--duration={args.duration} must be in (0, 3600] s")
    command = parse_command(args.cmd)
    if not (math.isfinite(args.real_time_factor) and 0.01 <= args.real_time_factor <= 1.0):
        raise LaunchError(f"--real-time-factor={args.real_time_factor} must be in [0.01, 1]")
    if args.real_time_factor != 1.0 and args.mode != "realtime":
        raise LaunchError("--real-time-factor applies to --mode realtime only (lockstep runs as fast as it can)")
    if not (math.isfinite(args.max_catch_up_s) and 0.0 <= args.max_catch_up_s <= 1.0):
        raise LaunchError(f"--max-catch-up-s={args.max_catch_up_s} must be in [0, 1] s")
    if args.max_catch_up_s and args.mode != "realtime":
        raise LaunchError("--max-catch-up-s applies to --mode realtime only")
    if args.seed < 0:
        raise LaunchError(f"--seed={args.seed} must be >= 0")
    if args.domain_id is not None and not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        raise LaunchError(f"--domain-id={args.domain_id} must be in [0, {MAX_DOMAIN_ID}]")
    timeout_s = 60.0 + 20.0 * args.duration if args.timeout_s is None else args.timeout_s
    for name, value in (("--timeout-s", timeout_s), ("--startup-timeout-s", args.startup_timeout_s)):
        if not (math.isfinite(value) and value > 0):
            raise LaunchError(f"{name}={value} must be a positive number of seconds")
    params_path = args.params.resolve()
    if not params_path.is_file():
        raise LaunchError(f"--params {args.params} is not a file")
    params = locomotion_parameters(load_parameter_file(params_path), args.gait)
    launch = LaunchDescription.load(args.launch_file)
    if args.bridge or args.bridge_param:
        launch = launch.with_bridge(parse_bridge_params(args.bridge_param))
    respawn = [n.strip() for n in args.respawn.split(",") if n.strip()]
    for name in respawn:
        if name not in launch.names:
            raise LaunchError(f"--respawn {name!r} is not a node of the launch description {launch.names}")
        if name == "emulator":
            raise LaunchError("--respawn emulator: the emulator cannot respawn (a new one would restart the simulation)")
    if respawn:
        launch = LaunchDescription(tuple(replace(e, respawn=True) if e.name in respawn else e for e in launch.nodes))
    record = None
    if args.record is not None:
        from anymal_lqr.bags.storage import BagError

        try:
            record = RecordConfig.parse(args.record, args.record_storage, args.record_topics)
        except BagError as exc:
            raise LaunchError(f"--record: {exc}") from None
    elif args.record_topics is not None:
        raise LaunchError("--record-topics needs --record DIR")
    return LaunchConfig(
        mode=args.mode,
        duration_s=float(args.duration),
        command=command,
        gait=args.gait,
        gait_resolved=params.planner.gait.gait.value,
        params_path=params_path,
        launch=launch,
        seed=args.seed,
        report_path=args.report,
        domain_id=args.domain_id,
        timeout_s=timeout_s,
        startup_timeout_s=args.startup_timeout_s,
        quiet=args.quiet,
        control_period_s=params.emulator.control_period_s,
        real_time_factor=float(args.real_time_factor),
        max_catch_up_s=float(args.max_catch_up_s),
        record=record,
    )


def _float_param(value: float) -> str:
    text = repr(float(value))
    return text if ("." in text or "e" in text or "n" in text) else text + ".0"


def node_argv(entry: NodeEntry, config: LaunchConfig) -> list[str]:
    """The command line of one node process (what ``ros2 launch`` would run)."""
    argv = [
        sys.executable,
        "-m",
        "nodes.main",
        entry.name,
        "--ros-args",
        "--params-file",
        str(config.params_path),
        *entry.ros_args,
        "-p",
        f"mode:={config.mode}",
        "-p",
        f"use_sim_time:={'true' if entry.use_sim_time else 'false'}",
    ]
    if config.gait is not None:
        argv += ["-p", f"gait:={config.gait}"]
    if entry.name == "footstep_mpc":
        c = config.command
        argv += ["-p", f"command:=[{_float_param(c.vx)},{_float_param(c.vy)},{_float_param(c.yaw_rate)}]"]
    if entry.name == "emulator":
        # Start only once the launched subscribers of the state (per the schema), the launcher's recorder
        # and, when it records the topic, the bag recorder listen.
        schema = msgs_schema.load()

        def listeners(topic: str) -> int:
            recorded = config.record is not None and topic in config.record.topics
            return len(set(schema[topic].subscribers) & set(config.launch.names)) + 1 + int(recorded)

        argv += [
            "-p", f"seed:={config.seed}",
            "-p", f"real_time_factor:={_float_param(config.real_time_factor)}",
            "-p", f"realtime_max_catch_up_s:={_float_param(config.max_catch_up_s)}",
            "-p", f"min_state_subscribers:={listeners(msgs_schema.JOINT_STATES)}",
            "-p", f"min_odom_subscribers:={listeners(msgs_schema.ODOM)}",
        ]
    return argv


def resolve_domain_id(explicit: int | None, stack: contextlib.ExitStack) -> int:
    """--domain-id, else $ROS_DOMAIN_ID, else a free id domain_coordinator reserves while ``stack`` lives."""
    if explicit is not None:
        return explicit
    env = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if env:
        try:
            value = int(env)
        except ValueError:
            raise LaunchError(f"ROS_DOMAIN_ID={env!r} is not an integer") from None
        if not 0 <= value <= MAX_DOMAIN_ID:
            raise LaunchError(f"ROS_DOMAIN_ID={value} must be in [0, {MAX_DOMAIN_ID}]")
        return value
    import domain_coordinator

    return int(stack.enter_context(domain_coordinator.domain_id()))


# ---------------------------------------------------------------------------------------------- output
class Console:
    """Serialises stderr lines of the launcher and its node-output threads around the progress bar."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self._lock = threading.Lock()
        self._bar: Any = None

    def line(self, text: str) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.write(text, file=sys.stderr)
            else:
                sys.stderr.write(text + "\n")
                sys.stderr.flush()

    def note(self, text: str) -> None:
        if not self.quiet:
            self.line(f"{PROG}: {text}")

    def error(self, text: str) -> None:
        self.line(f"{PROG}: {text}")

    def open_bar(self, total_s: float, desc: str) -> None:
        if self.quiet or not sys.stderr.isatty():
            return  # a redrawn bar in a log file or pipe is noise
        from tqdm import tqdm

        with self._lock:
            self._bar = tqdm(
                total=total_s,
                desc=desc,
                unit="s",
                file=sys.stderr,
                leave=False,
                dynamic_ncols=True,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s sim "
                "[{elapsed}<{remaining}]",
            )

    def progress(self, sim_time_s: float) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.n = min(sim_time_s, self._bar.total)
                self._bar.refresh()

    def close_bar(self) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.close()
                self._bar = None


# ---------------------------------------------------------------------------------------------- processes
class NodeProcess:
    """One node process in its own session (process group), its output forwarded with a ``[name] `` prefix."""

    def __init__(self, entry: NodeEntry, argv: list[str], env: dict[str, str], console: Console) -> None:
        self.name = entry.name
        self.argv = argv
        self.clock_source = not entry.use_sim_time
        self.published: dict[str, int] | None = None  # the node's own counts, printed when it stops
        self.respawned = False  # a restart: its counts cover only its own life
        self.popen = subprocess.Popen(
            [sys.executable, "-c", _BOOTSTRAP, str(os.getpid()), *argv[1:]],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
            start_new_session=True,
            text=True,
            errors="replace",
            bufsize=1,
        )
        self._threads = [
            threading.Thread(
                target=self._pump, args=(stream, console), name=f"{self.name}-{label}", daemon=True
            )
            for label, stream in (("stdout", self.popen.stdout), ("stderr", self.popen.stderr))
        ]
        for thread in self._threads:
            thread.start()

    @property
    def pid(self) -> int:
        return self.popen.pid

    def _pump(self, stream: IO[str] | None, console: Console) -> None:
        if stream is None:
            return
        with contextlib.suppress(ValueError, OSError):
            for line in stream:
                text = line.rstrip()
                _, marker, counts = text.partition(PUBLISHED_PREFIX)
                if marker:
                    with contextlib.suppress(ValueError):
                        self.published = {str(k): int(v) for k, v in json.loads(counts).items()}
                console.line(f"[{self.name}] {text}")

    def poll(self) -> int | None:
        return self.popen.poll()

    def signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, sig)

    def join_output(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for thread in self._threads:
            thread.join(max(0.0, deadline - time.monotonic()))


def stop_processes(
    processes: list[NodeProcess],
    console: Console,
    interrupted: Callable[[], bool],
    idle: Callable[[float], None] | None = None,
) -> None:
    """SIGINT, up to ``SIGINT_GRACE_S``; then SIGTERM, up to ``SIGTERM_GRACE_S``; then SIGKILL.

    The ``use_sim_time`` nodes get SIGINT first and the clock source (the emulator) once they exited,
    or after half the grace: while it runs, its messages keep the others' executors waking up, so
    they see the signal even if their spin loop has no timeout. ``interrupted()`` true (a second
    Ctrl-C) skips straight to SIGKILL. ``idle(seconds)`` (default: sleep) runs while waiting, e.g. to
    keep a recorder's executor spinning.
    """
    pause = idle or time.sleep
    alive = [p for p in processes if p.poll() is None]
    if not alive:
        return
    consumers = [p for p in alive if not p.clock_source]
    sources = [p for p in alive if p.clock_source]

    def wait(group: list[NodeProcess], seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if all(p.poll() is not None for p in group):
                return True
            if interrupted():
                return False
            pause(0.02)
        return all(p.poll() is not None for p in group)

    for p in consumers:
        p.signal(signal.SIGINT)
    wait(consumers, SIGINT_GRACE_S / 2)
    for p in sources:
        p.signal(signal.SIGINT)
    if not wait(alive, SIGINT_GRACE_S / 2 if consumers else SIGINT_GRACE_S):
        for p in alive:
            if p.poll() is None:
                console.error(f"node {p.name} did not stop on SIGINT, sending SIGTERM")
                p.signal(signal.SIGTERM)
        if not wait(alive, SIGTERM_GRACE_S):
            for p in alive:
                if p.poll() is None:
                    console.error(f"node {p.name} did not stop on SIGTERM, sending SIGKILL")
                    p.signal(signal.SIGKILL)
    for p in alive:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.popen.wait(timeout=2.0)
        p.join_output(1.0)
        console.note(f"stopped {p.name} (exit code {p.poll()})")


# ---------------------------------------------------------------------------------------------- recorder
class RunRecorder:
    """The launcher's rclpy node: graph readiness and the run's metrics from the topics (no control logic)."""

    def __init__(self, context: Any, config: LaunchConfig) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node

        from nodes import conversions as cv

        self._cv = cv
        self.config = config
        self.node = Node("launcher", context=context, start_parameter_services=False)
        self.schema = msgs_schema.load()
        self.end_key = config.total_cycles * config.period_ns
        self.metrics = LocomotionMetrics(config.total_cycles)
        self.sim_time_s = 0.0  # from /clock (realtime: from the sampled states' stamps)
        self.clock_end_wall: float | None = None
        self.start_key: int | None = (
            None  # the state the run is timed from (first state, or its last re-send)
        )
        self.start_wall = 0.0
        self.last_key = -1  # last state recorded in the metrics
        self.first_key: int | None = None  # first state recorded in the metrics
        self.states_recorded = 0
        self.last_wall = 0.0
        self.bad_messages = 0
        self.diagnostics: dict[str, dict[str, float]] = {}
        self.diagnostics_wall: dict[str, float] = {}
        self._pending: dict[int, dict[str, Any]] = {}
        qos = {name: topic.qos(config.mode) for name, topic in self.schema.topics.items()}
        for profile in qos.values():
            profile.depth = max(profile.depth, RECORDER_QUEUE_DEPTH)  # a recorder keeps every message
        sub = self.node.create_subscription
        self._samplers: dict[str, Any] = {}
        if config.mode == "lockstep":
            sub(
                self.schema[msgs_schema.CLOCK].msg_class,
                msgs_schema.CLOCK,
                self._on_clock,
                qos[msgs_schema.CLOCK],
            )
            for topic in (msgs_schema.ODOM, msgs_schema.JOINT_STATES):
                sub(self.schema[topic].msg_class, topic, lambda m, t=topic: self._on_state(t, m), qos[topic])
            sub(
                self.schema[msgs_schema.JOINT_COMMAND].msg_class,
                msgs_schema.JOINT_COMMAND,
                self._on_command,
                qos[msgs_schema.JOINT_COMMAND],
            )
        else:
            # Realtime: the 400 Hz topics are sampled every REALTIME_SAMPLE_PERIOD_S of wall time (an
            # executor dispatch per message would take CPU from the nodes being measured, see
            # nodes.base.SampledCallbackGroup); the metrics then come from those states, and the
            # simulated time from their stamps (no /clock subscription either).
            from rclpy.clock import Clock, ClockType

            from nodes.base import SampledCallbackGroup, TopicSampler

            group = SampledCallbackGroup()
            for topic in (msgs_schema.ODOM, msgs_schema.JOINT_STATES, msgs_schema.JOINT_COMMAND):
                latest = self.schema[topic].qos(config.mode)
                latest.depth = 1
                self._samplers[topic] = TopicSampler(
                    sub(self.schema[topic].msg_class, topic, lambda _m: None, latest, callback_group=group))
            self.node.create_timer(REALTIME_SAMPLE_PERIOD_S, self._sample,
                                   clock=Clock(clock_type=ClockType.STEADY_TIME))
        sub(DiagnosticArray, msgs_schema.DIAGNOSTICS, self._on_diagnostics, qos[msgs_schema.DIAGNOSTICS])

    # -------------------------------------------------------------------- graph readiness
    def missing_topics(self, launched: tuple[str, ...]) -> list[str]:
        """Schema topics lacking some of their launched publishers (topics only teleop publishes: exempt)."""
        missing = []
        for name, topic in self.schema.topics.items():
            expected = len(set(topic.publishers) & set(launched))
            if expected and self.node.count_publishers(name) < expected:
                missing.append(name)
        return missing

    # -------------------------------------------------------------------- callbacks
    def _on_clock(self, msg: Any) -> None:
        self._sim_time_reached(self._cv.time_from_msg(msg.clock))

    def _sim_time_reached(self, time_s: float) -> None:
        self.sim_time_s = max(self.sim_time_s, time_s)
        if self.clock_end_wall is None and self.sim_time_s >= self.config.duration_s - 1e-9:
            self.clock_end_wall = time.monotonic()

    def _sample(self) -> None:
        """Realtime: the newest state and command (a state is complete once both of its messages are in)."""
        for topic, sampler in self._samplers.items():
            msg = sampler.take()
            if msg is None:
                continue
            if topic == msgs_schema.JOINT_COMMAND:
                self._on_command(msg)
            else:
                self._sim_time_reached(self._cv.time_from_msg(msg.header.stamp))
                self._on_state(topic, msg)

    def _on_state(self, topic: str, msg: Any) -> None:
        key = self._cv.stamp_key(msg.header.stamp)
        bucket = self._pending.setdefault(key, {})
        bucket[topic] = msg
        if len(bucket) < 2:
            while len(self._pending) > 64:
                self._pending.pop(min(self._pending))
            return
        del self._pending[key]
        now = time.monotonic()
        if self.last_key < 0 and (self.start_key is None or key <= self.start_key):
            # No step recorded yet: time the run from the newest (re-)send of the first state.
            self.start_key, self.start_wall = key, now
        # Realtime samples the state (10 Hz): the first one at or past the end closes the run, so the
        # reported sim_time_s is within one sample period past the duration there.
        past_end = key > self.end_key and not (self._samplers and self.last_key < self.end_key)
        if key == 0 or key <= self.last_key or past_end or self.finished:
            return  # state 0 is the initial state; the run's states are those reached after cycles 1..N
        try:
            state = self._cv.state_from_msgs(bucket[msgs_schema.JOINT_STATES], bucket[msgs_schema.ODOM])
        except self._cv.MessageError as exc:
            self.bad_messages += 1
            self.node.get_logger().error(f"ignoring state at {key / 1e9:.4f} s: {exc}")
            return
        if self.start_key is None:
            self.start_key, self.start_wall = key, now
        if self.first_key is None:
            self.first_key = key
        # Count cycles by stamp, so a state the launcher missed (it joined late, or realtime dropped one)
        # does not shift the second-half window of the mean velocities.
        self.metrics.cycles = key // self.config.period_ns - 1
        self.metrics.add_state(state)
        self.states_recorded += 1
        self.last_key, self.last_wall = key, now

    def _on_command(self, msg: Any) -> None:
        key = self._cv.stamp_key(msg.header.stamp)
        if key >= self.end_key or self.finished:
            return  # commands of cycles 0..N-1 drive the recorded states
        try:
            self.metrics.add_torque(self._cv.joints_from_msg(msg, "effort"))
        except self._cv.MessageError as exc:
            self.bad_messages += 1
            self.node.get_logger().error(f"ignoring joint command at {key / 1e9:.4f} s: {exc}")

    def _on_diagnostics(self, msg: Any) -> None:
        now = time.monotonic()
        for status in msg.status:
            if status.name not in self.config.launch.names:
                continue
            values: dict[str, float] = {}
            for kv in status.values:
                with contextlib.suppress(ValueError):
                    values[kv.key] = float(kv.value)
            self.diagnostics[status.name] = values
            self.diagnostics_wall[status.name] = now

    # -------------------------------------------------------------------- progress
    @property
    def run_time_s(self) -> float:
        """Simulated time reached: the newest /clock, or the last recorded state."""
        return max(self.sim_time_s, self.last_key / 1e9 if self.last_key > 0 else 0.0)

    @property
    def finished(self) -> bool:
        if self.metrics.fell or self.last_key >= self.end_key:
            return True
        return (
            self.clock_end_wall is not None
            and time.monotonic() - self.clock_end_wall > LOST_FINAL_STATE_WAIT_S
        )

    def report(self, wall_time_s: float, domain_id: int) -> dict[str, Any]:
        """The JSON report: ``anymal-lqr run``'s locomotion fields, plus graph timing."""
        cfg = self.config
        diag = self.diagnostics
        emulator, controller = diag.get("emulator", {}), diag.get("controller", {})
        mean = self.metrics.mean_heading_velocity
        rtf = math.nan
        if self.start_key is not None and self.last_key > self.start_key and self.last_wall > self.start_wall:
            rtf = (self.last_key - self.start_key) / 1e9 / (self.last_wall - self.start_wall)

        def percentiles(values: dict[str, float]) -> dict[str, float]:
            return {
                "median": values.get("cycle_ms_median", math.nan),
                "p99": values.get("cycle_ms_p99", math.nan),
                "cpu_median": values.get("cycle_cpu_ms_median", math.nan),
                "cpu_p99": values.get("cycle_cpu_ms_p99", math.nan),
            }

        def stages(values: dict[str, float]) -> dict[str, dict[str, float]]:
            """The node's ``<stage>_median`` / ``<stage>_p99`` diagnostics, per stage [us]."""
            names = [k.removesuffix("_median") for k in values if k.endswith("_us_median")]
            return {n: {"median": values[f"{n}_median"], "p99": values.get(f"{n}_p99", math.nan)} for n in names}

        def count(values: dict[str, float], key: str) -> int | None:
            value = values.get(key, math.nan)
            return int(value) if math.isfinite(value) else None

        watchdog = emulator.get("watchdog_engaged_at_s", math.nan)
        report = {
            "fell": self.metrics.fell,
            "sim_time_s": max(self.last_key, 0) / 1e9,
            "mean_vx": float(mean[0]),
            "mean_vy": float(mean[1]),
            "mean_yaw_rate": float(mean[2]),
            "min_base_height_m": self.metrics.min_base_height_m,
            "max_abs_torque_nm": self.metrics.max_abs_torque_nm,
            "max_friction_ratio": controller.get("max_friction_ratio", math.nan),
            "max_stance_slip_m": emulator.get("max_stance_slip_m", math.nan),
            "control_cycle_ms": percentiles(controller),
            "qp_failures": count(controller, "qp_failures"),
            "lqr_failures": count(controller, "lqr_failures"),
            "cycles": self.metrics.cycles,
            "states_recorded": self.states_recorded,
            "real_time_factor": rtf,
            "deadline_miss_rate": emulator.get("deadline_miss_rate", math.nan),
            "deadline_misses": count(emulator, "deadline_misses"),
            "watchdog_engaged_at_s": watchdog,
            "node_cycle_ms": {name: percentiles(diag[name]) for name in cfg.launch.names if name in diag},
            "node_stage_times_us": {name: stages(diag[name]) for name in cfg.launch.names if name in diag},
            "bridge": diag.get("bridge") if "bridge" in cfg.launch.names else None,
            "mode": cfg.mode,
            "command": {"vx": cfg.command.vx, "vy": cfg.command.vy, "yaw_rate": cfg.command.yaw_rate},
            "gait": cfg.gait_resolved,
            "seed": cfg.seed,
            "domain_id": domain_id,
            "wall_time_s": wall_time_s,
        }
        return _json_safe(report)


def _json_safe(value: Any) -> Any:
    """NaN/inf -> null, so the report is strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


# ---------------------------------------------------------------------------------------------- launcher
class GraphStopped(Exception):
    """Ends the launch early with ``exit_code``; ``message`` goes to stderr."""

    def __init__(self, exit_code: int, message: str) -> None:
        super().__init__(message)
        self.exit_code = exit_code
        self.message = message


_LIVE: list[NodeProcess] = []


def _kill_leftovers() -> None:
    """atexit guard: no node outlives the launcher."""
    for p in _LIVE:
        p.signal(signal.SIGKILL)


atexit.register(_kill_leftovers)


class Launcher:
    def __init__(self, config: LaunchConfig, domain_id: int) -> None:
        self.config = config
        self.domain_id = domain_id
        self.console = Console(config.quiet)
        self.processes: list[NodeProcess] = []
        self._signal: int | None = None
        self.respawns: dict[str, int] = {}
        """Restarts per node (launch description ``respawn``), reported as ``respawns``."""
        self._signals_seen = 0
        self._started_wall = time.monotonic()
        self._last_supervise = 0.0
        self.bag: BagRecorder | None = None

    # -------------------------------------------------------------------- signals
    @contextlib.contextmanager
    def _signals(self) -> Iterator[None]:
        def handler(signum: int, _frame: Any) -> None:
            self._signals_seen += 1
            if self._signal is None:
                self._signal = signum

        previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in previous.items():
                signal.signal(s, h)

    # -------------------------------------------------------------------- main
    def run(self) -> tuple[int, dict[str, Any] | None]:
        """Start, record and stop the graph: (exit code, report or None if the run did not complete)."""
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        cfg = self.config
        report: dict[str, Any] | None = None
        code = EXIT_OK
        with self._signals():
            context = Context()
            rclpy.init(
                context=context, domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO
            )
            recorder = RunRecorder(context, cfg)
            self.recorder = recorder
            if cfg.record is not None:
                try:
                    self.bag = BagRecorder(context, cfg.record, cfg.mode)
                except AnymalLqrError as exc:
                    recorder.node.destroy_node()
                    context.try_shutdown()
                    self.console.error(f"--record: {exc}")
                    return EXIT_USAGE, None
            self.executor = SingleThreadedExecutor(context=context)
            self.executor.add_node(recorder.node)
            if self.bag is not None:
                self.executor.add_node(self.bag.node)
            try:
                try:
                    self.console.note(
                        f"domain id {self.domain_id}, mode {cfg.mode}, gait {cfg.gait_resolved}, "
                        f"command {cfg.command}, {cfg.duration_s:g} s"
                    )
                    self._start_graph()
                    self._record()
                    report = recorder.report(time.monotonic() - self._started_wall, self.domain_id)
                    report["respawns"] = dict(self.respawns)
                    code = EXIT_FELL if recorder.metrics.fell else EXIT_OK
                except GraphStopped as stop:
                    self.console.close_bar()
                    self.console.error(stop.message)
                    code = stop.exit_code
                finally:
                    self.console.close_bar()
                    stop_processes(self.processes, self.console, lambda: self._signals_seen > 1,
                                   idle=self._spin_for if self.bag is not None else None)
                    if self.bag is not None:
                        recording = self._close_bag()
                        if report is not None:
                            report["recording"] = recording
            finally:
                if self.bag is not None:
                    self.bag.close()  # idempotent; closes the bag if stopping failed half-way
                self.executor.shutdown(timeout_sec=1.0)
                recorder.node.destroy_node()
                context.try_shutdown()
        return code, report

    # -------------------------------------------------------------------- bag
    def _spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self.executor.spin_once(timeout_sec=remaining)

    def _close_bag(self) -> dict[str, Any]:
        """Drain what is still queued (``BagRecorder.drain``), close the bag, and compare its counts with
        the nodes' own (None where a node did not report, e.g. it was killed)."""
        assert self.bag is not None
        self.bag.drain(self._spin_for)
        self.bag.close()
        recorded = self.bag.counts
        schema = msgs_schema.load()
        topics: dict[str, dict[str, int | None]] = {}
        for name, count in recorded.items():
            publishers = [p for p in self.processes if p.name in schema[name].publishers]
            published: int | None = None
            if any(p.respawned for p in publishers):
                published = None  # the killed process's counts are unknown
            elif publishers and all(p.published is not None for p in publishers):
                published = sum((p.published or {}).get(name, 0) for p in publishers)
            elif not publishers:
                published = 0 if count == 0 else None  # e.g. /cmd_vel from a teleop outside the launch
            topics[name] = {
                "published": published,
                "recorded": count,
                "lost": None if published is None else published - count,
            }
        lost = [t["lost"] for t in topics.values()]
        total_lost = None if any(v is None for v in lost) else sum(v for v in lost if v is not None)
        cfg = self.bag.config
        self.console.note(
            f"recorded {sum(recorded.values())} messages on {len(recorded)} topics to {cfg.path} ({cfg.storage}); "
            + (f"lost {total_lost} (published - recorded)" if total_lost is not None
               else "published counts incomplete (a node did not report them)")
        )
        return {"path": str(cfg.path), "storage": cfg.storage, "topics": topics, "lost_total": total_lost}

    # -------------------------------------------------------------------- phases
    def _tick(self, timeout_s: float = 0.02) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)
        now = time.monotonic()
        if now - self._last_supervise >= SUPERVISE_PERIOD_S:
            self._last_supervise = now
            self._supervise()

    def _supervise(self) -> None:
        if self._signal is not None:
            name = signal.Signals(self._signal).name
            raise GraphStopped(128 + self._signal, f"received {name}, stopping the graph")
        for i, p in enumerate(self.processes):
            code = p.poll()
            if code is None:
                continue
            entry = next(e for e in self.config.launch.nodes if e.name == p.name)
            done = self.respawns.get(p.name, 0)
            if not entry.respawn or done >= entry.respawn_max:
                limit = f" after {done} respawns (respawn_max {entry.respawn_max})" if entry.respawn else ""
                raise GraphStopped(EXIT_NODE_DIED, f"node {p.name} died (exit code {code}){limit}")
            self.respawns[p.name] = done + 1
            self.console.note(f"node {p.name} died (exit code {code}); respawning ({done + 1}/{entry.respawn_max})")
            p.join_output(1.0)
            env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain_id), PYTHONUNBUFFERED="1")
            try:
                process = NodeProcess(entry, p.argv, env, self.console)
            except OSError as exc:
                raise GraphStopped(EXIT_NODE_DIED, f"could not respawn node {p.name}: {exc}") from None
            process.respawned = True
            self.processes[i] = process
            _LIVE.append(process)
            self.console.note(f"started {entry.name} pid {process.pid} (respawn {done + 1})")
        elapsed = time.monotonic() - self._started_wall
        if elapsed > self.config.timeout_s:
            raise GraphStopped(
                EXIT_TIMEOUT,
                f"timed out after {elapsed:.1f} s of wall time (--timeout-s "
                f"{self.config.timeout_s:g}) at sim time {self.recorder.run_time_s:.3f} s",
            )

    def _wait_for_publishers(self, launched: tuple[str, ...], deadline: float, what: str) -> None:
        missing = self.recorder.missing_topics(launched)
        last_check = time.monotonic()
        while missing:
            if time.monotonic() > deadline:
                raise GraphStopped(
                    EXIT_TIMEOUT,
                    f"{what} not up within --startup-timeout-s "
                    f"{self.config.startup_timeout_s:g}: no publisher yet on {', '.join(missing)}",
                )
            self._tick(0.05)
            if time.monotonic() - last_check > 0.1:
                last_check = time.monotonic()
                missing = self.recorder.missing_topics(launched)

    def _start_graph(self) -> None:
        cfg = self.config
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain_id), PYTHONUNBUFFERED="1")
        deadline = self._started_wall + cfg.startup_timeout_s
        started: list[str] = []
        for entry in cfg.launch.nodes:
            if entry.wait_for_previous and started:
                self._wait_for_publishers(tuple(started), deadline, f"nodes {', '.join(started)}")
            self._supervise()
            try:
                process = NodeProcess(entry, node_argv(entry, cfg), env, self.console)
            except OSError as exc:
                raise GraphStopped(EXIT_NODE_DIED, f"could not start node {entry.name}: {exc}") from None
            self.processes.append(process)
            _LIVE.append(process)
            started.append(entry.name)
            self.console.note(f"started {entry.name} pid {process.pid}")
        self._wait_for_publishers(cfg.launch.names, deadline, "the graph")
        topics = sum(
            1 for t in msgs_schema.load().topics.values() if set(t.publishers) & set(cfg.launch.names)
        )
        self.console.note(
            f"graph running: {topics} topics have their publishers "
            f"({time.monotonic() - self._started_wall:.1f} s)"
        )

    def _record(self) -> None:
        cfg, rec = self.config, self.recorder
        self.console.open_bar(cfg.duration_s, f"{cfg.mode} {cfg.gait_resolved}")
        last_progress = 0.0
        while not rec.finished:
            self._tick()
            now = time.monotonic()
            if now - last_progress > PROGRESS_PERIOD_S:
                last_progress = now
                self.console.progress(rec.run_time_s)
        self.console.progress(rec.run_time_s)
        self.console.close_bar()
        if rec.first_key is not None and rec.first_key > cfg.period_ns:
            self.console.note(
                f"recording started at t={rec.first_key / 1e9:.4f} s: the emulator started before "
                f"it matched the launcher's subscriptions ({rec.first_key // cfg.period_ns - 1} "
                "states missed)"
            )
        if rec.last_key < rec.end_key and not rec.metrics.fell:
            self.console.error(
                f"the state of t={cfg.duration_s:g} s never arrived; last recorded state "
                f"t={max(rec.last_key, 0) / 1e9:.4f} s"
            )
        # Final diagnostics: one message of every node sent after the end (each covers its whole run).
        end = time.monotonic()
        while time.monotonic() - end < FINAL_DIAGNOSTICS_WAIT_S:
            if all(rec.diagnostics_wall.get(n, 0.0) > end for n in cfg.launch.names):
                break
            self._tick()
        stale = [n for n in cfg.launch.names if rec.diagnostics_wall.get(n, 0.0) <= end]
        if stale:
            self.console.note(
                f"no final diagnostics from {', '.join(stale)} within {FINAL_DIAGNOSTICS_WAIT_S:g} s; "
                "reporting their latest"
            )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        config = config_from_args(args)
    except AnymalLqrError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    with contextlib.ExitStack() as stack:
        try:
            domain_id = resolve_domain_id(config.domain_id, stack)
        except LaunchError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        code, report = Launcher(config, domain_id).run()
    if report is not None:
        text = json.dumps(report, indent=2)
        print(text, flush=True)
        if config.report_path is not None:
            config.report_path.parent.mkdir(parents=True, exist_ok=True)
            config.report_path.write_text(text + "\n")
        if report["fell"]:
            print(f"{PROG}: the robot fell at t={report['sim_time_s']:.3f} s", file=sys.stderr)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
