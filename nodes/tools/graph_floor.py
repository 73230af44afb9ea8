"""``python -m nodes.tools.graph_floor``: the lockstep graph with the work taken out, i.e. what the chain of four processes
costs on this machine before any node computes anything.

Four relay processes stand in for the emulator, footstep_mpc, trajectory_generator and controller. Each has the
node's 400 Hz subscriptions and publishers, taken from ``msgs_schema`` (topics, types, lockstep QoS), as CDR bytes
under rclpy's events executor and ``use_sim_time``, as the lockstep nodes run. A relay publishes its outputs of
cycle n once it has received cycle n of every input. It counts the messages and does not decode them, and it
does no other work. The emulator relay sends the first state, then state n + 1 for the command of cycle n.
With ``--launcher``, a fifth process takes /odom, /joint_states and /joint_command every 5 ms, as the launcher
does (``nodes.launch.recorder``).

``--mode realtime``: the same processes with the realtime QoS (best-effort, depth 1). The emulator relay publishes
every 2.5 ms of wall time and the others publish once per /joint_states (their trigger in realtime). In both
modes /clock goes every 20th time, as the emulator sends it, and a topic nobody reads is not published, as
/imu/data and the ZMP plan are not. The relays' CPU per cycle is then the share of the machine that the graph's messages take at 400 Hz.

The real-time factor this prints (lockstep: cycles x 2.5 ms / wall time) is an upper bound on what the lockstep
graph can reach here. Each relay's process CPU per cycle is what a node pays for its messages alone. The messages are the
schema types' default values, a few bytes to a few kB shorter than the graph's: the copies that saves cost
nanoseconds against the microseconds of a delivery.

    .venv/bin/python -m nodes.tools.graph_floor --cycles 4000 --launcher
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import msgs_schema
from nodes.launch.recorder import LOCKSTEP_TAKE_PERIOD_S, RECORDER_QUEUE_DEPTH, REALTIME_SAMPLE_PERIOD_S

RELAYS = ("emulator", "footstep_mpc", "trajectory_generator", "controller")
"""The lockstep chain, in the order a cycle passes through it."""
LAUNCHER_TOPICS = (msgs_schema.ODOM, msgs_schema.JOINT_STATES, msgs_schema.JOINT_COMMAND)
LAUNCHER_TAKE_PERIOD_S = {"lockstep": LOCKSTEP_TAKE_PERIOD_S, "realtime": REALTIME_SAMPLE_PERIOD_S}
"""As the launcher (``nodes.launch.recorder``): every message taken in lockstep; realtime samples the newest."""
CLOCK_EVERY = 20
"""/clock every 20th state (the emulator's default ``clock_period_s``, 50 ms)."""
REALTIME_QUIET_S = 1.0
"""Realtime: a relay that received no state for this long has seen the last one."""
STATE_SOURCE = "ground_truth"
PROG = "python -m nodes.tools.graph_floor"
READY = "graph_floor: ready"
RESULT = "graph_floor: result "
"""A relay's two lines to the parent on stdout. Fast DDS may print its own lines there too (SHM warnings):
the parent reads only the ones that start so."""
PERIOD_S = 1.0 / msgs_schema.load()[msgs_schema.JOINT_STATES].rate_hz
"""The control period: one state per period (the schema's 400 Hz)."""


@dataclass(frozen=True)
class RelayTopics:
    """The 400 Hz topics one node of the graph reads and writes every cycle (from ``msgs_schema``)."""

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


def relay_topics(name: str) -> RelayTopics:
    """``name``'s per-cycle inputs (published by another of the four) and outputs, as in the lockstep graph."""
    schema = msgs_schema.load()
    per_cycle = [t for t in schema.topics.values() if (t.rate_hz >= 400 or t.name == msgs_schema.CLOCK) and not t.derived]
    inputs = tuple(t.name for t in per_cycle if name in t.subscribers
                   and any(t.published_with(other, STATE_SOURCE) for other in RELAYS if other != name))
    outputs = tuple(t.name for t in per_cycle if t.published_with(name, STATE_SOURCE))
    return RelayTopics(inputs, outputs)


def readers(topic: str, launcher: bool) -> int:
    """How many of the floor's processes read ``topic`` (the /clock readers of use_sim_time not counted)."""
    return sum(topic in relay_topics(n).inputs for n in RELAYS) + (launcher and topic in LAUNCHER_TOPICS)


@dataclass(frozen=True)
class RelayResult:
    """One relay's cycles and its process CPU time per cycle [us], from its first cycle to its last."""

    name: str
    cycles: int
    publishes_per_cycle: float
    """Messages sent per cycle, on average (/clock every 20th cycle, an unread topic never)."""
    process_cpu_per_cycle_us: float
    wall_s: float
    """From the relay's first publish to its last; the emulator's: to the last cycle's command."""


def _run_relay(name: str, cycles: int, launcher: bool, mode: str, period_s: float) -> RelayResult:
    import rclpy
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    schema = msgs_schema.load()
    topics = relay_topics(name)
    rclpy.init()
    node = Node(f"floor_{name}", parameter_overrides=[Parameter("use_sim_time", value=True)])
    # Matched counts from DDS's own endpoint matching (matched events), not from the ROS graph: the graph may list
    # a reader before its DDS reader has matched the writer, and what the writer sends until then is lost.
    matched: dict[tuple[str, str], int] = {}

    def on_matched(kind: str, topic: str) -> Any:
        return lambda status: matched.__setitem__((kind, topic), status.current_count)

    publishers = [node.create_publisher(schema[t].msg_class, t, schema[t].qos(mode),
                                        event_callbacks=PublisherEventCallbacks(matched=on_matched("pub", t)))
                  for t in topics.outputs]
    payloads = [serialize_message(schema[t].msg_class()) for t in topics.outputs]
    counts = dict.fromkeys(topics.inputs, 0)
    # The emulator's state n + 1 answers the command of cycle n; every other relay answers cycle n with cycle n.
    lead = 0 if name == "emulator" else 1
    published, sent = [0], [0]
    cpu_start, wall_start = [0.0], [0.0]

    realtime = mode == "realtime"
    read = [True] * len(publishers)
    last_in = [time.monotonic()]

    def publish() -> None:
        if published[0] == 0:
            wall_start[0] = time.monotonic()
        if published[0] == 1:
            cpu_start[0] = time.process_time()
        for publisher, payload, is_read in zip(publishers, payloads, read, strict=True):
            if publisher.topic_name == msgs_schema.CLOCK and published[0] % CLOCK_EVERY:
                continue
            if is_read:
                publisher.publish(payload)
                sent[0] += 1
        published[0] += 1

    def on_message(topic: str) -> None:
        counts[topic] += 1
        last_in[0] = time.monotonic()
        if realtime:
            if topic == msgs_schema.JOINT_STATES:
                publish()
        elif published[0] < cycles and min(counts.values()) >= published[0] + lead:
            publish()

    subscriptions = [node.create_subscription(schema[t].msg_class, t, lambda _data, t=t: on_message(t),
                                              schema[t].qos(mode), raw=True,
                                              event_callbacks=SubscriptionEventCallbacks(matched=on_matched("sub", t)))
                     for t in topics.inputs]
    executor = EventsExecutor()
    executor.add_node(node)
    expected = {t: readers(t, launcher) for t in topics.outputs if t != msgs_schema.CLOCK}
    # Ready once matched both ways: a reader that has not yet matched a writer drops what that writer sends, and
    # a lockstep chain whose first message is lost never starts (the graph's emulator re-sends it; the floor waits).
    while (any(matched.get(("pub", t), 0) < n for t, n in expected.items())
           or any(matched.get(("sub", t), 0) < 1 for t in topics.inputs)):
        executor.spin_once(timeout_sec=0.01)
    # A topic nobody reads is not published (the emulator's /imu/data without the estimator, as the nodes do).
    read = [t == msgs_schema.CLOCK or matched.get(("pub", t), 0) > 0 for t in topics.outputs]
    print(READY, flush=True)
    if name == "emulator":
        sys.stdin.readline()  # the parent's go: every relay's readers have matched
        publish()
    if realtime and name == "emulator":  # the 400 Hz physics clock
        next_tick = time.monotonic() + period_s
        while published[0] < cycles and rclpy.ok():
            executor.spin_once(timeout_sec=max(next_tick - time.monotonic(), 0.0))
            if time.monotonic() >= next_tick:
                next_tick += period_s
                publish()
    elif realtime:
        last_in[0] = time.monotonic() + 30.0  # the first state comes once every relay is ready
        while time.monotonic() - last_in[0] < REALTIME_QUIET_S and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    else:
        while published[0] < cycles and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    cpu = time.process_time() - cpu_start[0]
    if name == "emulator" and not realtime:  # the command of the last cycle closes the run
        while min(counts.values()) < cycles and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    wall = time.monotonic() - wall_start[0]
    # The last outputs reach their readers before the writers go (the acknowledgements of a reliable writer).
    from rclpy.duration import Duration

    for publisher in publishers:
        publisher.wait_for_all_acked(Duration(seconds=1))
    result = RelayResult(name, published[0], sent[0] / max(published[0], 1), cpu / max(published[0] - 1, 1) * 1e6,
                         wall)
    node.destroy_node()
    rclpy.try_shutdown()
    return result


def _run_launcher(cycles: int, mode: str) -> int:
    import rclpy
    from rclpy.node import Node

    from nodes.wire.sampling import SampledCallbackGroup, TopicSampler

    schema = msgs_schema.load()
    rclpy.init()
    node = Node("floor_launcher")
    group = SampledCallbackGroup()
    samplers = []
    for t in LAUNCHER_TOPICS:
        qos = schema[t].qos(mode)
        qos.depth = RECORDER_QUEUE_DEPTH if mode == "lockstep" else 1
        samplers.append(TopicSampler(node.create_subscription(schema[t].msg_class, t, lambda _m: None, qos, raw=True,
                                                              callback_group=group)))
    while any(s.subscription.get_publisher_count() < 1 for s in samplers) and rclpy.ok():  # matched both ways
        time.sleep(0.01)
    print(READY, flush=True)
    taken = 0
    end = time.monotonic() + 30.0 + cycles * PERIOD_S  # realtime: the stand-in reads while the relays run
    while (taken < cycles * len(samplers) if mode == "lockstep" else time.monotonic() < end) and rclpy.ok():
        time.sleep(LAUNCHER_TAKE_PERIOD_S[mode])
        got = sum(len(s.take_all()) for s in samplers)
        taken += got
        if mode == "realtime" and taken and not got:
            break  # the states stopped

    node.destroy_node()
    rclpy.try_shutdown()
    return taken


@dataclass(frozen=True)
class FloorReport:
    """The floor of the graph: cycles, wall time [s], real-time factor, the relays' CPU per cycle."""

    mode: str
    cycles: int
    wall_s: float
    real_time_factor: float
    deliveries_per_cycle: int
    launcher_taken: int | None
    """Messages the launcher's stand-in took (None without ``--launcher``): 3 per cycle, if none was lost."""
    relays: tuple[RelayResult, ...]
    machine_speed: dict[str, dict[str, float]]
    """The fixed yardstick before and after (``anymal_lqr.experiments.machine_speed``), as the launcher reports it."""


def measure_floor(cycles: int, launcher: bool, mode: str = "lockstep", period_s: float = PERIOD_S,
                  timeout_s: float = 600.0) -> FloorReport:
    """Run the floor graph in ``mode`` for ``cycles`` cycles in a free ROS domain (``domain_coordinator``)."""
    import domain_coordinator

    from anymal_lqr.experiments.machine_speed import machine_speed_entry, measure_machine_speed

    if cycles < 2:
        raise ValueError(f"cycles={cycles} must be >= 2")
    if mode not in msgs_schema.MODES:
        raise ValueError(f"mode={mode!r} must be one of {msgs_schema.MODES}")
    names = [*RELAYS, *(["launcher"] if launcher else [])]
    speed_before = measure_machine_speed()
    with domain_coordinator.domain_id() as domain_id:
        env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
        procs = {n: subprocess.Popen([sys.executable, "-m", "nodes.tools.graph_floor", "--relay", n, "--cycles", str(cycles),
                                      "--mode", mode]
                                     + (["--launcher"] if launcher else []), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env) for n in names}
        try:
            for n, proc in procs.items():
                said = []
                while (line := proc.stdout.readline()).strip() != READY:
                    if not line:  # its output ended before the ready line
                        raise RuntimeError(f"relay {n} did not start (said {''.join(said)!r}, exit code {proc.wait()})")
                    said.append(line)
            procs["emulator"].stdin.write("go\n")
            procs["emulator"].stdin.flush()
            outputs = {n: proc.communicate(timeout=timeout_s)[0] for n, proc in procs.items()}
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.kill()
    for n, proc in procs.items():
        if proc.returncode != 0:
            raise RuntimeError(f"relay {n} failed with exit code {proc.returncode}")
    results = {n: _result(n, outputs[n]) for n in names}
    relays = tuple(RelayResult(**results[n]) for n in RELAYS)
    deliveries = sum(readers(t, launcher) for n in RELAYS for t in relay_topics(n).outputs)
    wall = relays[0].wall_s
    return FloorReport(mode, cycles, wall, cycles * period_s / wall, deliveries,
                       results["launcher"]["taken"] if launcher else None, relays,
                       machine_speed_entry(speed_before, measure_machine_speed()))


def _result(name: str, stdout: str) -> dict[str, Any]:
    """The result line of a relay's output (``RESULT``), other lines passed over."""
    lines = [line[len(RESULT):] for line in stdout.splitlines() if line.startswith(RESULT)]
    if len(lines) != 1:
        raise RuntimeError(f"relay {name} printed {len(lines)} result lines, not 1: {stdout!r}")
    return json.loads(lines[0])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--cycles", type=int, default=4000, help="control cycles to run (2.5 ms of simulated time each)")
    parser.add_argument("--launcher", action="store_true", help="also the launcher's readers of the state and command")
    parser.add_argument("--mode", choices=msgs_schema.MODES, default="lockstep",
                        help="lockstep: each cycle waits for the last; realtime: the states come at 400 Hz of wall time")
    parser.add_argument("--report", type=Path, metavar="FILE", help="also write the JSON report here "
                        "(anymal-lqr perf-report --floor-report FILE tables it)")
    parser.add_argument("--relay", choices=[*RELAYS, "launcher"], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.cycles < 2:
        parser.error(f"--cycles={args.cycles} must be >= 2")
    if args.relay == "launcher":
        print(RESULT + json.dumps({"taken": _run_launcher(args.cycles, args.mode)}))
        return 0
    if args.relay is not None:
        print(RESULT + json.dumps(asdict(_run_relay(args.relay, args.cycles, args.launcher, args.mode, PERIOD_S))))
        return 0
    report = measure_floor(args.cycles, args.launcher, args.mode)
    cpu_us = sum(r.process_cpu_per_cycle_us for r in report.relays)
    print(f"floor of the {report.mode} graph: {report.cycles} cycles in {report.wall_s:.2f} s, real-time factor "
          f"{report.real_time_factor:.3f}; {report.deliveries_per_cycle} deliveries per cycle, the relays' CPU "
          f"{cpu_us:.0f} us per cycle ({cpu_us / (2 * 2500):.0%} of 2 cores at 400 Hz)"
          f"{' (the launcher reading too)' if report.launcher_taken is not None else ''}", file=sys.stderr)
    for relay in report.relays:
        print(f"  {relay.name:22s} {relay.publishes_per_cycle:4.2f} publishes per cycle, process CPU "
              f"{relay.process_cpu_per_cycle_us:6.0f} us per cycle", file=sys.stderr)
    text = json.dumps(asdict(report), indent=2)
    print(text)
    if args.report is not None:
        args.report.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
