"""The host of one or more graph nodes in one process: what ``rclcpp_components``' container is to its components.

A node class holds its parameters, topics and shell, nothing process-wide. The host owns the rest: ``rclpy.init``,
the signals, the executor, ``gc.freeze``, the realtime priority, the exit on a node's exception and the shutdown
flush. ``anymal-lqr-node NAME`` hosts one node that reads the process's ROS arguments (as ``ros2 run``); a
container (``anymal-lqr-node container NAME NODE --ros-args ... -- NODE ...``) hosts several, each with its own
arguments only (``Node(cli_args=..., use_global_arguments=False)``, as launch_ros gives a composable node), so
"one process per node" and "one container" build the same node classes from the same arguments.

What a container shares between its nodes is process-wide by nature and changes no result:
* one executor: rclpy's C++ events executor in lockstep (no node samples), the Python one otherwise;
* one /clock subscription (``share_clock``): every node's clock is set from it, as from its own;
* one decode of each state message (``nodes.wire.conversions.pinocchio_from_state``'s per-process cache).
* in realtime, one thread for every node's triggers (``nodes.shells.triggers.ProcessTriggers``), in data-flow order.
Messages between the nodes still go through rmw, so every other reader sees the same graph.
"""

from __future__ import annotations

import gc
import importlib
import json
import re
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any

SHUTDOWN_FLUSH_S = 1.0
"""At most this long, in all, for every reader to acknowledge a stopping node's last messages (the wait ends at
once when they have). 0.1 s lost a lockstep bag its last reference in CI, whose recorder was starved of CPU by a
realtime SCHED_FIFO graph beside it; the launcher's SIGINT grace (2.5-5 s) leaves room."""
EXIT_OK = 0
EXIT_NODE_RAISED = 1
EXIT_USAGE = 2
CONTAINER = "container"
"""``anymal-lqr-node container NAME ...``: the first argument that makes the process a container."""


PUBLISHED_PREFIX = "published messages per topic: "
"""Before the JSON of ``GraphNode.published`` in the line a node's host prints at shutdown (``published_line``):
the publisher-side counts the launcher compares the bag with."""
_PUBLISHED_LINE = re.compile(r"anymal-lqr-node: (\w+): " + re.escape(PUBLISHED_PREFIX) + r"(\{.*\})\s*$")


def published_line(node: str, counts: dict[str, int]) -> str:
    """``anymal-lqr-node: NODE: published messages per topic: {...}`` (one line per node of a process)."""
    return f"anymal-lqr-node: {node}: {PUBLISHED_PREFIX}{json.dumps(counts, sort_keys=True)}"


def parse_published_line(text: str) -> tuple[str, dict[str, int]] | None:
    """(node, counts) of a ``published_line`` anywhere in ``text`` (a forwarded line has a prefix), else None."""
    match = _PUBLISHED_LINE.search(text)
    if match is None:
        return None
    try:
        return match.group(1), {str(k): int(v) for k, v in json.loads(match.group(2)).items()}
    except (ValueError, AttributeError):
        return None


class HostUsageError(Exception):
    """A host command line that names no node, an unknown node or a plugin that cannot be loaded."""


@dataclass(frozen=True)
class NodeSpec:
    """One node a host builds.

    Attributes:
        name: the graph node name (``msgs_schema.NODE_NAMES`` or ``OPTIONAL_NODE_NAMES``).
        ros_args: the node's own ROS arguments (after ``--ros-args``); in a single-node process they are the
            process's (global) arguments.
        plugin: ``module:Class`` of a node class standing in for the stack's (e.g. a user's own), or None.
    """

    name: str
    ros_args: tuple[str, ...] = ()
    plugin: str | None = None

    def node_class(self) -> type:
        from nodes.shells.graph import NODE_CLASSES, OPTIONAL_NODE_CLASSES

        if self.plugin is None:
            classes = {**NODE_CLASSES, **OPTIONAL_NODE_CLASSES}
            if self.name not in classes:
                raise HostUsageError(f"unknown node {self.name!r}; one of {sorted(classes)} (or NAME=module:Class)")
            return classes[self.name]
        module_name, _, class_name = self.plugin.partition(":")
        if not module_name or not class_name:
            raise HostUsageError(f"plugin {self.plugin!r} of node {self.name} must be module:Class")
        try:
            return getattr(importlib.import_module(module_name), class_name)
        except (ImportError, AttributeError) as exc:
            raise HostUsageError(f"plugin {self.plugin!r} of node {self.name}: {exc}") from None


def _spec(token: str, ros_args: list[str]) -> NodeSpec:
    name, _, plugin = token.partition("=")
    return NodeSpec(name, tuple(ros_args), plugin or None)


def parse_container_argv(argv: list[str]) -> tuple[str, list[NodeSpec]]:
    """``NAME NODE[=module:Class] [--ros-args ARGS... --] NODE ...`` -> (container name, node specs)."""
    if not argv or argv[0].startswith("-"):
        raise HostUsageError("container: expected a container name, then its nodes")
    name, rest = argv[0], argv[1:]
    specs: list[NodeSpec] = []
    i = 0
    while i < len(rest):
        token = rest[i]
        if token.startswith("-"):
            raise HostUsageError(f"container {name}: expected a node name, got {token!r}")
        i += 1
        args: list[str] = []
        if i < len(rest) and rest[i] == "--ros-args":
            end = rest.index("--", i) if "--" in rest[i:] else len(rest)
            args = rest[i + 1:end]
            i = end + 1
        specs.append(_spec(token, args))
    if not specs:
        raise HostUsageError(f"container {name}: names no node")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise HostUsageError(f"container {name}: a node is listed twice in {names}")
    return name, specs


def container_argv(name: str, specs: list[NodeSpec]) -> list[str]:
    """The inverse of ``parse_container_argv`` (the launcher's command line of a container)."""
    argv = [CONTAINER, name]
    for spec in specs:
        argv.append(spec.name if spec.plugin is None else f"{spec.name}={spec.plugin}")
        argv += ["--ros-args", *spec.ros_args, "--"]
    return argv


def raising_node(exc: BaseException, nodes: list[Any]) -> str | None:
    """The name of the innermost of ``nodes`` whose method is on ``exc``'s traceback (None: none of them)."""
    found = None
    for frame, _ in traceback.walk_tb(exc.__traceback__):
        owner = frame.f_locals.get("self")
        if any(owner is node for node in nodes):
            found = owner.get_name()
    return found


def share_clock(nodes: list[Any]) -> None:
    """One /clock subscription for every ``use_sim_time`` node of the process: the first one's TimeSource sets the
    others' clocks too, and theirs unsubscribe (rclpy's TimeSource sets each attached clock from every /clock
    message, as each node's own would). Each /clock subscription cost a node some 100 us a cycle."""
    sim = [n for n in nodes if n._time_source.ros_time_is_active]
    if len(sim) < 2:
        return
    owner = sim[0]._time_source
    for node in sim[1:]:
        source = node._time_source
        if source._clock_sub is not None:
            node.destroy_subscription(source._clock_sub)
            source._clock_sub = None
        source._associated_clocks.remove(node.get_clock())
        owner.attach_clock(node.get_clock())


class Host:
    """Builds ``specs`` in one rclpy context, spins them until SIGINT/SIGTERM or a node raises, and stops them."""

    def __init__(self, label: str, specs: list[NodeSpec], container: bool) -> None:
        self.label = label
        self.specs = specs
        self.container = container
        self.nodes: list[Any] = []
        self.failure: tuple[str | None, BaseException] | None = None
        self._stop = threading.Event()
        self.triggers: Any = None
        """The realtime triggers of the nodes it built (``nodes.shells.triggers.ProcessTriggers``): one thread."""

    def _error(self, text: str) -> None:
        print(f"anymal-lqr-node: {self.label}: {text}", file=sys.stderr, flush=True)

    def _build(self) -> None:
        from nodes.shells.triggers import collecting_triggers

        with collecting_triggers() as triggers:  # a container's realtime triggers: one thread (ProcessTriggers)
            for spec in self.specs:
                cls = spec.node_class()
                if self.container:
                    node = cls(cli_args=["--ros-args", *spec.ros_args], use_global_arguments=False)
                else:
                    node = cls()
                self.nodes.append(node)
        self.triggers = triggers

    def _run_triggers(self) -> None:
        try:
            self.triggers.run(self._stop)
        except Exception as exc:  # noqa: BLE001 - a node's bug: reported with its name, the process exits 1
            self._fail(exc)

    def _fail(self, exc: BaseException) -> None:
        if self.failure is None:
            self.failure = (raising_node(exc, self.nodes), exc)
        self._stop.set()

    def _spin(self, executor: Any) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            # spin_once checks the context itself (ExternalShutdownException): a second rclpy.ok() per event
            # cost the lockstep container some 2.5 us a message.
            while not self._stop.is_set():
                executor.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            self._stop.set()
        except Exception as exc:  # noqa: BLE001 - a node's bug: reported with its name, the process exits 1
            self._fail(exc)

    def run(self, init_args: list[str]) -> int:
        import rclpy
        from rclpy.duration import Duration
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor

        from anymal_lqr.errors import AnymalLqrError

        rclpy.init(args=init_args, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        # The handlers only set a flag: a Python handler runs between bytecodes, so shutting rclpy down from it
        # broke the callback in progress, and a node blocked in an untimed wait never ran it at all. The spin
        # loop polls the flag every 0.1 s.
        signal.signal(signal.SIGTERM, lambda *_: self._stop.set())
        signal.signal(signal.SIGINT, lambda *_: self._stop.set())
        try:
            self._build()
        except (AnymalLqrError, HostUsageError) as exc:  # NodeStartupError (a parameter), ModelError, a plugin
            self._error(f"error: {exc}")
            for node in self.nodes:
                node.destroy_node()
            rclpy.try_shutdown()
            return EXIT_USAGE
        share_clock(self.nodes)
        # The start-up objects (robot model, MuJoCo, Pinocchio, rclpy: some 60k per node) leave the cyclic GC: a
        # full collection over them took 66 ms here, longer than the emulator's 50 ms watchdog.
        gc.collect()
        gc.freeze()
        # Realtime: every thread of the process at the highest realtime_priority of its nodes.
        top = max(self.nodes, key=lambda n: int(n.extra.get("realtime_priority", 0)))
        top.prioritise_process()
        # Lockstep: rclpy's C++ events executor (a 10 s lockstep trot 1.3x as fast as with the Python one). A node
        # that samples its subscriptions (the viewer; every realtime node) needs the Python executor, which honours
        # SampledCallbackGroup through Executor.can_execute; in a lockstep container it spins in a thread of its own.
        fast = [n for n in self.nodes if n.mode == "lockstep" and not n.uses_samplers]
        sampling = [n for n in self.nodes if n not in fast]
        executors = []
        if fast:
            executors.append(EventsExecutor())
            for node in fast:
                executors[-1].add_node(node)
        if sampling:
            executors.append(SingleThreadedExecutor())
            for node in sampling:
                executors[-1].add_node(node)
        for node in self.nodes:
            node.on_loop_failure = self._fail
        side = [threading.Thread(target=self._spin, args=(e,), name=f"{self.label}.executor", daemon=True)
                for e in executors[1:]]
        if len(self.triggers):
            side.append(threading.Thread(target=self._run_triggers, name=f"{self.label}.triggers", daemon=True))
        for thread in side:
            thread.start()
        try:
            self._spin(executors[0])
        finally:
            self._stop.set()
            if self.failure is not None:  # first: the launcher takes the run's verdict from this line
                name, exc = self.failure
                where = f"node {name}" if name else "a callback of no node"
                self._error(f"{where} raised {type(exc).__name__}: {exc}\n"
                            + "".join(traceback.format_exception(exc)))
            for thread in side:
                thread.join(timeout=2.0)
            for node in self.nodes:
                node.stop_realtime_loops()  # no publishing after the counts below
            # rmw_fastrtps publishes asynchronously: give its sender thread a moment to put the last messages on
            # the wire before the writers are destroyed (returns early once every reader acknowledged them). Not
            # after a node raised: the process then exits at once, so that the launcher sees the failure before
            # what follows from it (in realtime the robot, without commands, falls within a second).
            deadline = time.monotonic() + (SHUTDOWN_FLUSH_S if self.failure is None else 0.0)
            for node in self.nodes:
                for publisher in node.publishers:
                    remaining = max(int((deadline - time.monotonic()) * 1e9), 0)
                    publisher.wait_for_all_acked(Duration(nanoseconds=remaining))
            # The publisher-side counts, once no callback can publish any more (the launcher's recorder checks its
            # bag against them).
            for node in self.nodes:
                print(published_line(node.graph_name, node.published), flush=True)
            for executor in executors:
                executor.shutdown(timeout_sec=1.0)
            for node in self.nodes:
                node.destroy_node()
            rclpy.try_shutdown()
            gc.unfreeze()  # let the start-up objects go at exit (frozen, nanobind reported them as leaked)
        return EXIT_NODE_RAISED if self.failure is not None else EXIT_OK


def run_container(argv: list[str]) -> int:
    """``anymal-lqr-node container NAME NODE --ros-args ... -- ...``."""
    try:
        name, specs = parse_container_argv(argv)
        for spec in specs:
            spec.node_class()  # an unknown node or a bad plugin: exit 2 before rclpy starts
    except HostUsageError as exc:
        print(f"anymal-lqr-node: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return Host(f"container {name}", specs, container=True).run(["anymal-lqr-node"])


def run_single(token: str, ros_args: list[str]) -> int:
    """``anymal-lqr-node NODE[=module:Class] [--ros-args ...]``: one node reading the process's arguments."""
    spec = _spec(token, [])
    try:
        spec.node_class()
    except HostUsageError as exc:
        print(f"anymal-lqr-node: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return Host(f"node {spec.name}", [spec], container=False).run(["anymal-lqr-node", *ros_args])

