"""What a launch runs: the launch description (``params/launch.yaml``) and the validated options of a launch.

``LaunchDescription.load`` reads the launch file: the nodes in start order, each with its extra ROS args,
whether it uses sim time, waits for the nodes before it, and may respawn. ``LaunchConfig`` is what the
command line (``nodes.launch.cli``) makes of its options; the processes, the run recorder and the launcher
only read it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import yaml

import msgs_schema
from anymal_lqr.errors import AnymalLqrError
from anymal_lqr.params import DEFAULT_PARAMS_PATH
from anymal_lqr.planning.planner import VelocityCommand
from nodes.tools.bag_recorder import RecordConfig

DEFAULT_LAUNCH_FILE = DEFAULT_PARAMS_PATH.with_name("launch.yaml")
LAUNCHABLE_NODES = msgs_schema.NODE_NAMES + msgs_schema.OPTIONAL_NODE_NAMES
WALL_CLOCK_NODES = ("viewer",)
"""Optional nodes a launch adds without use_sim_time: the viewer ticks on the wall clock and takes its stamps
from the messages, so a /clock subscription would only cost it a 400 Hz dispatch."""


class LaunchError(AnymalLqrError):
    """Bad launcher input (option, launch file, parameter file); the message names the field."""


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
    plugin: str | None = None
    """``module:Class`` of a node class that stands in for the stack's under this name (None: the stack's)."""


@dataclass(frozen=True)
class ContainerEntry:
    """A container of the launch description (ros2 launch's ComposableNodeContainer): one process hosting
    ``nodes`` (those of them the launch runs), each still its own rclpy node with its own arguments."""

    name: str
    nodes: tuple[str, ...]


@dataclass(frozen=True)
class ProcessEntry:
    """One process of a launch: a node alone, or a container with its nodes in start order."""

    name: str
    entries: tuple[NodeEntry, ...]
    container: bool

    @property
    def node_names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.entries)

    @property
    def clock_source(self) -> bool:
        """No node of it uses sim time (the emulator: it publishes /clock)."""
        return not any(e.use_sim_time for e in self.entries)

    @property
    def wait_for_previous(self) -> bool:
        return any(e.wait_for_previous for e in self.entries)

    @property
    def respawn(self) -> bool:
        """The process restarts when it dies if any node of it may respawn (a container restarts whole)."""
        return any(e.respawn for e in self.entries)

    @property
    def respawn_max(self) -> int:
        return min((e.respawn_max for e in self.entries if e.respawn), default=0)


LAYOUTS = ("composed", "processes")
"""composed: the launch file's containers (lockstep's default); processes: one process per node (realtime's
default, debugging, isolation). ``anymal-lqr-launch --layout auto`` picks by mode (``auto_layout``)."""


def auto_layout(mode: str, state_source: str) -> str:
    """``--layout auto``: composed in lockstep, and in realtime when the state estimator runs; processes in realtime
    on the exact state, where one process per node missed fewer deadlines on 2 cores, while with the estimator the
    container's lower CPU per cycle made it miss fewer (docs/composition.md)."""
    if mode == "lockstep" or state_source == "estimator":
        return "composed"
    return "processes"


@dataclass(frozen=True)
class LaunchDescription:
    nodes: tuple[NodeEntry, ...]
    containers: tuple[ContainerEntry, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n.name for n in self.nodes)

    def processes(self, layout: str = "composed", standalone: tuple[str, ...] = ()) -> tuple[ProcessEntry, ...]:
        """The launch's processes in start order: each container where its first launched node is listed, with
        the launched nodes it names in the node list's order; every other node alone. ``layout`` processes, or a
        node in ``standalone``: that node alone too."""
        home: dict[str, str] = {}
        if layout == "composed":
            for container in self.containers:
                for name in container.nodes:
                    if name in self.names and name not in standalone:
                        home.setdefault(name, container.name)
        processes: list[ProcessEntry] = []
        for entry in self.nodes:
            if entry.name not in home:
                processes.append(ProcessEntry(entry.name, (entry,), container=False))
            elif home[entry.name] not in (p.name for p in processes):
                members = tuple(e for e in self.nodes if home.get(e.name) == home[entry.name])
                processes.append(ProcessEntry(home[entry.name], members, container=True))
        return tuple(processes)

    def with_estimator(self) -> LaunchDescription:
        """This description with the state_estimator started just before the emulator (kept if listed)."""
        if "state_estimator" in self.names:
            return self
        entries = list(self.nodes)
        at = self.names.index("emulator") if "emulator" in self.names else len(entries)
        entries.insert(at, NodeEntry("state_estimator", ()))
        return replace(self, nodes=tuple(entries))

    def with_optional(self, name: str, ros_args: tuple[str, ...] = (), last: bool = False) -> LaunchDescription:
        """This description with the optional node ``name`` (bridge, viewer) started just before the emulator, or
        after it with ``last`` (kept if already listed; the ``ros_args`` are appended to its entry)."""
        if name in self.names:
            return replace(self, nodes=tuple(
                replace(e, ros_args=e.ros_args + ros_args) if e.name == name
                else e for e in self.nodes))
        entries = list(self.nodes)
        at = self.names.index("emulator") if "emulator" in self.names and not last else len(entries)
        entries.insert(at, NodeEntry(name, ros_args, use_sim_time=name not in WALL_CLOCK_NODES))
        return replace(self, nodes=tuple(entries))

    def without(self, names: tuple[str, ...]) -> LaunchDescription:
        """This description without the nodes ``names`` (a user's own nodes stand in for them)."""
        return replace(self, nodes=tuple(e for e in self.nodes if e.name not in names))

    @classmethod
    def load(cls, path: str | Path) -> LaunchDescription:
        path = Path(path)
        try:
            raw = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise LaunchError(f"--launch-file {path}: {exc}") from None
        if not isinstance(raw, dict) or not isinstance(raw.get("nodes"), list) or not raw["nodes"]:
            raise LaunchError(f"--launch-file {path}: expected a mapping with a non-empty list 'nodes'")
        unknown_top = set(raw) - {"nodes", "containers"}
        if unknown_top:
            raise LaunchError(f"--launch-file {path}: unknown keys {sorted(unknown_top)}")
        entries: list[NodeEntry] = []
        for i, item in enumerate(raw["nodes"]):
            where = f"--launch-file {path}: nodes[{i}]"
            if not isinstance(item, dict) or "name" not in item:
                raise LaunchError(f"{where} must be a mapping with a 'name'")
            unknown = set(item) - {"name", "ros_args", "use_sim_time", "wait_for_previous", "respawn", "respawn_max",
                                   "plugin"}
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
            plugin = item.get("plugin")
            if plugin is not None and (not isinstance(plugin, str) or plugin.count(":") != 1
                                       or not all(plugin.split(":"))):
                raise LaunchError(f"{where}.plugin={plugin!r} must be 'module:Class'")
            entries.append(NodeEntry(name, tuple(str(a) for a in ros_args), respawn_max=respawn_max, plugin=plugin,
                                     **flags))
        return cls(tuple(entries), cls._containers(raw.get("containers") or [], path))

    @staticmethod
    def _containers(raw: object, path: Path) -> tuple[ContainerEntry, ...]:
        if not isinstance(raw, list):
            raise LaunchError(f"--launch-file {path}: containers must be a list")
        containers: list[ContainerEntry] = []
        placed: dict[str, str] = {}
        for i, item in enumerate(raw):
            where = f"--launch-file {path}: containers[{i}]"
            if not isinstance(item, dict) or set(item) != {"name", "nodes"}:
                raise LaunchError(f"{where} must be a mapping with exactly 'name' and 'nodes'")
            name, members = item["name"], item["nodes"]
            if not isinstance(name, str) or not name.isidentifier() or name in LAUNCHABLE_NODES:
                raise LaunchError(f"{where}.name={name!r} must be an identifier that is not a node's name")
            if name in (c.name for c in containers):
                raise LaunchError(f"{where}.name={name!r} is listed twice")
            if not isinstance(members, list) or not members:
                raise LaunchError(f"{where}.nodes={members!r} must be a non-empty list of node names")
            for member in members:
                if member not in LAUNCHABLE_NODES or member == "emulator":
                    raise LaunchError(f"{where}.nodes: {member!r} is not a node a container can host "
                                      f"({[n for n in LAUNCHABLE_NODES if n != 'emulator']}; the emulator is the "
                                      "robot and runs alone)")
                if member in placed:
                    raise LaunchError(f"{where}.nodes: {member!r} is already in container {placed[member]}")
                placed[member] = name
            containers.append(ContainerEntry(name, tuple(members)))
        return tuple(containers)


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
    state_source: str = "ground_truth"  # /odom from the emulator or from the state_estimator node
    hardware: str | None = None  # --hardware: the emulator's hardware_profile (None: the parameter file's)
    # --hardware: the controller parameters params.with_hardware sets (its QP's envelope), as (name, value)
    controller_overrides: tuple[tuple[str, float], ...] = ()
    layout: str = "composed"  # --layout: the launch file's containers, or one process per node
    standalone: tuple[str, ...] = ()  # --standalone: nodes left out of their container, in a process of their own
    external: tuple[str, ...] = ()  # --exclude: nodes not launched; a user's own nodes stand in for them

    @property
    def processes(self) -> tuple[ProcessEntry, ...]:
        return self.launch.processes(self.layout, self.standalone)

    @property
    def total_cycles(self) -> int:
        return int(round(self.duration_s / self.control_period_s))

    @property
    def period_ns(self) -> int:
        return int(round(self.control_period_s * 1e9))
