"""The realtime triggers of a process's nodes, waited on by one thread (``ProcessTriggers``)."""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

from nodes.wire.sampling import SamplerWaitSet, TopicSampler

if TYPE_CHECKING:
    from nodes.shells.base import GraphNode

REALTIME_SWITCH_INTERVAL_S = 0.0005
"""GIL switch interval of a process running realtime loops (``sys.setswitchinterval``; Python's default 5 ms
is two control periods: the executor thread's callbacks or the loop could wait that long for the GIL)."""
_collecting: ProcessTriggers | None = None
"""Set inside ``collecting_triggers``: the nodes built meanwhile give their triggers to it."""


class ProcessTriggers:
    """The realtime triggers (``GraphNode.add_trigger``) of the nodes of one process, waited on by one thread.

    One thread per node was the way to keep a busy node from holding the GIL against another one's messages
    (``SamplerWaitSet``); in a container the nodes' cycles follow one another anyway, and three trigger threads
    woke on every state and passed the GIL between them. Here one wait set covers every node's triggers; those
    ready together run by the nodes' ``TRIGGER_RANK`` (the state estimator, then the controller, whose command
    waits for nothing but the state, then the planner and the trajectory generator), each under its node's lock,
    its CPU time charged to that node. The host of a single node runs its triggers the same way; a node built
    outside ``collecting_triggers`` (a test's) starts its own trigger thread."""

    def __init__(self) -> None:
        self._entries: list[tuple[GraphNode, TopicSampler, Callable[[Any], None]]] = []

    def add(self, node: GraphNode, triggers: list[tuple[TopicSampler, Callable[[Any], None]]]) -> None:
        self._entries += [(node, sampler, handler) for sampler, handler in triggers]

    def __len__(self) -> int:
        return len(self._entries)

    def _ordered(self) -> list[tuple[GraphNode, TopicSampler, Callable[[Any], None]]]:
        """By ``TRIGGER_RANK``, and in registration order within a rank (a stable sort)."""
        return sorted(self._entries, key=lambda entry: entry[0].TRIGGER_RANK)

    def dispatch_order(self) -> list[str]:
        """The node of each trigger, in the order triggers ready together run."""
        return [node.graph_name for node, _, _ in self._ordered()]

    def run(self, stop: threading.Event) -> None:
        """Wait on every trigger and dispatch each message until ``stop`` is set (the host's thread)."""
        entries = self._ordered()
        sys.setswitchinterval(min(sys.getswitchinterval(), REALTIME_SWITCH_INTERVAL_S))
        handlers = {id(sampler): (node, handler) for node, sampler, handler in entries}
        wait_set = SamplerWaitSet([sampler for _, sampler, _ in entries], entries[0][0].context)
        with wait_set.held():
            while not stop.is_set():
                for sampler in wait_set.wait(0.1):
                    node, handler = handlers[id(sampler)]
                    start = time.thread_time()
                    msg = sampler.take()
                    if msg is not None:
                        with node.lock:
                            handler(msg)
                    node.callback_cpu_s += time.thread_time() - start


@contextlib.contextmanager
def collecting_triggers() -> Iterator[ProcessTriggers]:
    """Nodes built in this block give their realtime triggers to the yielded ``ProcessTriggers`` (a container's
    host runs it in one thread) instead of starting a trigger thread each."""
    global _collecting
    triggers = ProcessTriggers()
    _collecting = triggers
    try:
        yield triggers
    finally:
        _collecting = None


def collector() -> ProcessTriggers | None:
    """The ``ProcessTriggers`` of the ``collecting_triggers`` block in progress (None outside one)."""
    return _collecting
