"""``anymal-lqr-teleop``: command the running graph from a script or a keyboard.

Publishes, with the QoS of ``msgs_schema/topics.yaml``:

* /cmd_vel (geometry_msgs/Twist, heading frame): ``linear.x`` forward and ``linear.y`` leftward base
  velocity [m/s] in the heading frame (the base frame turned about the vertical only: x is the base's
  heading projected on the ground, z is up), ``angular.z`` yaw rate about the vertical [rad/s]; all
  other fields are 0. footstep_mpc clamps it to the command limits, ramps it, and falls back to zero
  when the newest /cmd_vel is older than its ``cmd_timeout_s`` (0.5 s), so teleop republishes at 20 Hz.
* /gait (std_msgs/String, latched): trot, pace or stand.
* /emulator/push (geometry_msgs/WrenchStamped, frame odom): a force on the base [N] that the emulator
  applies for its ``push_duration_s``.

One-shot options (``--vx/--vy/--yaw-rate``, ``--gait``, ``--push``) run in the order gait, push,
velocity and exit; without any of them and with a terminal on stdin, keyboard mode starts. Values
that are not finite or beyond the command limits are refused (exit 2, naming the field).

Exit codes: 0 done, 1 nobody subscribed within ``--wait-s`` (the message was not delivered),
2 bad usage, 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import os
import select
import sys
import time
from dataclasses import dataclass

import msgs_schema
from anymal_lqr.errors import AnymalLqrError
from anymal_lqr.planning.gait import GaitName
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.remote.keyboard import KEY_PUSH_FORCE_N, KEYS_HELP, KeyState, apply_key, raw_terminal
from anymal_lqr.sim.loop import CommandLimits
from nodes.tools.cli_args import parse_finite_numbers

PROG = "anymal-lqr-teleop"
MAX_DOMAIN_ID = 232
EXIT_OK, EXIT_UNDELIVERED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130



class TeleopError(AnymalLqrError):
    """Bad teleop input; the message names the option and its value."""


# ---------------------------------------------------------------------------------------------- validation
def check_command(command: VelocityCommand, limits: CommandLimits | None = None) -> VelocityCommand:
    """Refuse a command beyond ``CommandLimits`` (``VelocityCommand`` already refuses non-finite values);
    ``TeleopError`` names the option."""
    try:
        (limits or CommandLimits()).check(command)
    except AnymalLqrError as exc:
        text = str(exc).removeprefix("command.")
        raise TeleopError("--" + text.replace("yaw_rate", "yaw-rate", 1)) from None
    return command


def parse_push(text: str) -> tuple[float, float, float]:
    """``FX,FY,FZ`` [N] -> a finite force; ``TeleopError`` names the component."""
    force = parse_finite_numbers("--push", text, ("fx", "fy", "fz"), TeleopError)
    return force[0], force[1], force[2]


@dataclass(frozen=True)
class TeleopConfig:
    command: VelocityCommand | None  # None: no velocity one-shot
    duration_s: float
    rate_hz: float
    gait: str | None
    push_n: tuple[float, float, float] | None
    domain_id: int | None
    wait_s: float

    @property
    def one_shot(self) -> bool:
        return self.command is not None or self.gait is not None or self.push_n is not None


def build_parser() -> argparse.ArgumentParser:
    limits = CommandLimits()
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Command the anymal_lqr graph: velocity on /cmd_vel (geometry_msgs/Twist), gait on "
        "/gait, pushes on /emulator/push. Twist semantics (heading frame: the base frame turned about the "
        "vertical only): linear.x = forward and linear.y = leftward velocity [m/s], angular.z = yaw rate "
        "about the vertical [rad/s], other fields 0. The graph drops a /cmd_vel older than 0.5 s, so "
        "velocities are republished at --rate-hz. Without one-shot options and on a terminal, keyboard "
        f"mode starts; keys: {KEYS_HELP}.",
        epilog="Exit codes: 0 done, 1 no subscriber within --wait-s, 2 bad usage, 130 interrupted. "
        "A negative first --push value needs '=': --push=-100,0,0.",
    )
    parser.add_argument(
        "--vx", type=float, default=None, help=f"one-shot forward velocity [m/s], |vx| <= {limits.max_vx_mps}"
    )
    parser.add_argument(
        "--vy",
        type=float,
        default=None,
        help=f"one-shot leftward velocity [m/s], |vy| <= {limits.max_vy_mps}",
    )
    parser.add_argument(
        "--yaw-rate",
        type=float,
        default=None,
        help=f"one-shot yaw rate [rad/s], |yaw rate| <= {limits.max_yaw_rate_radps}",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=1.0,
        help="how long the one-shot velocity is published before a zero Twist [s] (default: 1)",
    )
    parser.add_argument(
        "--rate-hz", type=float, default=20.0, help="velocity publishing rate [Hz] (default: 20)"
    )
    parser.add_argument(
        "--gait",
        choices=[g.value for g in GaitName],
        default=None,
        help="publish this gait once on /gait (latched) and wait until a subscriber has it",
    )
    parser.add_argument(
        "--push",
        default=None,
        metavar="FX,FY,FZ",
        help="publish one push on /emulator/push, force in the odom frame [N]",
    )
    parser.add_argument(
        "--domain-id",
        type=int,
        default=None,
        metavar="N",
        help="ROS domain id (default: $ROS_DOMAIN_ID, else 0)",
    )
    parser.add_argument(
        "--wait-s",
        type=float,
        default=5.0,
        help="wait at most this long for a subscriber of each topic [s] (default: 5)",
    )
    return parser


def config_from_args(args: argparse.Namespace) -> TeleopConfig:
    command = None
    if args.vx is not None or args.vy is not None or args.yaw_rate is not None:
        values = {"vx": args.vx or 0.0, "vy": args.vy or 0.0, "yaw_rate": args.yaw_rate or 0.0}
        for option, value in (("--vx", args.vx), ("--vy", args.vy), ("--yaw-rate", args.yaw_rate)):
            if value is not None and not math.isfinite(value):
                raise TeleopError(f"{option}={value} is not finite")
        command = check_command(VelocityCommand(**values))
    for option, value, high in (
        ("--duration", args.duration, 3600.0),
        ("--rate-hz", args.rate_hz, 1000.0),
        ("--wait-s", args.wait_s, 3600.0),
    ):
        if not (math.isfinite(value) and 0.0 < value <= high):
            raise TeleopError(f"{option}={value} must be in (0, {high:g}]")
    if args.domain_id is not None and not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        raise TeleopError(f"--domain-id={args.domain_id} must be in [0, {MAX_DOMAIN_ID}]")
    push = parse_push(args.push) if args.push is not None else None
    return TeleopConfig(command, args.duration, args.rate_hz, args.gait, push, args.domain_id, args.wait_s)


# ---------------------------------------------------------------------------------------------- ROS side
class Teleop:
    """The ``teleop`` node: three publishers with the schema's QoS, and bounded waits for subscribers."""

    def __init__(self, domain_id: int | None) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        self.schema = msgs_schema.load()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("teleop", context=self.context, start_parameter_services=False)
        self.pubs = {
            topic: self.node.create_publisher(self.schema[topic].msg_class, topic, self.schema[topic].qos())
            for topic in (msgs_schema.CMD_VEL, msgs_schema.GAIT, msgs_schema.PUSH)
        }

    def close(self) -> None:
        self.node.destroy_node()
        self.context.try_shutdown()

    def wait_for_subscriber(self, topic: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.pubs[topic].get_subscription_count() < 1:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def flush(self, topic: str, timeout_s: float = 1.0) -> bool:
        """Wait until every matched subscriber acknowledged what was published (reliable QoS)."""
        from rclpy.duration import Duration

        return bool(self.pubs[topic].wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9))))

    def twist(self, command: VelocityCommand) -> None:
        from nodes.wire.conversions import twist_from_command

        self.pubs[msgs_schema.CMD_VEL].publish(twist_from_command(command))

    def gait(self, gait: str) -> None:
        self.pubs[msgs_schema.GAIT].publish(self.schema[msgs_schema.GAIT].msg_class(data=gait))

    def push(self, force_n: tuple[float, float, float]) -> None:
        msg = self.schema[msgs_schema.PUSH].msg_class()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = self.schema.world_frame
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = force_n
        self.pubs[msgs_schema.PUSH].publish(msg)


def _note(text: str) -> None:
    print(f"{PROG}: {text}", file=sys.stderr, flush=True)


def run_one_shot(teleop: Teleop, config: TeleopConfig) -> int:
    """Gait, then push, then the velocity stream; exit 1 if one of them found no subscriber."""
    code = EXIT_OK
    if config.gait is not None:
        teleop.gait(config.gait)  # latched: a subscriber that matches later still receives it
        if teleop.wait_for_subscriber(msgs_schema.GAIT, config.wait_s) and teleop.flush(
            msgs_schema.GAIT, config.wait_s
        ):
            _note(f"gait {config.gait} delivered on {msgs_schema.GAIT}")
        else:
            _note(f"no subscriber received {msgs_schema.GAIT} within {config.wait_s:g} s")
            code = EXIT_UNDELIVERED
    if config.push_n is not None:
        if teleop.wait_for_subscriber(msgs_schema.PUSH, config.wait_s):
            teleop.push(config.push_n)
            teleop.flush(msgs_schema.PUSH)
            _note(f"push {list(config.push_n)} N published on {msgs_schema.PUSH}")
        else:
            _note(f"no subscriber on {msgs_schema.PUSH} within {config.wait_s:g} s; push not sent")
            code = EXIT_UNDELIVERED
    if config.command is not None:
        if not teleop.wait_for_subscriber(msgs_schema.CMD_VEL, config.wait_s):
            _note(f"no subscriber on {msgs_schema.CMD_VEL} within {config.wait_s:g} s; publishing anyway")
            code = EXIT_UNDELIVERED
        period = 1.0 / config.rate_hz
        start = time.monotonic()
        n = 0
        try:
            while time.monotonic() - start < config.duration_s:
                teleop.twist(config.command)
                n += 1
                time.sleep(max(0.0, start + n * period - time.monotonic()))
        finally:
            teleop.twist(VelocityCommand())
            teleop.flush(msgs_schema.CMD_VEL)
        _note(f"published {n} Twists {config.command} at {config.rate_hz:g} Hz, then a zero Twist")
    return code


# ---------------------------------------------------------------------------------------------- keyboard
def run_keyboard(teleop: Teleop, config: TeleopConfig) -> int:
    limits = CommandLimits()
    fd = sys.stdin.fileno()
    state = KeyState()
    period = 1.0 / config.rate_hz
    out = sys.stderr
    out.write(f"{PROG}: keyboard mode. {KEYS_HELP}\n")
    last_event = ""
    with raw_terminal(fd):
        try:
            next_tick = time.monotonic()
            while not state.quit:
                ready, _, _ = select.select([fd], [], [], max(0.0, next_tick - time.monotonic()))
                if ready:
                    for key in os.read(fd, 32).decode(errors="ignore"):
                        state, action = apply_key(state, key, limits)
                        if action == "gait" and state.gait is not None:
                            teleop.gait(state.gait)
                            last_event = f"gait {state.gait}"
                        elif action == "push":
                            teleop.push(KEY_PUSH_FORCE_N)
                            last_event = f"push {KEY_PUSH_FORCE_N[1]:g} N +y"
                if time.monotonic() >= next_tick:
                    teleop.twist(state.command)
                    next_tick += period
                    if next_tick < time.monotonic():
                        next_tick = time.monotonic() + period
                    c = state.command
                    subs = teleop.pubs[msgs_schema.CMD_VEL].get_subscription_count()
                    out.write(
                        f"\r\x1b[Kvx {c.vx:+.2f} m/s  vy {c.vy:+.2f} m/s  yaw rate {c.yaw_rate:+.2f} rad/s  "
                        f"gait {state.gait or '-'}  subscribers {subs}  {last_event}"
                    )
                    out.flush()
        except KeyboardInterrupt:
            pass
        finally:
            teleop.twist(VelocityCommand())
            teleop.flush(msgs_schema.CMD_VEL)
            out.write("\n")
            out.flush()
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args)
    except AnymalLqrError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not config.one_shot and not sys.stdin.isatty():
        print(
            f"{PROG}: error: nothing to do: give --vx/--vy/--yaw-rate, --gait or --push, or run it in a "
            "terminal for keyboard mode",
            file=sys.stderr,
        )
        return EXIT_USAGE
    teleop = Teleop(config.domain_id)
    try:
        return run_one_shot(teleop, config) if config.one_shot else run_keyboard(teleop, config)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    finally:
        teleop.close()


if __name__ == "__main__":
    raise SystemExit(main())
