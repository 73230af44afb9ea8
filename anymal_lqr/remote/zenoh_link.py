"""The zenoh link between the robot's graph and a remote operator, without ROS: the shared, testable core.

Both ends use it: the ``bridge`` node (``nodes/shells/bridge_node.py``) and ``anymal-lqr operator``.

* Key expressions follow zenoh-bridge-ros2dds: topic ``/footstep_mpc/footholds`` under namespace ``anymal`` is
  the key ``anymal/footstep_mpc/footholds``; payloads are the topic's CDR bytes, unchanged.
* Robot -> operator: each forwarded topic has a wall-time rate limit (``RateLimiter``).
* Operator -> robot: ``InboundFilter`` accepts only ``<namespace>/cmd_vel`` (geometry_msgs/Twist CDR) and
  ``<namespace>/gait`` (std_msgs/String CDR, one of trot, pace, stand). Every other key, every payload above
  ``max_payload_bytes``, every payload that does not decode, every non-finite Twist and every message above the
  key's rate limit is dropped and counted by reason (``InboundCounters``). A Twist beyond ``CommandLimits`` is
  clamped, as footstep_mpc would.
* Security: the bridge listens on 127.0.0.1 by default. ``bridge_session_settings`` adds zenoh user/password
  authentication (``transport/auth/usrpwd`` with a dictionary file) and access control (``access_control``:
  default deny; the configured users may put only cmd_vel and gait, and subscribe to the telemetry keys).
"""

from __future__ import annotations

import ipaddress
import math
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from anymal_lqr.errors import AnymalLqrError, ConfigError
from anymal_lqr.planning.gait import GaitName
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.sim.loop import CommandLimits

TWIST_TYPE = "geometry_msgs/msg/Twist"
STRING_TYPE = "std_msgs/msg/String"
CMD_VEL_SUFFIX = "cmd_vel"
GAIT_SUFFIX = "gait"
DEFAULT_NAMESPACE = "anymal"
DEFAULT_LISTEN_ENDPOINT = "tcp/127.0.0.1:7447"
INBOUND_BURST = 3
"""Operator messages accepted back to back: a link's jitter can bunch 10 Hz commands closer than 1/limit; a
flood is still cut to the limit on average."""
LOG_EVERY_S = 5.0
"""Rate-limited logs: at most one line per reason and this many seconds."""

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")
_NAMESPACE = re.compile(r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*$")


class RemoteError(AnymalLqrError):
    """The remote link cannot be set up (bad endpoint, credentials file, zenoh refused the config)."""


class PayloadError(RemoteError):
    """A payload from the network was refused; ``reason`` is one of ``InboundCounters``' drop fields."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


# ---------------------------------------------------------------------------------------------- names
def check_namespace(namespace: str) -> str:
    """A zenoh key prefix without wildcards: ``anymal`` or ``site/anymal``."""
    if not isinstance(namespace, str) or not _NAMESPACE.match(namespace):
        raise ConfigError(
            f"namespace={namespace!r} must be one or more '/'-separated chunks of letters, digits, _ or - "
            "(no wildcards, no leading or trailing '/')"
        )
    return namespace


def topic_key(namespace: str, topic: str) -> str:
    """zenoh-bridge-ros2dds convention: ``<namespace>/<topic without its leading '/'>``."""
    if not topic.startswith("/") or topic == "/" or "*" in topic or "$" in topic:
        raise ConfigError(f"topic={topic!r} must be an absolute ROS topic name such as /odom")
    return f"{check_namespace(namespace)}/{topic.lstrip('/')}"


def check_endpoint(endpoint: str, option: str = "endpoint") -> str:
    """``tcp/HOST:PORT`` (also udp, tls, quic); the port in 1..65535."""
    match = _ENDPOINT.match(endpoint.strip()) if isinstance(endpoint, str) else None
    if match is None or not 1 <= int(match.group(3)) <= 65535:
        raise ConfigError(f"{option}={endpoint!r} must look like tcp/127.0.0.1:7447 (PROTOCOL/HOST:PORT)")
    return endpoint.strip()


def endpoint_is_loopback(endpoint: str) -> bool:
    host = _ENDPOINT.match(check_endpoint(endpoint)).group(2).strip("[]")  # type: ignore[union-attr]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# ---------------------------------------------------------------------------------------------- rate limits
class RateLimiter:
    """Lets at most ``rate_hz`` events per second of wall time through, ``burst`` of them back to back.

    Virtual scheduling (GCRA): an event passes if it is no earlier than its slot minus ``(burst - 1)`` periods;
    slots advance one period per passed event, so a faster source is cut to exactly ``rate_hz``. After a gap
    longer than one period the slots restart from now: a burst after a pause passes ``burst`` events, not more.
    """

    def __init__(self, rate_hz: float, burst: int = 1) -> None:
        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ConfigError(f"rate_hz={rate_hz!r} must be a positive finite number")
        if not (isinstance(burst, int) and burst >= 1):
            raise ConfigError(f"burst={burst!r} must be an integer >= 1")
        self.period_s = 1.0 / float(rate_hz)
        self._tolerance_s = (burst - 1) * self.period_s
        self._next_s: float | None = None

    def allow(self, now_s: float) -> bool:
        if self._next_s is not None and now_s < self._next_s - self._tolerance_s:
            return False
        late = self._next_s is None or now_s - self._next_s >= self.period_s
        self._next_s = (now_s if late else self._next_s) + self.period_s  # type: ignore[operator]
        return True


class LogThrottle:
    """Rate-limited logging: ``due(reason, now_s)`` is true at most once per ``every_s`` for each reason."""

    def __init__(self, every_s: float = LOG_EVERY_S) -> None:
        self.every_s = every_s
        self._last: dict[str, float] = {}

    def due(self, reason: str, now_s: float) -> bool:
        last = self._last.get(reason)
        if last is not None and now_s - last < self.every_s:
            return False
        self._last[reason] = now_s
        return True


# ---------------------------------------------------------------------------------------------- CDR
@cache
def typestore() -> Any:
    """rosbags' ROS 2 Jazzy typestore: CDR (de)serialisation of the standard messages without ROS."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def decode_cdr(payload: bytes, msgtype: str) -> Any:
    """The rosbags message of ``msgtype`` in ``payload``; ``PayloadError('malformed')`` if it does not decode."""
    try:
        return typestore().deserialize_cdr(bytes(payload), msgtype)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, UnicodeDecodeError, ... on bad bytes
        raise PayloadError(
            "malformed", f"payload of {len(payload)} bytes is not a CDR {msgtype}: {exc}"
        ) from None


def encode_twist(command: VelocityCommand) -> bytes:
    """A geometry_msgs/Twist in the heading frame: linear.x, linear.y [m/s], angular.z [rad/s]; others 0."""
    ts = typestore()
    vec = ts.types["geometry_msgs/msg/Vector3"]
    msg = ts.types[TWIST_TYPE](
        linear=vec(x=float(command.vx), y=float(command.vy), z=0.0),
        angular=vec(x=0.0, y=0.0, z=float(command.yaw_rate)),
    )
    return bytes(ts.serialize_cdr(msg, TWIST_TYPE))


def decode_twist(payload: bytes) -> VelocityCommand:
    """The command in a Twist payload; ``PayloadError`` 'malformed' (not a Twist) or 'invalid' (not finite)."""
    msg = decode_cdr(payload, TWIST_TYPE)
    values = {"vx": msg.linear.x, "vy": msg.linear.y, "yaw_rate": msg.angular.z}
    for name, value in values.items():
        if not math.isfinite(value):
            raise PayloadError("invalid", f"cmd_vel {name}={value} is not finite")
    return VelocityCommand(**values)


def encode_gait(gait: GaitName) -> bytes:
    ts = typestore()
    return bytes(ts.serialize_cdr(ts.types[STRING_TYPE](data=GaitName.parse(gait).value), STRING_TYPE))


def decode_gait(payload: bytes) -> GaitName:
    """The gait in a String payload; ``PayloadError`` 'malformed' or 'invalid' (not trot, pace, stand)."""
    msg = decode_cdr(payload, STRING_TYPE)
    try:
        return GaitName.parse(msg.data)
    except ConfigError as exc:
        raise PayloadError("invalid", str(exc)[:200]) from None


# ---------------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class ForwardedTopic:
    """A ROS topic the bridge forwards to zenoh, at most ``rate_hz`` messages per second of wall time."""

    topic: str
    rate_hz: float

    def __post_init__(self) -> None:
        topic_key(DEFAULT_NAMESPACE, self.topic)
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 10000.0):
            raise ConfigError(f"rate of {self.topic}: {self.rate_hz!r} Hz must be in (0, 10000]")

    @property
    def burst(self) -> int:
        """Messages let through back to back: one per schema publisher. Every node publishes /diagnostics in
        the same cycle, so a burst of 1 would forward mostly the first node's status."""
        import msgs_schema

        topic = msgs_schema.load().topics.get(self.topic)
        return max(1, len(topic.publishers)) if topic is not None else 1


DEFAULT_FORWARD = (
    ForwardedTopic("/odom", 50.0),
    ForwardedTopic("/joint_states", 50.0),  # with /odom: the operator bag's /tf
    ForwardedTopic("/footstep_mpc/gait_phase", 50.0),
    ForwardedTopic("/footstep_mpc/footholds", 10.0),
    ForwardedTopic("/footstep_mpc/command", 10.0),
    ForwardedTopic("/controller/lqr_gain", 10.0),
    ForwardedTopic("/diagnostics", 50.0),
)


@dataclass(frozen=True)
class BridgeConfig:
    """The bridge node's configuration (its ROS parameters, see ``params/anymal_lqr.yaml``).

    Attributes:
        namespace: zenoh key prefix of every key.
        listen_endpoint: where the bridge's zenoh peer listens; loopback by default.
        forward: the topics forwarded to the operator and their rate limits [Hz, wall time].
        cmd_vel_max_rate_hz: accepted cmd_vel messages per second at most [Hz]; the rest is dropped.
        gait_max_rate_hz: accepted gait messages per second at most [Hz].
        max_payload_bytes: larger operator payloads are dropped unread [bytes].
        auth_dictionary_file: zenoh user:password file; empty: no authentication.
        acl_enabled: zenoh access control (needs authentication): only ``acl_users`` may connect their
            puts on cmd_vel and gait and their subscriptions to the forwarded keys; everything else is denied.
        acl_users: the user names the ACL allows.
    """

    namespace: str = DEFAULT_NAMESPACE
    listen_endpoint: str = DEFAULT_LISTEN_ENDPOINT
    forward: tuple[ForwardedTopic, ...] = DEFAULT_FORWARD
    cmd_vel_max_rate_hz: float = 50.0
    gait_max_rate_hz: float = 2.0
    max_payload_bytes: int = 1024
    auth_dictionary_file: str = ""
    acl_enabled: bool = False
    acl_users: tuple[str, ...] = ("operator",)

    def __post_init__(self) -> None:
        check_namespace(self.namespace)
        check_endpoint(self.listen_endpoint, "listen_endpoint")
        topics = [f.topic for f in self.forward]
        if len(set(topics)) != len(topics):
            raise ConfigError(f"forward_topics={topics} lists a topic twice")
        for name in ("cmd_vel_max_rate_hz", "gait_max_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 1000.0):
                raise ConfigError(f"{name}={value!r} must be in (0, 1000] Hz")
        if not 16 <= self.max_payload_bytes <= 1_000_000:
            raise ConfigError(f"max_payload_bytes={self.max_payload_bytes} must be in [16, 1000000]")
        if self.auth_dictionary_file and not Path(self.auth_dictionary_file).is_file():
            raise ConfigError(f"auth_dictionary_file={self.auth_dictionary_file!r} is not a file")
        if self.acl_enabled and not self.auth_dictionary_file:
            raise ConfigError("acl_enabled=true needs auth_dictionary_file: the ACL identifies users by name")
        if self.acl_enabled and not self.acl_users:
            raise ConfigError("acl_enabled=true needs at least one name in acl_users")

    @property
    def cmd_vel_key(self) -> str:
        return f"{self.namespace}/{CMD_VEL_SUFFIX}"

    @property
    def gait_key(self) -> str:
        return f"{self.namespace}/{GAIT_SUFFIX}"

    def key(self, topic: str) -> str:
        return topic_key(self.namespace, topic)

    @property
    def telemetry_keys(self) -> tuple[str, ...]:
        return tuple(self.key(f.topic) for f in self.forward)


BRIDGE_PARAMETER_NAMES = (
    "namespace",
    "listen_endpoint",
    "forward_topics",
    "forward_rates_hz",
    "cmd_vel_max_rate_hz",
    "gait_max_rate_hz",
    "max_payload_bytes",
    "auth_dictionary_file",
    "acl_enabled",
    "acl_users",
)


def bridge_config_from_parameters(values: Mapping[str, Any]) -> BridgeConfig:
    """``BridgeConfig`` from the bridge's parameters; ``forward_topics`` and ``forward_rates_hz`` pair up."""
    topics, rates = list(values["forward_topics"]), [float(r) for r in values["forward_rates_hz"]]
    if len(topics) != len(rates):
        raise ConfigError(
            f"forward_topics has {len(topics)} entries but forward_rates_hz has {len(rates)}: one rate per topic"
        )
    return BridgeConfig(
        namespace=str(values["namespace"]),
        listen_endpoint=str(values["listen_endpoint"]),
        forward=tuple(ForwardedTopic(t, r) for t, r in zip(topics, rates, strict=True)),
        cmd_vel_max_rate_hz=float(values["cmd_vel_max_rate_hz"]),
        gait_max_rate_hz=float(values["gait_max_rate_hz"]),
        max_payload_bytes=int(values["max_payload_bytes"]),
        auth_dictionary_file=str(values["auth_dictionary_file"]),
        acl_enabled=bool(values["acl_enabled"]),
        acl_users=tuple(str(u) for u in values["acl_users"] if str(u)),
    )


# ---------------------------------------------------------------------------------------------- zenoh config
@dataclass(frozen=True)
class Credentials:
    """zenoh user/password of a client; the password never appears in ``repr``."""

    user: str
    password: str = field(repr=False)

    def __post_init__(self) -> None:
        if not self.user or ":" in self.user:
            raise ConfigError(f"user={self.user!r} must be non-empty and contain no ':'")
        if not self.password:
            raise ConfigError(f"the password of user {self.user!r} is empty")


def access_control_rules(config: BridgeConfig) -> dict[str, Any]:
    """zenoh 1.x ``access_control``: default deny; ``acl_users`` may put cmd_vel and gait into the bridge,
    declare subscribers on the telemetry keys, and receive the telemetry puts and the declarations of the
    bridge's cmd_vel and gait subscribers."""
    telemetry = list(config.telemetry_keys)
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "operator_commands",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put"],
                "key_exprs": [config.cmd_vel_key, config.gait_key],
            },
            {
                "id": "telemetry_subscriptions",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["declare_subscriber"],
                "key_exprs": telemetry,
            },
            {
                "id": "telemetry_data",
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["put"],
                "key_exprs": telemetry,
            },
            # Publishers send only to subscribers they know of: the operator must learn of the bridge's two.
            {
                "id": "command_subscriptions",
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["declare_subscriber"],
                "key_exprs": [config.cmd_vel_key, config.gait_key],
            },
        ],
        "subjects": [{"id": "operators", "usernames": list(config.acl_users)}],
        "policies": [
            {
                "rules": [
                    "operator_commands",
                    "telemetry_subscriptions",
                    "telemetry_data",
                    "command_subscriptions",
                ],
                "subjects": ["operators"],
            }
        ],
    }


def bridge_session_settings(config: BridgeConfig) -> dict[str, Any]:
    """The bridge's zenoh settings (``Config.insert_json5`` paths): a peer that listens, never scouts."""
    settings: dict[str, Any] = {
        "mode": "peer",
        "listen/endpoints": [config.listen_endpoint],
        "connect/endpoints": [],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
    }
    if config.auth_dictionary_file:
        settings["transport/auth/usrpwd"] = {
            "dictionary_file": str(Path(config.auth_dictionary_file).resolve())
        }
    if config.acl_enabled:
        settings["access_control"] = access_control_rules(config)
    return settings


def operator_session_settings(
    connect_endpoint: str, credentials: Credentials | None = None
) -> dict[str, Any]:
    """A zenoh client that connects to ``connect_endpoint`` only (no scouting)."""
    settings: dict[str, Any] = {
        "mode": "client",
        "connect/endpoints": [check_endpoint(connect_endpoint, "--connect")],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
    }
    if credentials is not None:
        settings["transport/auth/usrpwd"] = {"user": credentials.user, "password": credentials.password}
    return settings


def open_session(settings: Mapping[str, Any]) -> Any:
    """Open a zenoh session with ``settings``; ``RemoteError`` carries zenoh's reason."""
    import json

    import zenoh

    config = zenoh.Config()
    try:
        for key, value in settings.items():
            config.insert_json5(key, json.dumps(value))
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise RemoteError(str(exc).split(" at /")[0]) from None


# ---------------------------------------------------------------------------------------------- inbound
@dataclass
class InboundCounters:
    """What arrived from the remote side, by outcome; each message counts in exactly one drop field or is accepted."""

    accepted_cmd_vel: int = 0
    accepted_gait: int = 0
    clamped_cmd_vel: int = 0  # accepted, but beyond CommandLimits (also in accepted_cmd_vel)
    refused_key: int = 0
    oversize: int = 0
    malformed: int = 0
    invalid: int = 0
    rate_limited: int = 0

    @property
    def dropped(self) -> int:
        return self.refused_key + self.oversize + self.malformed + self.invalid + self.rate_limited

    def as_dict(self) -> dict[str, int]:
        return {**asdict(self), "dropped": self.dropped}


@dataclass(frozen=True)
class AcceptedCommand:
    """An operator message that passed every check: exactly one of ``command`` (clamped) and ``gait``."""

    command: VelocityCommand | None = None
    gait: GaitName | None = None
    clamped: bool = False


class InboundFilter:
    """The operator -> robot gate: allowed key, size, CDR decode, finite values, rate, clamp (in this order).

    Not thread-safe: the bridge calls it under a lock from zenoh's threads.
    """

    def __init__(self, config: BridgeConfig, limits: CommandLimits | None = None) -> None:
        self.config = config
        self.limits = limits or CommandLimits()
        self.counters = InboundCounters()
        self._rates = {
            config.cmd_vel_key: RateLimiter(config.cmd_vel_max_rate_hz, INBOUND_BURST),
            config.gait_key: RateLimiter(config.gait_max_rate_hz, INBOUND_BURST),
        }

    def accept(self, key: str, payload: bytes | Any, now_s: float) -> AcceptedCommand:
        """The accepted command; raises ``PayloadError`` (and counts it) otherwise.

        ``payload``: bytes, or any object with ``len()`` and ``bytes()`` (zenoh's ZBytes: an oversize payload is
        never copied); ``now_s``: wall time [s].
        """
        try:
            accepted = self._check(key, payload, now_s)
        except PayloadError as exc:
            setattr(self.counters, exc.reason, getattr(self.counters, exc.reason) + 1)
            raise
        if accepted.command is not None:
            self.counters.accepted_cmd_vel += 1
            self.counters.clamped_cmd_vel += int(accepted.clamped)
        else:
            self.counters.accepted_gait += 1
        return accepted

    def _check(self, key: str, payload: bytes, now_s: float) -> AcceptedCommand:
        if key not in self._rates:
            raise PayloadError(
                "refused_key",
                f"key {key[:120]!r} is not accepted from the remote side "
                f"(only {self.config.cmd_vel_key}, {self.config.gait_key})",
            )
        if len(payload) > self.config.max_payload_bytes:
            raise PayloadError(
                "oversize",
                f"{key}: {len(payload)} bytes exceed max_payload_bytes={self.config.max_payload_bytes}",
            )
        if key == self.config.cmd_vel_key:
            command = decode_twist(payload)
            clamped = self.limits.clamp(command)
            result = AcceptedCommand(command=clamped, clamped=clamped != command)
        else:
            result = AcceptedCommand(gait=decode_gait(payload))
        if not self._rates[key].allow(now_s):
            raise PayloadError("rate_limited", f"{key}: above its rate limit")
        return result
