"""The bag recorder node: raw (CDR) subscriptions to schema topics, written unchanged to a rosbags bag.

Used by ``anymal-lqr-launch --record DIR`` in the launcher's process (its own node ``bag_recorder``,
spun by the launcher's executor). Messages are never deserialised: ``create_subscription(raw=True)``
hands over the CDR bytes and ``anymal_lqr.bags.BagWriter`` appends them. Each message is logged at
the latest ``/clock`` received (simulated time, as ``ros2 bag record --use-sim-time``); ``/clock`` is
always subscribed for that, and recorded only if selected.

Queues keep the last ``RECORDER_QUEUE_DEPTH`` messages per topic, so nothing is lost while the
recorder keeps up; what it could not keep up with shows as published minus recorded in the
launcher's report (``recording.topics[*].lost``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgs_schema
from anymal_lqr.bags import STORAGES, BagError, BagTopic, BagWriter, stamp_ns_from_cdr, validate_new_bag_path

RECORDER_QUEUE_DEPTH = 1000
PUBLISHED_PREFIX = "published messages per topic: "
"""Start of the line ``anymal-lqr-node`` prints at shutdown with ``GraphNode.published`` as JSON: the
publisher-side counts the launcher compares the bag with."""


@dataclass(frozen=True)
class RecordConfig:
    """Attributes:
    path: the bag directory to create (must not exist).
    storage: ``mcap`` (default, as Jazzy) or ``sqlite3``.
    topics: schema topic names to record.
    """

    path: Path
    storage: str = "mcap"
    topics: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.storage not in STORAGES:
            raise BagError(f"storage={self.storage!r} must be one of {STORAGES}")
        known = msgs_schema.load().topics
        unknown = [t for t in self.topics if t not in known]
        if unknown:
            raise BagError(f"topics {unknown} are not in msgs_schema/topics.yaml (known: {', '.join(known)})")
        if not self.topics:
            raise BagError("no topics to record")
        if len(set(self.topics)) != len(self.topics):
            raise BagError(f"topics {list(self.topics)} lists a topic twice")
        validate_new_bag_path(self.path)

    @classmethod
    def parse(
        cls, path: str | Path, storage: str = "mcap", topics: str | Sequence[str] | None = None
    ) -> RecordConfig:
        """From CLI values: ``topics`` None/empty records every schema topic; a string is comma-separated."""
        if isinstance(topics, str):
            names = tuple(t.strip() for t in topics.split(",") if t.strip())
        else:
            names = tuple(topics or ())
        return cls(Path(path).expanduser().absolute(), storage, names or tuple(msgs_schema.load().topics))


class BagRecorder:
    """Records ``config.topics`` of the graph into ``config.path`` from a node in ``context``."""

    def __init__(self, context: Any, config: RecordConfig) -> None:
        from rclpy.node import Node

        self.config = config
        schema = msgs_schema.load()
        self.writer = BagWriter(
            config.path, [BagTopic(t, schema[t].type) for t in config.topics], config.storage
        )
        self.node = Node("bag_recorder", context=context, start_parameter_services=False)
        self.clock_ns = 0
        self.received = 0
        self.bad_clock = 0
        topics = set(config.topics) | {msgs_schema.CLOCK}
        for name in sorted(topics):
            spec = schema[name]
            qos = spec.qos()
            qos.depth = max(qos.depth, RECORDER_QUEUE_DEPTH)
            self.node.create_subscription(
                spec.msg_class, name, lambda data, t=name: self._on_message(t, data), qos, raw=True
            )

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per recorded topic."""
        return dict(self.writer.counts)

    def _on_message(self, topic: str, data: bytes) -> None:
        if topic == msgs_schema.CLOCK:
            try:
                self.clock_ns = max(self.clock_ns, stamp_ns_from_cdr(data))
            except BagError:
                self.bad_clock += 1
        if self.writer.closed or topic not in self.writer.counts:
            return
        self.received += 1
        self.writer.write(topic, self.clock_ns, data)

    def close(self) -> None:
        """Close the bag (metadata, MCAP footer) and destroy the node. Idempotent."""
        self.writer.close()
        if self.node is not None:
            self.node.destroy_node()
            self.node = None
