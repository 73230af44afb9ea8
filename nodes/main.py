"""``anymal-lqr-node NAME [--ros-args ...]``: run one node of the graph, as ``ros2 run`` would.

NAME is one of emulator, footstep_mpc, trajectory_generator, controller, or the optional bridge (zenoh link to
``anymal-lqr operator``), state_estimator (with ``state_source: estimator``) and viewer (plan markers, Foxglove). Parameters come from
``--ros-args --params-file params/anymal_lqr.yaml -p name:=value``. Exit codes: 0 after a clean
shutdown (Ctrl-C, SIGTERM), 2 for bad usage, an invalid or unknown parameter (the message names it) or a missing robot model.
"""

from __future__ import annotations

import gc
import json
import signal
import sys
import threading
import time

SHUTDOWN_FLUSH_S = 1.0
"""At most this long, in all, for every reader to acknowledge a stopping node's last messages (the wait ends at
once when they have). 0.1 s lost a lockstep bag its last reference in CI, whose recorder was starved of CPU by a
realtime SCHED_FIFO graph beside it; the launcher's SIGINT grace (2.5-5 s) leaves room."""
USAGE = "usage: anymal-lqr-node {emulator,footstep_mpc,trajectory_generator,controller,bridge,state_estimator,viewer} [--ros-args ...]"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        print(__doc__)
        return 0 if argv else 2
    name, ros_args = argv[0], argv[1:]
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    from anymal_lqr.errors import AnymalLqrError
    from nodes.bag_recorder import PUBLISHED_PREFIX
    from nodes.graph import NODE_CLASSES, OPTIONAL_NODE_CLASSES

    classes = {**NODE_CLASSES, **OPTIONAL_NODE_CLASSES}
    if name not in classes:
        print(f"anymal-lqr-node: unknown node {name!r}\n{USAGE}", file=sys.stderr)
        return 2
    rclpy.init(args=["anymal-lqr-node", *ros_args], signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    # The handlers only set a flag: a Python handler runs between bytecodes, so shutting rclpy down from it
    # broke the callback in progress (RCLError tracebacks, exit 1), and a node blocked in an untimed wait
    # (no timer, no traffic) never ran it at all. The spin loop below polls the flag every 0.1 s.
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        node = classes[name]()
    except AnymalLqrError as exc:  # NodeStartupError (a parameter), ModelError (the robot model), ...
        print(f"anymal-lqr-node: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    # The start-up objects (robot model, MuJoCo, Pinocchio, rclpy: some 60k) leave the cyclic GC: a full
    # collection over them took 66 ms here, longer than the emulator's 50 ms watchdog, and came every few
    # seconds in realtime mode. What the cycles allocate is still collected.
    gc.collect()
    gc.freeze()
    node.prioritise_process()  # realtime: the node's SCHED_FIFO priority (realtime_priority) for all its threads
    if getattr(node, "mode", None) == "lockstep" and not getattr(node, "uses_samplers", False):
        # rclpy's C++ events executor: its dispatch made a 10 s lockstep trot 1.3x as fast (real-time
        # factor 0.136 -> 0.178, same results). Realtime, and a node that samples in lockstep too (the
        # viewer), keep the Python executor: the samplers (nodes.sampling.SampledCallbackGroup) hide their
        # subscriptions through Executor.can_execute, which the events executor does not consult, so it
        # would take their messages itself.
        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.stop_realtime_loops()  # no publishing after the counts below
        # rmw_fastrtps publishes asynchronously: give its sender thread a moment to put the last messages on
        # the wire before the writers are destroyed (returns early once every reader acknowledged them).
        deadline = time.monotonic() + SHUTDOWN_FLUSH_S
        for publisher in node.publishers:
            publisher.wait_for_all_acked(Duration(nanoseconds=max(int((deadline - time.monotonic()) * 1e9), 0)))
        # The publisher-side counts, once no callback can publish any more (the launcher's recorder checks
        # its bag against them).
        print(f"anymal-lqr-node: {PUBLISHED_PREFIX}{json.dumps(node.published, sort_keys=True)}", flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
        gc.unfreeze()  # let the start-up objects go at exit (frozen, nanobind reported them as leaked)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
