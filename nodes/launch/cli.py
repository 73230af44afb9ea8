"""``anymal-lqr-launch``'s command line: the options, their validation into a ``LaunchConfig``, and ``main``.

Every option is checked before a process starts (a bad one exits 2 naming the field). ``main`` picks the
ROS domain id, runs the ``Launcher``, prints the JSON report to stdout and, with ``--report``, writes it to
a file. Everything else (progress bar, node output, notes) goes to stderr.

Exit codes: 0 the run completed, 1 the robot fell, 2 bad usage, 3 a node died while the graph
should run, 4 the graph did not come up or the run exceeded ``--timeout-s``, 130 SIGINT, 143 SIGTERM.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from dataclasses import replace
from pathlib import Path

import msgs_schema
from anymal_lqr.errors import AnymalLqrError, ConfigError
from anymal_lqr.params import (
    DEFAULT_PARAMS_PATH,
    hardware_controller_parameters,
    load_parameter_file,
    locomotion_parameters,
)
from anymal_lqr.planning.gait import GaitName
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.runtime import strict_json
from anymal_lqr.sim.loop import CommandLimits
from nodes.launch.console import PROG
from nodes.launch.description import (
    DEFAULT_LAUNCH_FILE,
    LAYOUTS,
    LaunchConfig,
    LaunchDescription,
    LaunchError,
    auto_layout,
)
from nodes.launch.launcher import EXIT_USAGE, Launcher
from nodes.tools.bag_recorder import RecordConfig
from nodes.tools.cli_args import parse_finite_numbers

MODES = msgs_schema.MODES
MAX_DOMAIN_ID = 232  # Fast DDS port mapping limit
DEFAULT_FOXGLOVE_PORT = 8765  # Foxglove's own default
DEFAULT_FOXGLOVE_HOST = "127.0.0.1"


def _port(text: str) -> int:
    """argparse type of --foxglove PORT: a TCP port 1..65535."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port {text!r} is not an integer (a TCP port 1..65535)") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} is not a TCP port 1..65535")
    return port


def check_foxglove_address(host: str, port: int) -> None:
    """LaunchError naming ``host``:``port`` if the Foxglove server could not listen there (in use, or an address
    this machine does not have), before any node starts."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        raise LaunchError(f"--foxglove-host {host}: not an address of this machine ({exc})") from None
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        try:
            probe.bind(address)
        except OSError as exc:
            raise LaunchError(f"--foxglove {port}: cannot listen on {host}:{port} ({exc.strerror}); is another "
                              "server using it? Choose another port, e.g. --foxglove 8766") from None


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
        "controller; by default the last three composed in one container process), record the run from its topics and "
        "print a JSON report "
        "(the fields of `anymal-lqr run`, plus real_time_factor, node_cycle_ms, node_stage_times_us, "
        "node_skipped_states (per node, the 400 Hz states it processed and skipped), deadline_miss_rate and "
        "machine_speed (a fixed yardstick timed before the graph starts and after it stops: how fast the machine "
        "was)).",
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
        "--layout",
        choices=("auto", *LAYOUTS),
        default="auto",
        help="composed: the launch file's containers, i.e. the stack's nodes in one process and the emulator (the "
        "robot) in its own; processes: one process per node (debugging, isolation: a crash takes down one node, "
        "not the container); auto: composed in lockstep and with the state estimator, processes in realtime on "
        "the exact state, where a container's nodes share one Python interpreter and on a 2-core machine miss "
        "more deadlines (docs/composition.md)",
    )
    parser.add_argument(
        "--standalone",
        default="",
        metavar="NODE[,NODE]",
        help="run these nodes each in a process of their own, out of their container",
    )
    parser.add_argument(
        "--exclude",
        default="",
        metavar="NODE[,NODE]",
        help="do not launch these nodes: your own nodes stand in for them (same topics, msgs_schema); the "
        "emulator waits until they subscribe and publish",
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
        "--hardware", choices=["ideal", "anymal"], default=None,
        help="the emulator's hardware model: ideal (exact sensors, instant torque) or anymal (ANYmal B's IMU, "
             "encoders and series-elastic actuators, params hardware.*) (default: the parameter file's "
             "hardware_profile)")
    parser.add_argument(
        "--state-source", choices=list(msgs_schema.STATE_SOURCES), default=None,
        help="what the planner and controller read on /odom: ground_truth (the emulator's exact state) or "
             "estimator (adds the state_estimator node; the truth goes to /emulator/ground_truth/odom) "
             "(default: estimator with --hardware anymal, else the parameter file's state_source)")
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
        "--viewer",
        action="store_true",
        help=f"also run the viewer node: {msgs_schema.PLAN_MARKERS} (visualization_msgs/MarkerArray) live for rviz2, "
        "at its rate_hz (20 Hz of wall time)",
    )
    parser.add_argument(
        "--foxglove",
        nargs="?",
        const=DEFAULT_FOXGLOVE_PORT,
        default=None,
        type=_port,
        metavar="PORT",
        help=f"also run the viewer node with a Foxglove WebSocket server on PORT (default {DEFAULT_FOXGLOVE_PORT}): "
        "the robot, its transforms, the plan and commanded against measured velocity; open ws://HOST:PORT in "
        "Foxglove with docs/foxglove_layout.json (implies --viewer)",
    )
    parser.add_argument(
        "--foxglove-host",
        default=DEFAULT_FOXGLOVE_HOST,
        metavar="ADDR",
        help=f"address the Foxglove server listens on (default {DEFAULT_FOXGLOVE_HOST}, loopback only; 0.0.0.0 "
        "opens it to the network: anyone who reaches it sees the robot's data)",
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
    state_source = args.state_source or ("estimator" if args.hardware == "anymal" else params.state_source)
    if state_source == "estimator":
        launch = launch.with_estimator()
    elif "state_estimator" in launch.names:
        raise LaunchError(f"{args.launch_file} launches state_estimator but the state source is ground_truth: "
                          "use --state-source estimator (or state_source: estimator in --params)")
    if args.bridge or args.bridge_param:
        launch = launch.with_optional("bridge", parse_bridge_params(args.bridge_param))
    if args.foxglove is not None or args.viewer:
        # Node-qualified: a plain -p does not override a value of the parameter file's viewer section.
        viewer_args = ["-p", f"viewer:params_file:={params_path}"]
        if args.foxglove is not None:
            check_foxglove_address(args.foxglove_host, args.foxglove)
            viewer_args += ["-p", "viewer:foxglove:=true", "-p", f"viewer:foxglove_host:={args.foxglove_host}",
                            "-p", f"viewer:foxglove_port:={args.foxglove}"]
        launch = launch.with_optional("viewer", tuple(viewer_args), last=True)
    elif args.foxglove_host != DEFAULT_FOXGLOVE_HOST:
        raise LaunchError("--foxglove-host needs --foxglove [PORT]")
    excluded = tuple(n.strip() for n in args.exclude.split(",") if n.strip())
    for name in excluded:
        if name not in launch.names or name == "emulator":
            raise LaunchError(f"--exclude {name!r} is not a node of the launch description other than the emulator "
                              f"{tuple(n for n in launch.names if n != 'emulator')}")
    launch = launch.without(excluded)
    standalone = tuple(n.strip() for n in args.standalone.split(",") if n.strip())
    for name in standalone:
        if name not in launch.names:
            raise LaunchError(f"--standalone {name!r} is not a launched node {launch.names}")
    respawn = [n.strip() for n in args.respawn.split(",") if n.strip()]
    for name in respawn:
        if name not in launch.names:
            raise LaunchError(f"--respawn {name!r} is not a node of the launch description {launch.names}")
        if name == "emulator":
            raise LaunchError("--respawn emulator: the emulator cannot respawn (a new one would restart the "
                              "simulation)")
    if respawn:
        launch = replace(launch, nodes=tuple(replace(e,
                                                     respawn=True) if e.name in respawn else e for e in launch.nodes))
    record = None
    if args.record is not None:
        from anymal_lqr.bags.storage import BagError

        try:
            record = RecordConfig.parse(args.record, args.record_storage, args.record_topics, params_path)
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
        state_source=state_source,
        hardware=args.hardware,
        controller_overrides=(() if args.hardware is None else
                              tuple(hardware_controller_parameters(params, args.hardware).items())),
        layout=args.layout if args.layout != "auto" else auto_layout(args.mode, state_source),
        standalone=standalone,
        external=excluded,
    )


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
        text = strict_json(report)
        print(text, flush=True)
        if config.report_path is not None:
            config.report_path.parent.mkdir(parents=True, exist_ok=True)
            config.report_path.write_text(text + "\n")
        if report["fell"]:
            print(f"{PROG}: the robot fell at t={report['sim_time_s']:.3f} s", file=sys.stderr)
    return code
