"""The launcher: starts the graph, records the run until it ends, stops the graph and assembles the report.

``Launcher.run`` starts the nodes in the launch description's order (``nodes.launch.processes``), waits
until every schema topic a launched node publishes has its publishers, and lets the run recorder
(``nodes.launch.recorder``) record until the state of ``--duration`` arrived (or the robot fell). It then
waits at most 1 s for a diagnostics message of every node, stops the graph and returns the exit code and
the report. While the graph runs it checks every ``SUPERVISE_PERIOD_S`` for SIGINT/SIGTERM, dead nodes
and ``--timeout-s``: a dead node whose entry allows it is respawned, anything else ends the run with its
exit code (``GraphStopped``). A node that raised ends the run as a node failure (exit 3) even when the fall that
follows it was seen first.

With ``--record DIR`` a second launcher node (``nodes.tools.bag_recorder``) writes the schema topics to a
rosbag2 bag (MCAP by default) from before the emulator's first state until every node has stopped,
then closes it, also on SIGINT/SIGTERM. Each node prints its publisher-side message counts when it
stops; the report's ``recording`` section compares them with the recorded counts per topic
(``lost`` = published - recorded: 0 in lockstep, counted drops in realtime).
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Iterator
from typing import Any

import msgs_schema
from anymal_lqr.errors import AnymalLqrError
from anymal_lqr.experiments.machine_speed import machine_speed_entry, measure_machine_speed
from nodes.launch.console import Console
from nodes.launch.description import LaunchConfig
from nodes.launch.processes import GraphProcesses, process_argv, stop_processes
from nodes.launch.recorder import RunRecorder
from nodes.tools.bag_recorder import PUMP_PERIOD_S, BagRecorder

EXIT_OK = 0
EXIT_FELL = 1
EXIT_USAGE = 2
EXIT_NODE_DIED = 3
EXIT_TIMEOUT = 4
EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM

FINAL_DIAGNOSTICS_WAIT_S = 1.0
FAILED_NODE_EXIT_WAIT_S = 5.0
"""How long a process that printed a node's exception is given to exit before the launcher reports the
failure without its exit code (``Launcher._stop_if_a_node_raised``)."""
SUPERVISE_PERIOD_S = 0.05
PROGRESS_PERIOD_S = 0.1


class GraphStopped(Exception):
    """Ends the launch early with ``exit_code``; ``message`` goes to stderr."""

    def __init__(self, exit_code: int, message: str) -> None:
        super().__init__(message)
        self.exit_code = exit_code
        self.message = message


class Launcher:
    """One launch: the graph's processes, the run recorder (and bag recorder) and the signals, from start to
    report."""

    def __init__(self, config: LaunchConfig, domain_id: int) -> None:
        self.config = config
        self.domain_id = domain_id
        self.console = Console(config.quiet)
        self.nodes = GraphProcesses(domain_id, self.console)
        self._signal: int | None = None
        self._signals_seen = 0
        self._started_wall = time.monotonic()
        self._last_supervise = 0.0
        self.bag: BagRecorder | None = None
        self._last_pump = 0.0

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
            try:
                try:
                    self.console.note(
                        f"domain id {self.domain_id}, mode {cfg.mode}, gait {cfg.gait_resolved}, "
                        f"command {cfg.command}, {cfg.duration_s:g} s"
                    )
                    speed_before = measure_machine_speed()  # the yardstick without the graph's load
                    self._start_graph()
                    self._record()
                    report = recorder.report(time.monotonic() - self._started_wall, self.domain_id)
                    report["respawns"] = dict(self.nodes.respawns)
                    code = EXIT_FELL if recorder.metrics.fell else EXIT_OK
                except GraphStopped as stop:
                    self.console.close_bar()
                    self.console.error(stop.message)
                    code = stop.exit_code
                finally:
                    self.console.close_bar()
                    stop_processes(self.nodes.processes, self.console, lambda: self._signals_seen > 1,
                                   idle=self._spin_for if self.bag is not None else None)
                    if report is not None:
                        report["machine_speed"] = machine_speed_entry(speed_before, measure_machine_speed())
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
            self.executor.spin_once(timeout_sec=min(remaining, PUMP_PERIOD_S))
            if self.bag is not None:
                self.bag.pump()

    def _publishers(self, schema: Any, name: str) -> list[tuple[Any, str]]:
        """(process, node) of every launched node that publishes ``name``."""
        return [(p, node) for p in self.nodes.processes for node in p.node_names if node in schema[name].publishers]

    def _published(self, schema: Any, name: str) -> int | None:
        """What the launched nodes reported publishing on ``name``; None if unknown (a process respawned, was
        killed before its nodes reported, or no launched node publishes it)."""
        publishers = self._publishers(schema, name)
        if not publishers or any(p.respawned or node not in p.published for p, node in publishers):
            return None
        return sum(p.published[node].get(name, 0) for p, node in publishers)

    def _close_bag(self) -> dict[str, Any]:
        """Drain what is still queued (``BagRecorder.drain``), close the bag, and compare its counts with
        the nodes' own (None where a node did not report, e.g. it was killed)."""
        assert self.bag is not None
        schema = msgs_schema.load()
        reported = {name: self._published(schema, name) for name in self.bag.counts if not schema[name].derived}
        # Lockstep loses nothing (reliable, deep queues): wait for every message the nodes reported.
        self.bag.drain(self._spin_for, expected={name: n for name, n in reported.items() if n} if
                       self.config.mode == "lockstep" else None)
        self.bag.close()
        recorded = self.bag.counts
        topics: dict[str, dict[str, int | None]] = {}
        for name, count in recorded.items():
            if schema[name].derived:
                topics[name] = {"published": None, "recorded": count, "lost": 0, "derived": True}
                continue  # written by the recorder itself from the states it recorded (msgs_schema: derived)
            published = reported[name]
            if published is None and not self._publishers(schema, name):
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
        self.executor.spin_once(timeout_sec=min(timeout_s, PUMP_PERIOD_S) if self.bag is not None else timeout_s)
        if self.bag is not None and time.monotonic() - self._last_pump >= PUMP_PERIOD_S:
            self._last_pump = time.monotonic()
            self.bag.pump()
        now = time.monotonic()
        if now - self._last_supervise >= SUPERVISE_PERIOD_S:
            self._last_supervise = now
            self._supervise()

    def _supervise(self) -> None:
        if self._signal is not None:
            name = signal.Signals(self._signal).name
            raise GraphStopped(128 + self._signal, f"received {name}, stopping the graph")
        died = self.nodes.reap()
        if died is not None:
            raise GraphStopped(EXIT_NODE_DIED, died)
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
        deadline = self._started_wall + cfg.startup_timeout_s
        started: list[str] = []
        for entry in cfg.processes:
            if entry.wait_for_previous and started:
                # A user's own node standing in for an excluded one is waited for too (--exclude).
                self._wait_for_publishers(tuple(started) + cfg.external, deadline,
                                          f"nodes {', '.join(started + list(cfg.external))}")
            self._supervise()
            try:
                self.nodes.start(entry, process_argv(entry, cfg))
            except OSError as exc:
                raise GraphStopped(EXIT_NODE_DIED, f"could not start {entry.name}: {exc}") from None
            started.extend(entry.node_names)
        self._wait_for_publishers(cfg.launch.names + cfg.external, deadline, "the graph")
        topics = sum(
            1 for t in msgs_schema.load().topics.values()
            if any(t.published_with(n, cfg.state_source) for n in cfg.launch.names)
        )
        self.console.note(
            f"graph running: {topics} topics have their publishers "
            f"({time.monotonic() - self._started_wall:.1f} s)"
        )

    def _record(self) -> None:
        cfg, rec = self.config, self.recorder
        self.console.open_bar(cfg.duration_s, f"{cfg.mode} {cfg.gait_resolved}")
        last_progress = 0.0
        announced = False
        while not rec.finished:
            self._tick()
            if not announced and rec.first_key is not None:  # the emulator's start gate has opened
                announced = True
                self.console.note(f"robot stepping: first state t={rec.first_key / 1e9:.4f} s "
                                  f"({time.monotonic() - self._started_wall:.1f} s)")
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
        self._stop_if_a_node_raised()

    def _stop_if_a_node_raised(self) -> None:
        """A node that raised ends the run as its failure (exit code 3), also when the robot fell, or the run
        reached its end, before that node's process had exited: the fall follows from the failure (nobody
        commands the joints), and the verdict must not depend on which of the two the launcher saw first.
        A process that respawns is left to ``_supervise``."""
        for p in self.nodes.processes:
            if p.failure is None or p.entry.respawn:
                continue
            deadline = time.monotonic() + FAILED_NODE_EXIT_WAIT_S
            while p.poll() is None and time.monotonic() < deadline:
                self._tick()  # reaps it (GraphStopped with its exit code) once it exited
            died = self.nodes.reap()
            raise GraphStopped(EXIT_NODE_DIED, died or f"{p.label} did not exit within "
                                                       f"{FAILED_NODE_EXIT_WAIT_S:g} s after: {p.failure}")
