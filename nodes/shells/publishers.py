"""The publishers of a graph node: counted (what the launcher checks a bag against) and, for topics no node of the
graph reads, sent only while read."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


class CountingPublisher:
    """An rclpy Publisher that counts its ``publish`` calls into ``counts[topic]``."""

    def __init__(self, publisher: Any, counts: dict[str, int]) -> None:
        self._publisher = publisher
        self._counts = counts
        self.last_msg: Any = None
        self.topic = publisher.topic_name
        counts.setdefault(self.topic, 0)

    def publish(self, msg: Any) -> None:
        self._publisher.publish(msg)
        self._counts[self.topic] += 1
        self.last_msg = msg

    def publish_if_read(self, make: Callable[[], Any]) -> None:
        """Publish ``make()`` only while the topic has a reader (a topic no node of the graph reads: the viewer, the
        bridge, a bag or a user's echo do); else build nothing, and a re-sent cycle re-sends nothing older."""
        if self._publisher.get_subscription_count() > 0:
            self.publish(make())
        else:
            self.last_msg = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._publisher, name)
