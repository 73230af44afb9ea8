"""``anymal-lqr-node NAME [--ros-args ...]``: run one node of the graph, as ``ros2 run`` would.

NAME is one of emulator, footstep_mpc, trajectory_generator, controller. Parameters come from
``--ros-args --params-file params/anymal_lqr.yaml -p name:=value``. Exit codes: 0 after a clean
shutdown (Ctrl-C, SIGTERM), 2 for bad usage or an invalid parameter (the message names it).
"""

from __future__ import annotations

import signal
import sys

USAGE = "usage: anymal-lqr-node {emulator,footstep_mpc,trajectory_generator,controller} [--ros-args ...]"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        print(__doc__)
        return 0 if argv else 2
    name, ros_args = argv[0], argv[1:]
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from nodes.base import NodeStartupError
    from nodes.graph import NODE_CLASSES

    if name not in NODE_CLASSES:
        print(f"anymal-lqr-node: unknown node {name!r}\n{USAGE}", file=sys.stderr)
        return 2
    rclpy.init(args=["anymal-lqr-node", *ros_args], signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    signal.signal(signal.SIGINT, lambda *_: rclpy.try_shutdown())
    try:
        node = NODE_CLASSES[name]()
    except NodeStartupError as exc:
        print(f"anymal-lqr-node: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
