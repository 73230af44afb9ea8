"""Reading the ROS 2 wire format (CDR, little endian) of the 400 Hz streams: ``nodes.wire.cdr`` writes them.

Each ``decode_*`` reads the first message of a layout field by field (``Reader``: it validates and names what is
wrong) and learns the layout; later messages of that layout are read at its offsets (``LearnedLayouts``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nodes.wire.cdr import (
    ENCAPSULATION_CDR_LE,
    IMU_DOUBLES,
    NS_PER_S,
    ODOMETRY_DOUBLES,
    POSE_COVARIANCE_DIAGONAL,
    STAMP,
    TWIST_COVARIANCE_DIAGONAL,
    U32,
    CdrError,
    FloatArray,
    JointStateEncoder,
    OdometryEncoder,
    Template,
    TemplateRead,
    cached_template,
    float64_array_template,
    imu_template,
    multi_dof_template,
    pose_array_template,
    vector6_template,
)

MAX_POSES = 64
"""A PoseArray or trajectory with more elements than this is refused before anything is allocated."""


_known_string_sequences: dict[str, tuple[bytes, tuple[str, ...]]] = {}
"""Per field, the bytes of the last sequence<string> read and its strings (``_Reader.string_sequence``). The
bytes start 4-aligned and end after the last string's NUL, so they mean the same wherever they appear."""


class Reader:
    def __init__(self, data: bytes, what: str) -> None:
        if len(data) < 4 or data[:2] != ENCAPSULATION_CDR_LE[:2]:
            raise CdrError(f"{what}: not little-endian CDR (encapsulation {bytes(data[:4]).hex()})")
        self.data = data
        self.pos = 4
        self.what = what

    def _need(self, size: int) -> None:
        if self.pos + size > len(self.data):
            raise CdrError(f"{self.what}: truncated at byte {self.pos} (needs {size} more of {len(self.data)})")

    def align(self, size: int) -> None:
        self.pos += -(self.pos - 4) % size

    def u32(self) -> int:
        self.align(4)
        self._need(4)
        (value,) = U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return int(value)

    def stamp_ns(self, field: str = "header.stamp") -> int:
        """A builtin_interfaces Time or Duration (int32 sec, uint32 nanosec) [ns]."""
        self.align(4)
        self._need(STAMP.size)
        sec, nanosec = STAMP.unpack_from(self.data, self.pos)
        self.pos += STAMP.size
        if nanosec >= NS_PER_S:
            raise CdrError(f"{self.what}: {field}.nanosec={nanosec} is not below 1e9")
        return sec * NS_PER_S + nanosec

    def string(self) -> str:
        length = self.u32()
        if length == 0:
            raise CdrError(f"{self.what}: a string of length 0 (CDR strings count their NUL)")
        self._need(length)
        raw = self.data[self.pos:self.pos + length - 1]
        self.pos += length
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise CdrError(f"{self.what}: a string is not UTF-8: {exc}") from exc

    def string_sequence(self, field: str, limit: int) -> tuple[str, ...]:
        """A sequence<string>. One seen before (the same names every cycle: joints, feet) is recognised by
        comparing its bytes with the last one's, without reading string by string."""
        self.align(4)
        known = _known_string_sequences.get(field)
        if known is not None and self.data.startswith(known[0], self.pos):
            self.pos += len(known[0])
            return known[1]
        start = self.pos
        names = tuple(self.string() for _ in range(self.sequence_count(field, limit)))
        _known_string_sequences[field] = (bytes(self.data[start:self.pos]), names)
        return names

    def doubles(self, count: int) -> FloatArray:
        if count:
            self.align(8)
        self._need(8 * count)
        values = np.frombuffer(self.data, dtype="<f8", count=count, offset=self.pos).astype(np.float64)
        self.pos += 8 * count
        return values

    def sequence_count(self, field: str, limit: int) -> int:
        count = self.u32()
        if count > limit:
            raise CdrError(f"{self.what}: {field} has {count} elements, more than the {limit} allowed")
        return count


MAX_JOINTS = 64
"""A JointState with more names or values than this is refused before anything is allocated."""


@dataclass(frozen=True)
class JointStateData:
    """The fields of a sensor_msgs/JointState (read by ``decode_joint_state``)."""

    stamp_ns: int
    frame_id: str
    names: tuple[str, ...]
    position: FloatArray
    velocity: FloatArray
    effort: FloatArray


@dataclass(frozen=True)
class OdometryData:
    """The fields of a nav_msgs/Odometry the graph uses (read by ``decode_odometry``)."""

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    position: FloatArray
    orientation_xyzw: FloatArray
    linear: FloatArray
    angular: FloatArray
    pose_variance: FloatArray
    """The pose covariance's diagonal (x, y, z, rotation about x, y, z)."""
    twist_variance: FloatArray


def header_stamp_ns(data: bytes) -> int:
    """``header.stamp`` [ns] of a message whose first field is a std_msgs/Header, read from its first bytes."""
    if len(data) >= 4 + STAMP.size and data.startswith(ENCAPSULATION_CDR_LE[:2]):
        sec, nanosec = STAMP.unpack_from(data, 4)
        if nanosec < NS_PER_S:
            return sec * NS_PER_S + nanosec
    return Reader(data, "a header-first message").stamp_ns()  # raises, naming what is wrong



@dataclass(frozen=True)
class Vector6StampedData:
    """The fields of a TwistStamped or AccelStamped (``decode_vector6_stamped``)."""

    stamp_ns: int
    frame_id: str
    linear: FloatArray
    angular: FloatArray


@dataclass(frozen=True)
class PoseArrayData:
    """The fields of a geometry_msgs/PoseArray (``decode_pose_array``): positions (n, 3), orientations (n, 4) xyzw."""

    stamp_ns: int
    frame_id: str
    positions: FloatArray
    orientations_xyzw: FloatArray


@dataclass(frozen=True)
class MultiDofPointData:
    """One MultiDOFJointTrajectoryPoint: transforms (n, 7) [translation, rotation xyzw], velocities and
    accelerations (n, 6) [linear, angular], time_from_start [ns]."""

    transforms: FloatArray
    velocities: FloatArray
    accelerations: FloatArray
    time_from_start_ns: int


@dataclass(frozen=True)
class MultiDofTrajectoryData:
    """The fields of a trajectory_msgs/MultiDOFJointTrajectory (``decode_multi_dof_trajectory``)."""

    stamp_ns: int
    frame_id: str
    joint_names: tuple[str, ...]
    points: tuple[MultiDofPointData, ...]


MAX_LEARNED_LAYOUTS = 32
"""Byte layouts remembered per message kind (``LearnedLayouts``): the graph's topics have a few each (the
reference one per set of swing legs); a publisher changing names or sizes all the time is read field by field."""


class LearnedLayouts:
    """The byte layouts of messages decoded so far, by kind and length. The first message of a layout is read
    field by field (``Reader``, which validates it and names what is wrong); its layout is then rebuilt with the
    encoders' templates, and a later message whose every byte but the stamps and the doubles equals that
    template's is read at the template's offsets (``Template.read``): the same values, without the parsing.
    A template is kept only if it reads back the message it was learned from (same length, same bytes: e.g. a
    serialiser that leaves padding bytes non-zero never matches and is always read field by field)."""

    def __init__(self) -> None:
        self._layouts: dict[tuple[str, int], list[tuple[Template, object]]] = {}
        self._counts: dict[str, int] = {}

    def read(self, kind: str, data: bytes) -> tuple[TemplateRead, object] | None:
        for template, meta in self._layouts.get((kind, len(data)), ()):
            read = template.read(data)
            if read is not None:
                return read, meta
        return None

    def learn(self, kind: str, data: bytes, build: Callable[[], Template], meta: object) -> None:
        if self._counts.get(kind, 0) >= MAX_LEARNED_LAYOUTS:
            return
        template = build()
        if template.read(data) is None:
            return
        self._layouts.setdefault((kind, len(data)), []).append((template, meta))
        self._counts[kind] = self._counts.get(kind, 0) + 1


_LAYOUTS = LearnedLayouts()


def decode_joint_state(data: bytes) -> JointStateData:
    known = _LAYOUTS.read("JointState", data)
    if known is not None:
        read, (frame_id, names, sizes) = known
        blocks = iter(read.blocks)
        arrays = [next(blocks) if size else np.empty(0) for size in sizes]
        return JointStateData(read.stamp_ns, frame_id, names, *arrays)
    reader = Reader(data, "JointState")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    names = reader.string_sequence("name", MAX_JOINTS)
    arrays = [reader.doubles(reader.sequence_count(field, MAX_JOINTS)) for field in ("position", "velocity", "effort")]
    sizes = tuple(len(a) for a in arrays)
    if any(sizes):
        _LAYOUTS.learn("JointState", data, lambda: JointStateEncoder(frame_id, names, sizes)._template,
                       (frame_id, names, sizes))
    return JointStateData(stamp_ns, frame_id, names, *arrays)


def _odometry_data(stamp_ns: int, frame_id: str, child_frame_id: str, doubles: FloatArray) -> OdometryData:
    return OdometryData(stamp_ns, frame_id, child_frame_id, doubles[0:3], doubles[3:7], doubles[43:46],
                        doubles[46:49], doubles[POSE_COVARIANCE_DIAGONAL], doubles[TWIST_COVARIANCE_DIAGONAL])


def decode_odometry(data: bytes) -> OdometryData:
    known = _LAYOUTS.read("Odometry", data)
    if known is not None:
        read, (frame_id, child_frame_id) = known
        return _odometry_data(read.stamp_ns, frame_id, child_frame_id, read.span)
    reader = Reader(data, "Odometry")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    child_frame_id = reader.string()
    doubles = reader.doubles(ODOMETRY_DOUBLES)
    _LAYOUTS.learn("Odometry", data, lambda: OdometryEncoder(frame_id, child_frame_id)._template,
                   (frame_id, child_frame_id))
    return _odometry_data(stamp_ns, frame_id, child_frame_id, doubles)


@dataclass(frozen=True)
class ImuData:
    """The fields of a sensor_msgs/Imu the state estimator uses (``decode_imu``; the covariances are not read)."""

    stamp_ns: int
    frame_id: str
    orientation_xyzw: FloatArray
    angular_velocity: FloatArray
    linear_acceleration: FloatArray


def _imu_data(stamp_ns: int, frame_id: str, doubles: FloatArray) -> ImuData:
    return ImuData(stamp_ns, frame_id, doubles[0:4], doubles[13:16], doubles[25:28])


def decode_imu(data: bytes) -> ImuData:
    known = _LAYOUTS.read("Imu", data)
    if known is not None:
        read, frame_id = known
        return _imu_data(read.stamp_ns, str(frame_id), read.span)
    reader = Reader(data, "Imu")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    doubles = reader.doubles(IMU_DOUBLES)
    _LAYOUTS.learn("Imu", data, lambda: imu_template(frame_id), frame_id)
    return _imu_data(stamp_ns, frame_id, doubles)


def decode_vector6_stamped(data: bytes, what: str = "TwistStamped") -> Vector6StampedData:
    known = _LAYOUTS.read("vector6", data)
    if known is not None:
        read, frame_id = known
        return Vector6StampedData(read.stamp_ns, frame_id, read.span[0:3], read.span[3:6])
    reader = Reader(data, what)
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    doubles = reader.doubles(6)
    _LAYOUTS.learn("vector6", data, lambda: vector6_template(frame_id), frame_id)
    return Vector6StampedData(stamp_ns, frame_id, doubles[0:3], doubles[3:6])


def decode_pose_array(data: bytes) -> PoseArrayData:
    known = _LAYOUTS.read("PoseArray", data)
    if known is not None:
        read, frame_id = known
        poses = read.span.reshape(-1, 7)
        return PoseArrayData(read.stamp_ns, frame_id, poses[:, 0:3], poses[:, 3:7])
    reader = Reader(data, "PoseArray")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    poses = reader.doubles(7 * reader.sequence_count("poses", MAX_POSES)).reshape(-1, 7)
    count = len(poses)
    if count:
        _LAYOUTS.learn("PoseArray", data, lambda: pose_array_template(frame_id, count), frame_id)
    return PoseArrayData(stamp_ns, frame_id, poses[:, 0:3], poses[:, 3:7])


def decode_multi_dof_trajectory(data: bytes) -> MultiDofTrajectoryData:
    known = _LAYOUTS.read("MultiDOFJointTrajectory", data)
    if known is not None:
        read, (frame_id, names, duration_offset) = known
        sec, nanosec = STAMP.unpack_from(data, duration_offset)
        if nanosec < NS_PER_S:  # else read field by field, which refuses it
            n = len(names)
            transforms, velocities, accelerations = read.blocks
            point = MultiDofPointData(transforms.reshape(n, 7), velocities.reshape(n, 6), accelerations.reshape(n, 6),
                                      sec * NS_PER_S + nanosec)
            return MultiDofTrajectoryData(read.stamp_ns, frame_id, names, (point,))
    reader = Reader(data, "MultiDOFJointTrajectory")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    names = reader.string_sequence("joint_names", MAX_POSES)
    points = []
    for _ in range(reader.sequence_count("points", MAX_POSES)):
        transforms = reader.doubles(7 * reader.sequence_count("transforms", MAX_POSES)).reshape(-1, 7)
        velocities = reader.doubles(6 * reader.sequence_count("velocities", MAX_POSES)).reshape(-1, 6)
        accelerations = reader.doubles(6 * reader.sequence_count("accelerations", MAX_POSES)).reshape(-1, 6)
        time_from_start_ns = reader.stamp_ns("time_from_start")
        points.append(MultiDofPointData(transforms, velocities, accelerations, time_from_start_ns))
    n = len(names)
    if n and len(points) == 1 and all(len(a) == n for a in (transforms, velocities, accelerations)):
        def build() -> Template:
            return cached_template(("multi_dof", frame_id, names), lambda: multi_dof_template(frame_id, names))

        _LAYOUTS.learn("MultiDOFJointTrajectory", data, build, (frame_id, names, build().offset(3)))
    return MultiDofTrajectoryData(stamp_ns, frame_id, names, tuple(points))


MAX_ARRAY_VALUES = 4096
"""A Float64MultiArray with more values (or dimensions) than this is refused before anything is allocated."""


def decode_float64_array_data(data: bytes) -> FloatArray:
    """The data of a std_msgs/Float64MultiArray's CDR bytes (the layout is read past, not checked)."""
    known = _LAYOUTS.read("Float64MultiArray", data)
    if known is not None:
        return known[0].span
    reader = Reader(data, "Float64MultiArray")
    dims = []
    for _ in range(reader.sequence_count("layout.dim", MAX_POSES)):
        dims.append((reader.string(), reader.u32(), reader.u32()))
    data_offset = reader.u32()
    values = reader.doubles(reader.sequence_count("data", MAX_ARRAY_VALUES))
    count = len(values)
    if count:
        layout = tuple(dims)
        _LAYOUTS.learn("Float64MultiArray", data, lambda: float64_array_template(layout, data_offset, count), None)
    return values
