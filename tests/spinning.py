"""What the ROS tests share: spinning a test's executor until a condition holds, and a sender's realtime
publishers and raw reader (``realtime_probe``)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


def spin_until(executor: Any, done: Callable[[], bool], timeout_s: float, each: Callable[[], None] | None = None,
               period_s: float = 0.01) -> bool:
    """Spin ``executor`` until ``done()`` or ``timeout_s`` of wall time; ``each()`` after every spin; returns
    ``done()``. A MultiThreadedExecutor spins in a thread (``spin``), because its ``spin_once`` hands the callback to
    its pool and returns before it ran."""
    from rclpy.executors import MultiThreadedExecutor

    deadline = time.monotonic() + timeout_s
    if isinstance(executor, MultiThreadedExecutor):
        threading.Thread(target=executor.spin, daemon=True).start()
        while not done() and time.monotonic() < deadline:
            time.sleep(period_s)
            if each is not None:
                each()
        return done()
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=period_s)
        if each is not None:
            each()
    return done()


@dataclass
class RealtimeProbe:
    """A test node's publishers of some schema topics and its raw reader of one, with the realtime QoS."""

    publishers: dict[str, Any]
    subscription: Any
    received: list[bytes] = field(default_factory=list)

    def connected(self) -> bool:
        """Every publisher has a subscriber and the read topic a publisher (discovery is done)."""
        return (all(p.get_subscription_count() > 0 for p in self.publishers.values())
                and self.subscription.get_publisher_count() > 0)


def realtime_probe(sender: Any, publish: tuple[str, ...], read: str) -> RealtimeProbe:
    """Publishers of ``publish`` and a reader of ``read`` (CDR bytes into ``received``) on ``sender``, each with the
    schema's realtime QoS, as a node under test meets them."""
    import msgs_schema

    schema = msgs_schema.load()
    publishers = {t: sender.create_publisher(schema[t].msg_class, t, schema[t].qos("realtime")) for t in publish}
    received: list[bytes] = []
    subscription = sender.create_subscription(schema[read].msg_class, read, received.append,
                                              schema[read].qos("realtime"), raw=True)
    return RealtimeProbe(publishers, subscription, received)
