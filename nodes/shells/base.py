"""What every node shell shares: parameters from the spec table, schema-checked topics, cycle sync, diagnostics.

The realtime sampling it builds on (samplers, their wait set, ``cycle_key``) is ``nodes.wire.sampling``.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import Any, ClassVar

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import InvalidParameterValueException, ParameterException
from rclpy.node import Node

import msgs_schema
from anymal_lqr.errors import AnymalLqrError, ConfigError
from anymal_lqr.params import (
    PARAMETER_SPECS,
    SHELL_PARAMETERS,
    LocomotionParameters,
    ParameterFile,
    default_node_parameters,
    locomotion_parameters,
)
from anymal_lqr.runtime import limit_blas_threads
from nodes.shells import scheduling
from nodes.shells.publishers import CountingPublisher
from nodes.shells.recent_samples import RecentSamples
from nodes.shells.rejections import RejectionLog
from nodes.shells.triggers import REALTIME_SWITCH_INTERVAL_S, ProcessTriggers, collector
from nodes.wire.sampling import (
    SampledCallbackGroup,
    SkippedStates,
    TopicSampler,
    array_cycle_key,
    cycle_key,
)

SCHEMA = msgs_schema.load()
MODES = msgs_schema.MODES
DIAGNOSTICS_EVERY_CYCLES = {"lockstep": 40, "realtime": 200}
"""Cycles between /diagnostics: 10 Hz in lockstep; 2 Hz in realtime, where each message's CPU counts."""
RECENT_SAMPLES = 4000
"""Timing percentiles in diagnostics cover the last 10 s at 400 Hz (bounded memory)."""
FUTURE_STAMP_TOLERANCE_S = 0.1
"""A cycle message stamped later than the node's clock plus this is rejected (``rejected_future_stamp``):
40 control periods, far more than the /clock-to-state delivery jitter, far less than a stamp error."""
SAMPLED_CYCLE_HISTORY = 3
"""Messages kept per sampled topic of a realtime cycle (``subscribe_sampled_cycle``): the trigger's stamp is
still found when its publisher already sent the next one or two (a plan every 20 ms, a consumer that late)."""
STATE_SAMPLE_HISTORY = 2
"""Realtime readers of /joint_states and /odom keep two: the pair of one stamp is found when a reader is
caught between the emulator's two publishes (``GraphNode.sample_state``)."""
RAW_STATE_TOPICS = frozenset({msgs_schema.JOINT_STATES, msgs_schema.ODOM})
"""Taken as CDR bytes in both modes (``nodes.wire.cdr``; the handlers decode them with
``conversions.pinocchio_from_state``):
rclpy's deserialisation of an Odometry into Python objects cost more than the decode of its bytes."""
RAW_TOPICS = RAW_STATE_TOPICS | {msgs_schema.IMU, msgs_schema.MPC_COMMAND, msgs_schema.ZMP_PLAN, msgs_schema.FOOTHOLDS,
                                 msgs_schema.REFERENCE}
"""Every header-first 400 Hz topic a cycle reads, taken and published as CDR bytes (``plan_messages.*_to_cdr``):
through rclpy's Python objects the plan's PoseArrays and the reference cost 100-200 us each per cycle, as bytes a
few."""
LOCKSTEP_RAW_ARRAYS = frozenset({msgs_schema.GAIT_PHASE})
"""Float64MultiArray cycle topics (element 0 the stamp) that lockstep cycles also take as CDR bytes
(``subscribe_cycle``; their stamp read by ``array_cycle_key``): rclpy's deserialisation of the gait phase cost the
trajectory generator and the controller more than its decode."""
ALWAYS_KNOWN_PARAMETERS = ("use_sim_time", "mode")


class NodeStartupError(AnymalLqrError):
    """A node cannot start, typically an invalid parameter; the message names it and its value."""


class CycleSync:
    """Collects the messages of one control cycle (same stamp) from several topics.

    ``add`` returns the complete set the first time every required topic has a message with that
    stamp; older incomplete stamps are dropped, and a stamp already processed is never returned
    again (so a re-sent state cannot advance a node twice). When the last processed stamp comes
    complete a second time (the emulator re-sends its first state when no command came back, e.g.
    a subscription downstream matched too late), ``on_repeat`` is called instead, so the node can
    send its outputs of that cycle again.
    """

    def __init__(self, topics: tuple[str, ...], on_stale: Callable[[str, int, int], None] | None = None,
                 on_repeat: Callable[[], None] | None = None) -> None:
        self.topics = topics
        self._pending: dict[int, dict[str, Any]] = {}
        self._repeated: set[str] = set()
        self.last_done = -1
        self._on_stale = on_stale
        """Called with (topic, key, last_done) for a stamp older than the last processed one."""
        self._on_repeat = on_repeat

    def add(self, topic: str, key: int, msg: Any) -> dict[str, Any] | None:
        if key <= self.last_done:
            if key < self.last_done and self._on_stale is not None:
                self._on_stale(topic, key, self.last_done)
            elif key == self.last_done and self._on_repeat is not None:
                self._repeated.add(topic)
                if len(self._repeated) == len(self.topics):
                    self._repeated.clear()
                    self._on_repeat()
            return None
        self._repeated.clear()
        bucket = self._pending.setdefault(key, {})
        bucket[topic] = msg
        if len(bucket) < len(self.topics):
            if len(self._pending) > 64:
                self._pending.pop(min(self._pending))
            return None
        self.last_done = key
        for old in [k for k in self._pending if k <= key]:
            del self._pending[old]
        return bucket


class GraphNode(Node):
    """Base of the graph's nodes: declares the node's parameters and builds the core configs once."""

    TRIGGER_RANK: ClassVar[int] = 100
    """Where this node's realtime triggers run among a container's (``ProcessTriggers``): lower first."""

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        limit_blas_threads()
        self.graph_name = name
        values: dict[str, Any] = {}
        try:
            defaults = default_node_parameters(name)  # once: each call reads the parameter file (tens of ms)
            for spec in PARAMETER_SPECS[name]:
                values[spec.name] = self._declare(spec.name, defaults[spec.name], spec.description, spec.low,
                                                  spec.high)
            values["mode"] = self._declare("mode", "lockstep", "lockstep (deterministic, sim time) or realtime")
            if values["mode"] not in MODES:
                raise ConfigError(f"parameter mode={values['mode']!r} must be one of {MODES}")
            self.extra: dict[str, Any] = {}
            for pname, (default, description) in SHELL_PARAMETERS.get(name, {}).items():
                self.extra[pname] = self._declare(pname, default, description)
            node_values = {k: v for k, v in values.items() if k != "mode"}
            self.parameter_file = ParameterFile("ros", {name: node_values})
            self.params: LocomotionParameters = locomotion_parameters(self.parameter_file)
        except (ConfigError, InvalidParameterValueException, ParameterException) as exc:
            raise NodeStartupError(f"node {name}: {exc}") from exc
        self.mode: str = values["mode"]
        self._check_unknown_parameters()
        priority = self.extra.get("realtime_priority", 0)
        highest = scheduling.MAX_REALTIME_PRIORITY
        if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= highest:
            raise NodeStartupError(f"node {name}: parameter realtime_priority={priority!r} must be 0 (normal "
                                   f"scheduling) or an integer in 1..{highest} (SCHED_FIFO)")
        self.rejections = RejectionLog(lambda text: self.get_logger().warning(text))
        self._sampled_group: SampledCallbackGroup | None = None
        self.lock = threading.RLock()
        """Held by realtime loops (``start_realtime_loop``) and by the callbacks that share their state."""
        self._loops: list[threading.Thread] = []
        self._triggers: list[tuple[TopicSampler, Callable[[Any], None]]] = []
        self._trigger_loop_started = False
        self._loop_stop = threading.Event()
        self.unmatched_state_samples = 0
        self.superseded_states = 0
        """Realtime states passed over by ``add_state_trigger`` because the next one was already arriving."""
        self.realtime_priority_in_force = 0
        """The SCHED_FIFO priority the process's threads got (``prioritise_process``; 0: normal scheduling)."""
        self._matched_state: tuple[Any, Any] | None = None
        self._sim_time = self._uses_sim_time()
        self._clock_seen_ns = 0
        """The node clock's last reading [ns] (``reject_future_stamp``)."""
        self._cycle_ms = RecentSamples(RECENT_SAMPLES)
        self._cycle_cpu_ms = RecentSamples(RECENT_SAMPLES)
        self._stage_us: dict[str, RecentSamples] = {}
        self.cycles = 0
        self.on_loop_failure: Callable[[BaseException], None] | None = None
        """Set by the host (``nodes.shells.host``): a realtime loop's exception goes there instead of ending the
        process."""
        self.callback_cpu_s = 0.0
        """CPU time [s] this node's own callbacks and triggers took, in whichever thread ran them: the node's share
        of a process it shares with others (``node_cpu_ms_per_cycle``)."""
        self._first_cycle_cpu: float | None = None
        """CPU time of the whole process (every thread) when its first cycle began (``process_cpu_ms_per_cycle``)."""
        self.skipped_states = SkippedStates(int(round(self.params.planner.control_period_s * 1e9)))
        """The 400 Hz states this node processed and skipped (``note_state``), in /diagnostics."""
        self.published: dict[str, int] = {}
        """Messages published so far per topic (every schema publisher of this node, diagnostics included)."""
        self._schema_publishers: list[CountingPublisher] = []
        """The per-cycle outputs (not diagnostics), re-sent by ``republish_last``."""
        self._diag_pub = CountingPublisher(
            self.create_publisher(DiagnosticArray, msgs_schema.DIAGNOSTICS, SCHEMA[msgs_schema.DIAGNOSTICS].qos()),
            self.published,
        )

    def _check_unknown_parameters(self) -> None:
        """Refuse parameters given for this node (its section, ``/**`` or ``-p``) that no node declares.

        ROS silently ignores an undeclared parameter, so a typo would leave the default in force. A key
        of ``/**`` is accepted if any node of the graph declares it (that section is shared).
        """
        known = set(ALWAYS_KNOWN_PARAMETERS) | {s.name for specs in PARAMETER_SPECS.values() for s in specs}
        known |= set(self._parameters)
        unknown = sorted(set(self._parameter_overrides) - known)
        if unknown:
            raise NodeStartupError(f"node {self.graph_name}: unknown parameter(s) {unknown}; declared: "
                                   f"{sorted(self._parameters)}")

    def reject(self, kind: str, text: str) -> None:
        """Count a rejected input of ``kind`` and log it (rate-limited); the caller applies the safe behaviour."""
        self.rejections.reject(kind, text)

    def _declare(self, pname: str, default: Any, description: str, low: float | None = None,
                 high: float | None = None) -> Any:
        descriptor = ParameterDescriptor(description=description)
        if isinstance(default, bool) or low is None:
            pass
        elif isinstance(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        elif isinstance(default, float):
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high),
                                                                  step=0.0)]
        value = self.declare_parameter(pname, default, descriptor).value
        if isinstance(default, float) and isinstance(value, int):
            value = float(value)
        return value

    # --------------------------------------------------------------------------- topics from the schema
    def publisher(self, topic: str) -> Any:
        spec = SCHEMA[topic]
        if self.graph_name not in spec.publishers:
            raise NodeStartupError(f"msgs_schema does not list {self.graph_name} as publisher of {topic}")
        publisher = CountingPublisher(self.create_publisher(spec.msg_class, topic, spec.qos(self.mode)),
                                      self.published)
        self._schema_publishers.append(publisher)
        return publisher

    def subscription(self, topic: str, callback: Callable[[Any], None], raw: bool = False,
                     callback_group: CallbackGroup | None = None, depth: int = 1) -> Any:
        """A schema-checked subscription; ``raw``: the callback gets the CDR bytes, not a message;
        ``depth``: the realtime reader depth of a volatile topic (newest data only)."""
        spec = SCHEMA[topic]
        if self.graph_name not in spec.subscribers:
            raise NodeStartupError(f"msgs_schema does not list {self.graph_name} as subscriber of {topic}")
        qos = spec.qos(self.mode)
        if self.mode == "realtime" and spec.qos_spec.durability == "volatile":
            qos.depth = depth  # realtime: always work on the newest data
        if callback_group is None:
            callback = self._charged(callback)
        return self.create_subscription(spec.msg_class, topic, callback, qos, raw=raw, callback_group=callback_group)

    def _charged(self, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        """``callback`` with its thread CPU time added to ``callback_cpu_s``."""

        def charged(msg: Any) -> None:
            start = time.thread_time()
            try:
                callback(msg)
            finally:
                self.callback_cpu_s += time.thread_time() - start

        return charged

    @property
    def uses_samplers(self) -> bool:
        """Whether the node reads subscriptions itself (``sampler``): its executor must honour
        ``SampledCallbackGroup`` (rclpy's Python executors do, the events executor does not)."""
        return self._sampled_group is not None

    def sampler(self, topic: str, history: int = 1, raw: bool = False) -> TopicSampler:
        """A schema-checked subscription the node reads itself (``TopicSampler.take``), never dispatched;
        realtime: its reader keeps the newest ``history`` messages, as the sampler does. ``raw``: it keeps
        the CDR bytes (a take costs no deserialisation; ``cycle_key`` reads a header stamp from them)."""
        if self._sampled_group is None:
            self._sampled_group = SampledCallbackGroup()
        return TopicSampler(self.subscription(topic, lambda _msg: None, raw=raw, callback_group=self._sampled_group,
                                              depth=history), history)

    def add_trigger(self, sampler: TopicSampler, handler: Callable[[Any], None]) -> None:
        """Realtime: call ``handler(msg)`` (under ``self.lock``) for each message of ``sampler``, in the node's
        one trigger thread (``start_trigger_loop``). Triggers ready together run in registration order."""
        if self._trigger_loop_started:
            raise RuntimeError("add_trigger after start_trigger_loop: register every trigger first")
        self._triggers.append((sampler, handler))

    def start_trigger_loop(self) -> None:
        """Start the one thread that waits on every trigger of this node (``add_trigger``), or, in a container,
        hand them to the container's one trigger thread (``ProcessTriggers``)."""
        self._trigger_loop_started = True
        shared = collector()
        triggers = shared if shared is not None else ProcessTriggers()
        triggers.add(self, self._triggers)
        if shared is None:  # a node built on its own (a test's): its triggers in a thread of its own
            self.start_realtime_loop("triggers", triggers.run)

    def start_realtime_loop(self, name: str, body: Callable[[threading.Event], None]) -> None:
        """Run ``body(stop)`` in a thread of its own until the node is destroyed (realtime mode).

        The node's executor keeps the rare callbacks (commands, gait, pushes, plans); the 400 Hz work runs
        here without an executor dispatch per cycle. Both sides hold ``self.lock`` while they touch the
        node's state. An exception in the loop is logged and ends the process with exit code 1 (the
        launcher reports the node as dead), never a silently stopped loop.
        """

        # Process-wide: a thread that becomes ready (a message in, a sleep over) gets the GIL within this
        # time instead of the default 5 ms, while another thread of the node computes.
        sys.setswitchinterval(min(sys.getswitchinterval(), REALTIME_SWITCH_INTERVAL_S))

        def run() -> None:
            try:
                body(self._loop_stop)
            except Exception as exc:  # noqa: BLE001 - reported, then the process ends
                if self.on_loop_failure is not None:  # the host names the node and stops the process
                    self.on_loop_failure(exc)
                    return
                import os
                import traceback

                self.get_logger().fatal(f"realtime loop {name} failed: {exc!r}\n{traceback.format_exc()}")
                os._exit(1)

        thread = threading.Thread(target=run, name=f"{self.graph_name}.{name}", daemon=True)
        self._loops.append(thread)
        thread.start()

    def prioritise_process(self) -> None:
        """Realtime: every thread of this process at the node's ``realtime_priority`` (``nodes.shells.scheduling``).
        ``anymal-lqr-node`` calls it once the node is built; a node made inside another program (a test) leaves
        that program's scheduling alone.

        Not in lockstep: there the chain of four hops did run faster (10 s trot: real-time factor 0.31 -> 0.52,
        the same bits), but a lockstep graph computes all the time, and its launcher, whose recorder ends the run
        at the requested simulated time, then got no CPU beside a second graph on 2 cores: a 2 s run recorded
        4.1 s (CI, pytest -n 2)."""
        priority = 0 if scheduling.normal_scheduling_requested() else int(self.extra.get("realtime_priority", 0))
        if self.mode == "realtime" and priority and not self.realtime_priority_in_force:
            self.realtime_priority_in_force = scheduling.prioritise_process(priority, self.get_logger().warning)

    def stop_realtime_loops(self) -> None:
        """Stop and join the realtime loops (idempotent): after this the node publishes nothing by itself."""
        self._loop_stop.set()
        for thread in self._loops:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)

    def destroy_node(self) -> None:
        self.stop_realtime_loops()
        super().destroy_node()

    def sample_state(self, joints: TopicSampler, odom: TopicSampler) -> tuple[Any, Any] | None:
        """Realtime: the newest (/joint_states, /odom) pair of one stamp, or None if there is none yet.

        The emulator publishes /odom just before /joint_states. A reader caught between the two has the
        newest /odom without its /joint_states: the pair of the newest stamp both samplers kept is used
        (samplers with ``history`` 2 keep the previous /odom), never a mixed one. If they share no stamp, the
        previous pair is returned (``unmatched_state_samples`` counts those).
        """
        joints.take()
        odom.take()
        for joint_msg in reversed(joints.recent):
            odom_msg = odom.with_key(cycle_key(joint_msg))
            if odom_msg is not None:
                self._matched_state = (joint_msg, odom_msg)
                return self._matched_state
        if joints.latest is not None and odom.latest is not None:
            self.unmatched_state_samples += 1
        return self._matched_state

    def subscribe_cycle(self, topics: tuple[str, ...], handler: Callable[[dict[str, Any]], None],
                        timed: bool = True) -> CycleSync:
        """Subscribe to ``topics`` and call ``handler`` with the messages of each complete cycle
        (counted and timed as this node's cycle unless ``timed`` is False).

        Messages are matched by stamp (header.stamp, or element 0 of a Float64MultiArray, see the schema).
        """
        sync = CycleSync(topics, on_stale=lambda topic, key, last: self.reject(
            "stale_stamp", f"{topic} stamped {key * 1e-9:.4f} s, older than the last processed cycle "
                           f"{last * 1e-9:.4f} s: dropped"), on_repeat=self.republish_last)

        def on_message(topic: str, msg: Any) -> None:
            key = array_cycle_key(msg) if topic in LOCKSTEP_RAW_ARRAYS else cycle_key(msg)
            if self.reject_future_stamp(topic, key):
                return
            complete = sync.add(topic, key, msg)
            if complete is not None:
                if timed:
                    self.timed(lambda: handler(complete))
                else:
                    handler(complete)

        for topic in topics:
            self.subscription(topic, lambda m, t=topic: on_message(t, m),
                              raw=topic in RAW_TOPICS or topic in LOCKSTEP_RAW_ARRAYS)
        return sync

    def reject_future_stamp(self, topic: str, key: int) -> bool:
        """True (and counted as ``rejected_future_stamp``) if a stamp is later than the node clock allows.

        The clock is read only for a stamp beyond the last reading plus the tolerance (the simulated clock does not
        run backwards, so any other stamp passes the check against the clock now too): rclpy's ``now()`` cost some
        7 us a call, and a node checks every cycle message."""
        if not self._sim_time or key <= self._clock_seen_ns + FUTURE_STAMP_TOLERANCE_S * 1e9:
            return False
        clock_ns = self._clock_seen_ns = self.get_clock().now().nanoseconds
        # Before the first /clock the sim clock reads 0 (e.g. a node respawned mid-run): nothing to compare.
        if clock_ns > 0 and key > clock_ns + FUTURE_STAMP_TOLERANCE_S * 1e9:
            self.reject("future_stamp", f"{topic} stamped {key * 1e-9:.4f} s, later than the clock "
                                        f"{clock_ns * 1e-9:.4f} s + {FUTURE_STAMP_TOLERANCE_S} s: dropped")
            return True
        return False

    def subscribe_sampled_cycle(self, trigger: str, sampled: tuple[str, ...],
                                handler: Callable[[dict[str, Any]], bool | None]) -> None:
        """Realtime: call ``handler`` with the messages of one stamp when ``trigger`` arrives, taking the
        ``sampled`` topics (published just before it, by the same or an earlier stage) at that moment.

        The trigger is one of the node's triggers (``add_trigger``; ``handler`` runs under ``self.lock`` in
        the trigger thread): no executor dispatch at all. A cycle whose sampled messages do not all carry the
        trigger's stamp (their publisher already sent a newer one) is skipped and counted
        (``rejected_unmatched_cycle``).
        The same stamp again is a re-sent cycle (start-up): it is passed on (``republish_last``), or handled again
        if ``handler`` returned False for it (it lacked an input, lost in discovery, that the re-send brings).
        """
        trigger_sampler = self.sampler(trigger, raw=trigger in RAW_TOPICS)
        samplers = {topic: self.sampler(topic, SAMPLED_CYCLE_HISTORY, raw=topic in RAW_TOPICS) for topic in sampled}
        last, failed = [-1], [False]

        def on_trigger(msg: Any) -> None:
            key = cycle_key(msg)
            if key == last[0] and not failed[0]:
                self.republish_last()
                return
            if key != last[0] and not self.accept_newer(trigger, key, last[0]):
                return
            msgs = {trigger: msg}
            for topic, sampler in samplers.items():
                sampler.take()
                match = sampler.with_key(key)
                if match is None:
                    have = ", ".join(f"{cycle_key(m) * 1e-9:.4f}" for m in sampler.recent) or "none"
                    self.reject("unmatched_cycle", f"{trigger} stamped {key * 1e-9:.4f} s: no {topic} of that "
                                                   f"stamp (kept: {have}): cycle skipped")
                    return
                msgs[topic] = match
            last[0] = key
            failed[0] = handler(msgs) is False

        self.add_trigger(trigger_sampler, on_trigger)

    def add_state_trigger(self, handler: Callable[[dict[str, Any]], None]) -> None:
        """Realtime: call ``handler({JOINT_STATES: bytes, ODOM: bytes})`` once per new state, in the node's trigger
        thread (``add_trigger``), as soon as the state's later message is in.

        That is /joint_states after the emulator's /odom, or with ``state_source: estimator`` the estimator's /odom
        after the /joint_states it was estimated from; the other one of the same stamp is taken then. A state
        whose successor has already half arrived is passed over (``superseded_states``): a node that fell behind
        acts on the newest state instead of queueing. Both are CDR bytes (``nodes.wire.cdr``). The last state re-sent
        (the emulator's start-up handshake) re-sends the node's outputs (``republish_last``, as lockstep does).
        """
        estimated = self.params.state_source == "estimator"
        trigger, paired_topic = ((msgs_schema.ODOM, msgs_schema.JOINT_STATES) if estimated
                                 else (msgs_schema.JOINT_STATES, msgs_schema.ODOM))
        paired = self.sampler(paired_topic, STATE_SAMPLE_HISTORY, raw=True)
        last = [-1]

        def on_trigger(msg: bytes) -> None:
            key = cycle_key(msg)
            if key == last[0]:  # re-sent: a stage downstream may lack our output (a trajectory generator that
                self.republish_last()  # missed the first state waited for ever, once in about 30 launches)
                return
            if not self.accept_newer(trigger, key, last[0]):
                return
            paired.take()
            newest = paired.latest
            if newest is not None and cycle_key(newest) > key:
                self.superseded_states += 1  # behind: the next state is already half in; act on that one
                return
            match = paired.with_key(key)
            if match is None:
                self.reject("unmatched_state", f"no {paired_topic} of the {trigger} stamp {key * 1e-9:.4f} s: "
                                               "state skipped")
                return
            last[0] = key
            handler({trigger: msg, paired_topic: match})

        self.add_trigger(self.sampler(trigger, STATE_SAMPLE_HISTORY, raw=True), on_trigger)

    def periodic_loop(self, period_s: float, handler: Callable[[], None], stop: threading.Event,
                      max_catch_up_s: float = 0.0) -> None:
        """The body of a realtime loop: ``handler()`` under ``self.lock`` every ``period_s`` of wall time.

        A late tick drops the missed ones (as a ROS timer does), unless they are at most ``max_catch_up_s``
        behind: those run back to back, so the ticks keep up with the wall clock on average."""
        next_tick = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            if now < next_tick:
                stop.wait(next_tick - now)
                continue
            next_tick += period_s
            if next_tick < now - max_catch_up_s:
                next_tick = now + period_s
            with self.lock:
                handler()

    def accept_newer(self, topic: str, key: int, last_key: int) -> bool:
        """Realtime inputs: False (counted) for a stamp from the future or not newer than ``last_key``."""
        if self.reject_future_stamp(topic, key):
            return False
        if key <= last_key:
            self.reject("stale_stamp", f"{topic} stamped {key * 1e-9:.4f} s, not newer than the last cycle "
                                       f"{last_key * 1e-9:.4f} s: dropped")
            return False
        return True

    def republish_last(self) -> None:
        """Send the newest message of every schema topic this node publishes again (a re-sent cycle)."""
        for publisher in self._schema_publishers:
            if getattr(publisher, "last_msg", None) is not None:
                publisher.publish(publisher.last_msg)

    def _uses_sim_time(self) -> bool:
        """Stamps are simulated time; they can only be compared with the node clock under use_sim_time."""
        return bool(self.get_parameter("use_sim_time").value)

    # --------------------------------------------------------------------------- timing and diagnostics
    def timed(self, work: Callable[[], None]) -> None:
        """Run one cycle, timing its wall time and its thread's CPU time (wall well above CPU: the cycle
        waited, for a core or for the GIL; the two equal: it computed all along)."""
        start, start_cpu = time.perf_counter(), time.thread_time()
        if self._first_cycle_cpu is None:
            self._first_cycle_cpu = time.process_time()
        work()
        self._cycle_ms.append((time.perf_counter() - start) * 1e3)
        self._cycle_cpu_ms.append((time.thread_time() - start_cpu) * 1e3)
        self.cycles += 1
        if self.cycles % DIAGNOSTICS_EVERY_CYCLES[self.mode] == 0:
            self.publish_diagnostics()

    def record_stages(self, stages_us: dict[str, float]) -> None:
        """Wall times [us] of this cycle's stages (``anymal_lqr.control.cycle.StageTimes`` names)."""
        for name, value in stages_us.items():
            samples = self._stage_us.get(name)
            if samples is None:
                samples = self._stage_us[name] = RecentSamples(RECENT_SAMPLES)
            samples.append(value)

    def diagnostic_values(self) -> dict[str, float]:
        """Node-specific values; subclasses extend."""
        return {}

    def diagnostic_level(self) -> bytes:
        """DiagnosticStatus level of this node's status (OK; subclasses raise it in a degraded mode)."""
        return DiagnosticStatus.OK

    def diagnostic_snapshot(self) -> dict[str, float]:
        """The key/value pairs of this node's next DiagnosticStatus."""
        cycle_median, cycle_p99 = self._cycle_ms.percentiles(50, 99) if len(self._cycle_ms) else (0.0, 0.0)
        cpu_median, cpu_p99 = self._cycle_cpu_ms.percentiles(50, 99) if len(self._cycle_cpu_ms) else (0.0, 0.0)
        values = {
            "cycles": float(self.cycles),
            "cycle_ms_median": cycle_median,
            "cycle_ms_p99": cycle_p99,
            "cycle_cpu_ms_median": cpu_median,
            "cycle_cpu_ms_p99": cpu_p99,
            # Everything the process spent since its first cycle (its loops, DDS and executor threads, the input
            # decoding outside the timed cycle), per cycle: what the node costs the machine.
            "process_cpu_ms_per_cycle": (float("nan") if self._first_cycle_cpu is None or self.cycles < 2 else
                                         (time.process_time() - self._first_cycle_cpu) * 1e3 / (self.cycles - 1)),
            "node_cpu_ms_per_cycle": (float("nan") if self.cycles < 1 else self.callback_cpu_s * 1e3 / self.cycles),
            **self.diagnostic_values(),
            **self.rejections.diagnostic_values(),
            **(self.skipped_states.diagnostic_values() if self.skipped_states.processed else {}),
            **({"superseded_states": float(self.superseded_states)} if self.mode == "realtime" else {}),
            "realtime_priority": float(self.realtime_priority_in_force),
        }
        for name, samples in self._stage_us.items():
            values[f"{name}_median"], values[f"{name}_p99"] = samples.percentiles(50, 99)
        return values

    def publish_diagnostics(self) -> None:
        values = self.diagnostic_snapshot()
        status = DiagnosticStatus(level=self.diagnostic_level(), name=self.graph_name, message=self.mode,
                                  hardware_id="anymal_b_sim")
        status.values = [KeyValue(key=k, value=repr(float(v))) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self._diag_pub.publish(msg)

