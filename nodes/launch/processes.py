"""The graph's processes: their command lines, spawning, output forwarding, respawn and the staged stop.

A process is a node alone (``python -m nodes.shells.main NAME --ros-args --params-file PARAMS ... -p mode:=M``) or a
container of several (``python -m nodes.shells.main container NAME NODE --ros-args ... -- NODE ...``,
``nodes.shells.host``),
each in its own process group with ``ROS_DOMAIN_ID`` set; every line it prints is forwarded to the launcher's
stderr prefixed with ``[name] ``. The kernel kills it if the launcher dies (``_BOOTSTRAP``), and an ``atexit``
guard kills what is left when the launcher exits.

A process that dies stops the graph (fail-fast), unless a node of it has ``respawn: true`` in the launch file (or
``--respawn NAME``): then it is restarted with the same command line, up to ``respawn_max`` times
(``GraphProcesses.respawns`` counts the restarts), a container with all its nodes. The emulator cannot respawn.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import IO

import msgs_schema
from nodes.launch.console import Console
from nodes.launch.description import LaunchConfig, NodeEntry, ProcessEntry
from nodes.shells.host import NodeSpec, container_argv, parse_published_line

OUTPUT_TAIL_LINES = 60
"""Lines of a process's output kept for the message that it died."""
SIGINT_GRACE_S = 5.0
SIGTERM_GRACE_S = 2.0

# Started as ``python -c BOOTSTRAP PARENT_PID -m nodes.shells.main ...``: asks the kernel to SIGKILL the node if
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


def _float_param(value: float) -> str:
    text = repr(float(value))
    return text if ("." in text or "e" in text or "n" in text) else text + ".0"


def node_ros_args(entry: NodeEntry, config: LaunchConfig) -> list[str]:
    """The ROS arguments of one node (what ``ros2 launch`` would pass it), the same in either layout."""
    argv = [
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
    # Node-qualified: a plain -p does not override a value of the parameter file's node section.
    if entry.name != "bridge":
        argv += ["-p", f"{entry.name}:state_source:={config.state_source}"]
    if entry.name == "emulator" and config.hardware is not None:
        argv += ["-p", f"emulator:hardware_profile:={config.hardware}"]
    if entry.name == "controller":  # as params.with_hardware
        for name, value in config.controller_overrides:
            argv += ["-p", f"controller:{name}:={_float_param(value)}"]
    if entry.name == "footstep_mpc":
        c = config.command
        argv += ["-p", f"command:=[{_float_param(c.vx)},{_float_param(c.vy)},{_float_param(c.yaw_rate)}]"]
    if entry.name == "emulator":
        # Start only once the launched subscribers of the state (per the schema), the launcher's recorder
        # and, when it records the topic, the bag recorder listen.
        schema = msgs_schema.load()

        def listeners(topic: str) -> int:
            recorded = config.record is not None and topic in config.record.topics
            nodes = set(config.launch.names) | set(config.external)  # a user's stand-in reads it too
            return len(set(schema[topic].subscribers) & nodes) + 1 + int(recorded)

        emulator_odom = msgs_schema.GROUND_TRUTH_ODOM if config.state_source == "estimator" else msgs_schema.ODOM
        argv += [
            "-p", f"seed:={config.seed}",
            "-p", f"real_time_factor:={_float_param(config.real_time_factor)}",
            "-p", f"realtime_max_catch_up_s:={_float_param(config.max_catch_up_s)}",
            "-p", f"min_state_subscribers:={listeners(msgs_schema.JOINT_STATES)}",
            "-p", f"min_odom_subscribers:={listeners(emulator_odom)}",
        ]
    return argv


def process_argv(process: ProcessEntry, config: LaunchConfig) -> list[str]:
    """The command line of one process: ``nodes.shells.main NODE --ros-args ...`` for a node alone, ``nodes.shells.main
    container NAME NODE --ros-args ... -- ...`` for a container (each node its own arguments, ``nodes.shells.host``)."""
    def token(entry: NodeEntry) -> str:
        return entry.name if entry.plugin is None else f"{entry.name}={entry.plugin}"

    if not process.container:
        (entry,) = process.entries
        return [sys.executable, "-m", "nodes.shells.main", token(entry), "--ros-args", *node_ros_args(entry, config)]
    specs = [NodeSpec(e.name, tuple(node_ros_args(e, config)), e.plugin) for e in process.entries]
    return [sys.executable, "-m", "nodes.shells.main", *container_argv(process.name, specs)]


class NodeProcess:
    """One process (a node, or a container of nodes) in its own session (process group), its output forwarded
    with a ``[name] `` prefix."""

    def __init__(self, entry: ProcessEntry, argv: list[str], env: dict[str, str], console: Console) -> None:
        self.name = entry.name
        self.entry = entry
        self.node_names = entry.node_names
        self.argv = argv
        self.clock_source = entry.clock_source
        self.published: dict[str, dict[str, int]] = {}  # per node, its own counts, printed when it stops
        self.respawned = False  # a restart: its counts cover only its own life
        self.label = f"container {entry.name}" if entry.container else f"node {entry.name}"
        """How the process names itself in its own messages (``nodes.shells.host.Host.label``) and in the launcher's."""
        self.failure: str | None = None  # "node NAME raised ...", if a node of it raised
        self.tail: deque[str] = deque(maxlen=OUTPUT_TAIL_LINES)
        """Its last lines of output (a node's traceback when it died: ``nodes.launch.harness`` quotes them)."""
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
                published = parse_published_line(text)
                if published is not None:
                    self.published[published[0]] = published[1]
                _, marker, failure = text.partition(f"anymal-lqr-node: {self.label}: ")
                if marker and " raised " in failure:
                    self.failure = failure
                self.tail.append(text)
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


_LIVE: list[NodeProcess] = []


def _kill_leftovers() -> None:
    """atexit guard: no node outlives the launcher."""
    for p in _LIVE:
        p.signal(signal.SIGKILL)


atexit.register(_kill_leftovers)


def _hosting(entry: ProcessEntry) -> str:
    return f" (container of {', '.join(entry.node_names)})" if entry.container else ""


class GraphProcesses:
    """The graph's node processes in start order: started one by one, a dead one restarted if its launch
    entry lets it respawn."""

    def __init__(self, domain_id: int, console: Console, env: dict[str, str] | None = None) -> None:
        self.domain_id = domain_id
        self.console = console
        self.extra_env = dict(env or {})
        """Set in every process's environment (the harness's Fast DDS profile)."""
        self.processes: list[NodeProcess] = []
        self.respawns: dict[str, int] = {}
        """Restarts per process (a node's or a container's name), reported as ``respawns``."""

    def _env(self) -> dict[str, str]:
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain_id), PYTHONUNBUFFERED="1")
        if env.get(msgs_schema.DDS_PROFILE_VARIABLE) == str(msgs_schema.FAST_ACK_PROFILE):
            del env[msgs_schema.DDS_PROFILE_VARIABLE]  # the test plugin's, for its own graphs only (extra_env)
        return {**env, **self.extra_env}

    def start(self, entry: ProcessEntry, argv: list[str]) -> NodeProcess:
        """Start one process; ``OSError`` if it cannot be spawned."""
        process = NodeProcess(entry, argv, self._env(), self.console)
        self.processes.append(process)
        _LIVE.append(process)
        self.console.note(f"started {entry.name} pid {process.pid}{_hosting(entry)}")
        return process

    def reap(self) -> str | None:
        """Respawn every dead node whose entry allows it; else why the graph must stop (None: it runs on)."""
        for i, p in enumerate(self.processes):
            code = p.poll()
            if code is None:
                continue
            entry = p.entry
            p.join_output(1.0)  # its last lines (a node's exception) are read before it is reported
            done = self.respawns.get(p.name, 0)
            if not entry.respawn or done >= entry.respawn_max:
                limit = f" after {done} respawns (respawn_max {entry.respawn_max})" if entry.respawn else ""
                why = f": {p.failure}" if p.failure else ""
                return f"{p.label} died (exit code {code}){limit}{why}"
            self.respawns[p.name] = done + 1
            self.console.note(f"{p.label} died (exit code {code}); respawning ({done + 1}/{entry.respawn_max})")
            try:
                process = NodeProcess(entry, p.argv, self._env(), self.console)
            except OSError as exc:
                return f"could not respawn {p.label}: {exc}"
            process.respawned = True
            self.processes[i] = process
            _LIVE.append(process)
            self.console.note(f"started {entry.name} pid {process.pid}{_hosting(entry)} (respawn {done + 1})")
        return None
