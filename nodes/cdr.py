"""The ROS 2 wire format (CDR, little endian) of the 400 Hz streams, written and read with struct/NumPy.

rclpy converts a message between Python and C field by field: publishing an Odometry cost the
emulator some 230 us of CPU here and taking one cost the controller 200 us, several times the
serialisation itself. The graph's 400 Hz header-first messages (/joint_states, /odom,
/controller/joint_command, and the plan and references footstep_mpc and trajectory_generator exchange:
TwistStamped, PoseArray, MultiDOFJointTrajectory, Odometry, AccelStamped) are therefore published and
taken as bytes (``Publisher.publish(bytes)``, ``raw=True`` subscriptions). The bytes are the standard messages, equal to
``rclpy.serialization.serialize_message`` of the same message (tests check this), so every other
reader (the launcher, the bag recorder, the bridge, tools we did not write) sees ordinary
sensor_msgs/JointState and nav_msgs/Odometry.

Layout (XCDR1, the encoding rmw_fastrtps uses for these types): a 4-byte encapsulation header
``00 01 00 00`` (CDR_LE), then the fields in declaration order, each primitive aligned to its size
relative to the first byte after that header; a string is a uint32 length counting its NUL, the bytes
and the NUL; a sequence is a uint32 count and its elements; a fixed array has no count.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.errors import AnymalLqrError

FloatArray = NDArray[np.float64]
ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_DOUBLE = struct.Struct("<d")
_STAMP = struct.Struct("<iI")
NS_PER_S = 1_000_000_000
ODOMETRY_DOUBLES = 3 + 4 + 36 + 3 + 3 + 36
_POSE_COVARIANCE_DIAGONAL = 7 + 7 * np.arange(6)
"""Indices of the pose covariance's diagonal (x, y, z, rotation about x, y, z) among an Odometry's doubles."""
_TWIST_COVARIANCE_DIAGONAL = 49 + 7 * np.arange(6)
"""pose.pose.position, pose.pose.orientation, pose.covariance, twist.twist.linear, .angular, twist.covariance."""


class CdrError(AnymalLqrError, ValueError):
    """Bytes that are not the expected message in little-endian CDR; the text says what is wrong."""


# ---------------------------------------------------------------------------------------------- writing
class _Writer:
    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION_CDR_LE)

    def align(self, size: int) -> None:
        self.buf.extend(b"\x00" * (-(len(self.buf) - 4) % size))

    def u32(self, value: int) -> None:
        self.align(4)
        self.buf.extend(_U32.pack(value))

    def string(self, text: str) -> None:
        data = text.encode("utf-8") + b"\x00"
        self.u32(len(data))
        self.buf.extend(data)

    def doubles(self, count: int) -> int:
        """Reserve ``count`` doubles (aligned to 8 if there are any, as Fast CDR does); their byte offset."""
        if count:
            self.align(8)
        offset = len(self.buf)
        self.buf.extend(bytes(8 * count))
        return offset


def _stamp_parts(stamp_ns: int) -> tuple[int, int]:
    return stamp_ns // NS_PER_S, stamp_ns % NS_PER_S


def _put(view: FloatArray, values: FloatArray, name: str) -> None:
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.size != view.size:
        raise CdrError(f"{name} has {array.size} values, the encoder was built for {view.size}")
    view[:] = array


class _Template:
    """The bytes of one message layout with its doubles zeroed, written once; ``fill`` copies it, puts the
    stamp (a header-first message) and returns the copy with a float64 view of each block of doubles."""

    def __init__(self, writer: _Writer, blocks: list[tuple[int, int]]) -> None:
        self._bytes = bytes(writer.buf)
        self._blocks = blocks  # (byte offset, count of doubles)

    def fill(self, stamp_ns: int | None) -> tuple[bytearray, list[FloatArray]]:
        buf = bytearray(self._bytes)
        if stamp_ns is not None:
            _STAMP.pack_into(buf, 4, *_stamp_parts(stamp_ns))
        return buf, [np.frombuffer(buf, dtype="<f8", count=count, offset=offset) for offset, count in self._blocks]

    def offset(self, block: int) -> int:
        return self._blocks[block][0]


def _header_writer(frame_id: str) -> _Writer:
    """A writer holding a std_msgs/Header: a zero stamp (``_Template.fill`` writes it) and ``frame_id``."""
    writer = _Writer()
    writer.buf.extend(bytes(_STAMP.size))
    writer.string(frame_id)
    return writer


class JointStateEncoder:
    """sensor_msgs/JointState with fixed ``frame_id`` and ``names``; each of position, velocity and
    effort either has one value per name or is empty (``sizes``), as in a torque command."""

    def __init__(self, frame_id: str, names: tuple[str, ...], sizes: tuple[int, int, int]) -> None:
        writer = _header_writer(frame_id)
        writer.u32(len(names))
        for name in names:
            writer.string(name)
        self.sizes = sizes
        blocks = []
        for count in sizes:
            writer.u32(count)
            blocks.append((writer.doubles(count), count))
        self._template = _Template(writer, blocks)

    def encode(self, stamp_ns: int, position: FloatArray, velocity: FloatArray, effort: FloatArray) -> bytes:
        buf, views = self._template.fill(stamp_ns)
        for field, values, view in zip(("position", "velocity", "effort"), (position, velocity, effort), views,
                                       strict=True):
            if view.size:
                _put(view, values, f"JointState.{field}")
        return bytes(buf)


class OdometryEncoder:
    """nav_msgs/Odometry with fixed frames; covariances zero unless their diagonals are given."""

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        writer = _header_writer(frame_id)
        writer.string(child_frame_id)
        self._template = _Template(writer, [(writer.doubles(ODOMETRY_DOUBLES), ODOMETRY_DOUBLES)])

    def encode(self, stamp_ns: int, position: FloatArray, orientation_xyzw: FloatArray, linear: FloatArray,
               angular: FloatArray, pose_variance: FloatArray | None = None,
               twist_variance: FloatArray | None = None) -> bytes:
        buf, (doubles,) = self._template.fill(stamp_ns)
        doubles[0:3] = position
        doubles[3:7] = orientation_xyzw
        doubles[43:46] = linear
        doubles[46:49] = angular
        if pose_variance is not None:
            doubles[_POSE_COVARIANCE_DIAGONAL] = pose_variance
        if twist_variance is not None:
            doubles[_TWIST_COVARIANCE_DIAGONAL] = twist_variance
        return bytes(buf)


# ---------------------------------------------------------------------------------------------- reading
_known_string_sequences: dict[str, tuple[bytes, tuple[str, ...]]] = {}
"""Per field, the bytes of the last sequence<string> read and its strings (``_Reader.string_sequence``). The
bytes start 4-aligned and end after the last string's NUL, so they mean the same wherever they appear."""


class _Reader:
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
        (value,) = _U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return int(value)

    def stamp_ns(self, field: str = "header.stamp") -> int:
        """A builtin_interfaces Time or Duration (int32 sec, uint32 nanosec) [ns]."""
        self.align(4)
        self._need(_STAMP.size)
        sec, nanosec = _STAMP.unpack_from(self.data, self.pos)
        self.pos += _STAMP.size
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
    return _Reader(data, "a header-first message").stamp_ns()


def decode_joint_state(data: bytes) -> JointStateData:
    reader = _Reader(data, "JointState")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    names = reader.string_sequence("name", MAX_JOINTS)
    arrays = [reader.doubles(reader.sequence_count(field, MAX_JOINTS)) for field in ("position", "velocity", "effort")]
    return JointStateData(stamp_ns, frame_id, names, *arrays)


def decode_odometry(data: bytes) -> OdometryData:
    reader = _Reader(data, "Odometry")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    child_frame_id = reader.string()
    doubles = reader.doubles(ODOMETRY_DOUBLES)
    return OdometryData(stamp_ns, frame_id, child_frame_id, doubles[0:3], doubles[3:7], doubles[43:46],
                        doubles[46:49], doubles[_POSE_COVARIANCE_DIAGONAL], doubles[_TWIST_COVARIANCE_DIAGONAL])


# ---------------------------------------------------------------------------------------------- the plan topics
# The plan and reference messages footstep_mpc and trajectory_generator exchange every cycle. Only the fields
# the graph writes are parameters; the others are written as the messages' defaults (identity orientations,
# zero angular parts), so the bytes equal rclpy's serialisation of the message the conversions build.
MAX_POSES = 64
"""A PoseArray or trajectory with more elements than this is refused before anything is allocated."""


def _rows(values: FloatArray, columns: int, name: str) -> FloatArray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != columns:
        raise CdrError(f"{name} must be (n, {columns}), got shape {array.shape}")
    return array


_templates: dict[tuple[object, ...], _Template] = {}


def _template(key: tuple[object, ...], build: Callable[[], _Template]) -> _Template:
    template = _templates.get(key)
    if template is None:
        template = _templates[key] = build()
    return template


def _vector6_template(frame_id: str) -> _Template:
    writer = _header_writer(frame_id)
    return _Template(writer, [(writer.doubles(6), 6)])


def _pose_array_template(frame_id: str, count: int) -> _Template:
    writer = _header_writer(frame_id)
    writer.u32(count)
    offset = writer.doubles(7 * count)
    for k in range(count):  # identity orientations
        _DOUBLE.pack_into(writer.buf, offset + 8 * (7 * k + 6), 1.0)
    return _Template(writer, [(offset, 7 * count)])


def _multi_dof_template(frame_id: str, joint_names: tuple[str, ...]) -> _Template:
    n = len(joint_names)
    writer = _header_writer(frame_id)
    writer.u32(n)
    for name in joint_names:
        writer.string(name)
    writer.u32(1)  # one point
    blocks = []
    for per_joint in (7, 6, 6):  # transforms, velocities, accelerations
        writer.u32(n)
        blocks.append((writer.doubles(per_joint * n), per_joint * n))
    writer.align(4)
    blocks.append((len(writer.buf), 0))  # time_from_start (sec, nanosec): its offset, written by the encoder
    writer.buf.extend(bytes(_STAMP.size))
    return _Template(writer, blocks)


def encode_vector6_stamped(stamp_ns: int, frame_id: str, linear: FloatArray, angular: FloatArray) -> bytes:
    """geometry_msgs/TwistStamped or AccelStamped (one layout: a header and two Vector3)."""
    buf, (doubles,) = _template(("vector6", frame_id), lambda: _vector6_template(frame_id)).fill(stamp_ns)
    doubles[0:3] = linear
    doubles[3:6] = angular
    return bytes(buf)


def encode_pose_array(stamp_ns: int, frame_id: str, positions: FloatArray) -> bytes:
    """geometry_msgs/PoseArray of ``positions`` (n, 3), each with the identity orientation."""
    points = _rows(positions, 3, "PoseArray positions")
    count = len(points)
    buf, (doubles,) = _template(("poses", frame_id, count), lambda: _pose_array_template(frame_id, count)).fill(stamp_ns)
    doubles.reshape(count, 7)[:, 0:3] = points
    return bytes(buf)


def encode_multi_dof_point(stamp_ns: int, frame_id: str, joint_names: tuple[str, ...], transforms: FloatArray,
                           velocities: FloatArray, accelerations: FloatArray, time_from_start_ns: int) -> bytes:
    """trajectory_msgs/MultiDOFJointTrajectory with one point: per joint a transform (n, 7) [translation, rotation
    xyzw], a velocity and an acceleration (n, 6) [linear, angular]."""
    n = len(joint_names)
    arrays = [_rows(a, k, f"MultiDOFJointTrajectory {what}") for a, k, what in
              ((transforms, 7, "transforms"), (velocities, 6, "velocities"), (accelerations, 6, "accelerations"))]
    if any(len(a) != n for a in arrays):
        raise CdrError(f"MultiDOFJointTrajectory needs one row per joint name ({n}) in each array")
    template = _template(("multi_dof", frame_id, joint_names), lambda: _multi_dof_template(frame_id, joint_names))
    buf, blocks = template.fill(stamp_ns)
    for block, array in zip(blocks[:3], arrays, strict=True):
        block[:] = array.reshape(-1)
    _STAMP.pack_into(buf, template.offset(3), *_stamp_parts(time_from_start_ns))
    return bytes(buf)


def _float64_array_template(dims: tuple[tuple[str, int, int], ...], data_offset: int, count: int) -> _Template:
    writer = _Writer()
    writer.u32(len(dims))
    for label, size, stride in dims:
        writer.string(label)
        writer.u32(size)
        writer.u32(stride)
    writer.u32(data_offset)
    writer.u32(count)
    return _Template(writer, [(writer.doubles(count), count)])


def encode_float64_array(dims: tuple[tuple[str, int, int], ...], data_offset: int, data: FloatArray) -> bytes:
    """std_msgs/Float64MultiArray: layout ``dims`` (label, size, stride) and ``data_offset``, then ``data``."""
    flat = np.asarray(data, dtype=np.float64).reshape(-1)
    template = _template(("float64_array", dims, data_offset, flat.size),
                         lambda: _float64_array_template(dims, data_offset, flat.size))
    buf, (doubles,) = template.fill(None)  # no header: no stamp to write
    doubles[:] = flat
    return bytes(buf)


IMU_DOUBLES = 4 + 9 + 3 + 9 + 3 + 9
"""orientation, its covariance, angular_velocity, its covariance, linear_acceleration, its covariance."""


def encode_imu(stamp_ns: int, frame_id: str, orientation_xyzw: FloatArray, angular_velocity: FloatArray,
               linear_acceleration: FloatArray) -> bytes:
    """sensor_msgs/Imu with zero covariances."""
    def build() -> _Template:
        writer = _header_writer(frame_id)
        return _Template(writer, [(writer.doubles(IMU_DOUBLES), IMU_DOUBLES)])

    buf, (doubles,) = _template(("imu", frame_id), build).fill(stamp_ns)
    doubles[0:4] = orientation_xyzw
    doubles[13:16] = angular_velocity
    doubles[25:28] = linear_acceleration
    return bytes(buf)


def encode_clock(stamp_ns: int) -> bytes:
    """rosgraph_msgs/Clock."""
    return ENCAPSULATION_CDR_LE + _STAMP.pack(*_stamp_parts(stamp_ns))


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


def decode_vector6_stamped(data: bytes, what: str = "TwistStamped") -> Vector6StampedData:
    reader = _Reader(data, what)
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    doubles = reader.doubles(6)
    return Vector6StampedData(stamp_ns, frame_id, doubles[0:3], doubles[3:6])


def decode_pose_array(data: bytes) -> PoseArrayData:
    reader = _Reader(data, "PoseArray")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    poses = reader.doubles(7 * reader.sequence_count("poses", MAX_POSES)).reshape(-1, 7)
    return PoseArrayData(stamp_ns, frame_id, poses[:, 0:3], poses[:, 3:7])


def decode_multi_dof_trajectory(data: bytes) -> MultiDofTrajectoryData:
    reader = _Reader(data, "MultiDOFJointTrajectory")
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
    return MultiDofTrajectoryData(stamp_ns, frame_id, names, tuple(points))


MAX_ARRAY_VALUES = 4096
"""A Float64MultiArray with more values (or dimensions) than this is refused before anything is allocated."""


def decode_float64_array_data(data: bytes) -> FloatArray:
    """The data of a std_msgs/Float64MultiArray's CDR bytes (the layout is read past, not checked)."""
    reader = _Reader(data, "Float64MultiArray")
    for _ in range(reader.sequence_count("layout.dim", MAX_POSES)):
        reader.string()
        reader.u32()
        reader.u32()
    reader.u32()  # data_offset
    return reader.doubles(reader.sequence_count("data", MAX_ARRAY_VALUES))
