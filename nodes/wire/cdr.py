"""The ROS 2 wire format (CDR, little endian) of the 400 Hz streams, written with struct/NumPy (read by
``nodes.wire.cdr_read``).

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
U32 = struct.Struct("<I")
_DOUBLE = struct.Struct("<d")
STAMP = struct.Struct("<iI")
NS_PER_S = 1_000_000_000
ODOMETRY_DOUBLES = 3 + 4 + 36 + 3 + 3 + 36
POSE_COVARIANCE_DIAGONAL = 7 + 7 * np.arange(6)
"""Indices of the pose covariance's diagonal (x, y, z, rotation about x, y, z) among an Odometry's doubles."""
TWIST_COVARIANCE_DIAGONAL = 49 + 7 * np.arange(6)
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
        self.buf.extend(U32.pack(value))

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


@dataclass(slots=True)
class TemplateRead:
    """The contents of bytes of a known layout (``Template.read``): the header stamp [ns] (-1 without a header),
    every double from the first block to the last (with the counts and padding between the blocks, as doubles),
    and each block as a view of that span."""

    stamp_ns: int
    span: FloatArray
    blocks: list[FloatArray]


class Template:
    """The bytes of one message layout with its doubles zeroed, written once; ``fill`` copies it, puts the
    stamp (a header-first message) and returns the copy with a float64 view of each block of doubles.
    ``read`` is the way back for bytes of this very layout; ``times`` are the offsets of the Time or Duration
    fields (8 bytes) an encoder writes besides the header stamp."""

    def __init__(self, writer: _Writer, blocks: list[tuple[int, int]], header: bool = True,
                 times: tuple[int, ...] = ()) -> None:
        self._bytes = bytes(writer.buf)
        self._blocks = blocks  # (byte offset, count of doubles)
        self._header = header
        written = sorted([(4, 4 + STAMP.size)] * header + [(o, o + 8 * n) for o, n in blocks if n]
                         + [(o, o + STAMP.size) for o in times])
        constant, start = [], 0
        for begin, end in written:
            if begin > start:
                constant.append((start, self._bytes[start:begin]))
            start = max(start, end)
        if start < len(self._bytes):
            constant.append((start, self._bytes[start:]))
        self._constant = constant
        """(offset, bytes) of every part no encoder call changes: encapsulation, frame ids, names, counts, padding."""
        doubles = [(o, n) for o, n in blocks if n]
        first = doubles[0][0] if doubles else 0
        self._span = (first, (doubles[-1][0] + 8 * doubles[-1][1] - first) // 8 if doubles else 0)
        """(byte offset, count) of the doubles from the first block to the last: the blocks share one 8-byte phase
        (CDR aligns doubles to 8 after the 4-byte encapsulation), so the counts and padding between them fill
        whole doubles."""
        self._block_slices = [((o - first) // 8, (o - first) // 8 + n) for o, n in doubles]

    def read(self, data: bytes) -> TemplateRead | None:
        """The stamp and the doubles of ``data`` if it has exactly this layout (every byte but the stamp and the
        doubles equal to the template's), else None: the caller reads it field by field
        (``nodes.wire.cdr_read.Reader``),
        which names what is wrong."""
        if len(data) != len(self._bytes) or not all(data.startswith(part, offset) for offset, part in self._constant):
            return None
        stamp_ns = -1
        if self._header:
            sec, nanosec = STAMP.unpack_from(data, 4)
            if nanosec >= NS_PER_S:
                return None
            stamp_ns = sec * NS_PER_S + nanosec
        first, count = self._span
        span = np.frombuffer(data, dtype="<f8", count=count, offset=first).astype(np.float64)
        return TemplateRead(stamp_ns, span, [span[start:stop] for start, stop in self._block_slices])

    def fill(self, stamp_ns: int | None) -> tuple[bytearray, list[FloatArray]]:
        buf = bytearray(self._bytes)
        if stamp_ns is not None:
            STAMP.pack_into(buf, 4, *_stamp_parts(stamp_ns))
        return buf, [np.frombuffer(buf, dtype="<f8", count=count, offset=offset) for offset, count in self._blocks]

    def offset(self, block: int) -> int:
        return self._blocks[block][0]


def _header_writer(frame_id: str) -> _Writer:
    """A writer holding a std_msgs/Header: a zero stamp (``Template.fill`` writes it) and ``frame_id``."""
    writer = _Writer()
    writer.buf.extend(bytes(STAMP.size))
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
        self._template = Template(writer, blocks)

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
        self._template = Template(writer, [(writer.doubles(ODOMETRY_DOUBLES), ODOMETRY_DOUBLES)])

    def encode(self, stamp_ns: int, position: FloatArray, orientation_xyzw: FloatArray, linear: FloatArray,
               angular: FloatArray, pose_variance: FloatArray | None = None,
               twist_variance: FloatArray | None = None) -> bytes:
        buf, (doubles,) = self._template.fill(stamp_ns)
        doubles[0:3] = position
        doubles[3:7] = orientation_xyzw
        doubles[43:46] = linear
        doubles[46:49] = angular
        if pose_variance is not None:
            doubles[POSE_COVARIANCE_DIAGONAL] = pose_variance
        if twist_variance is not None:
            doubles[TWIST_COVARIANCE_DIAGONAL] = twist_variance
        return bytes(buf)


# ---------------------------------------------------------------------------------------------- the plan topics
# The plan and reference messages footstep_mpc and trajectory_generator exchange every cycle. Only the fields
# the graph writes are parameters; the others are written as the messages' defaults (identity orientations,
# zero angular parts), so the bytes equal rclpy's serialisation of the message the conversions build.
def _rows(values: FloatArray, columns: int, name: str) -> FloatArray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != columns:
        raise CdrError(f"{name} must be (n, {columns}), got shape {array.shape}")
    return array


_templates: dict[tuple[object, ...], Template] = {}


def cached_template(key: tuple[object, ...], build: Callable[[], Template]) -> Template:
    template = _templates.get(key)
    if template is None:
        template = _templates[key] = build()
    return template


def vector6_template(frame_id: str) -> Template:
    writer = _header_writer(frame_id)
    return Template(writer, [(writer.doubles(6), 6)])


def pose_array_template(frame_id: str, count: int) -> Template:
    writer = _header_writer(frame_id)
    writer.u32(count)
    offset = writer.doubles(7 * count)
    for k in range(count):  # identity orientations
        _DOUBLE.pack_into(writer.buf, offset + 8 * (7 * k + 6), 1.0)
    return Template(writer, [(offset, 7 * count)])


def multi_dof_template(frame_id: str, joint_names: tuple[str, ...]) -> Template:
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
    duration = len(writer.buf)
    blocks.append((duration, 0))  # time_from_start (sec, nanosec): its offset, written by the encoder
    writer.buf.extend(bytes(STAMP.size))
    return Template(writer, blocks, times=(duration,))


def encode_vector6_stamped(stamp_ns: int, frame_id: str, linear: FloatArray, angular: FloatArray) -> bytes:
    """geometry_msgs/TwistStamped or AccelStamped (one layout: a header and two Vector3)."""
    buf, (doubles,) = cached_template(("vector6", frame_id), lambda: vector6_template(frame_id)).fill(stamp_ns)
    doubles[0:3] = linear
    doubles[3:6] = angular
    return bytes(buf)


def encode_pose_array(stamp_ns: int, frame_id: str, positions: FloatArray) -> bytes:
    """geometry_msgs/PoseArray of ``positions`` (n, 3), each with the identity orientation."""
    points = _rows(positions, 3, "PoseArray positions")
    count = len(points)
    buf, (doubles,) = cached_template(("poses", frame_id, count), lambda: pose_array_template(frame_id,
                                                                                              count)).fill(stamp_ns)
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
    template = cached_template(("multi_dof", frame_id, joint_names), lambda: multi_dof_template(frame_id, joint_names))
    buf, blocks = template.fill(stamp_ns)
    for block, array in zip(blocks[:3], arrays, strict=True):
        block[:] = array.reshape(-1)
    STAMP.pack_into(buf, template.offset(3), *_stamp_parts(time_from_start_ns))
    return bytes(buf)


def float64_array_template(dims: tuple[tuple[str, int, int], ...], data_offset: int, count: int) -> Template:
    writer = _Writer()
    writer.u32(len(dims))
    for label, size, stride in dims:
        writer.string(label)
        writer.u32(size)
        writer.u32(stride)
    writer.u32(data_offset)
    writer.u32(count)
    return Template(writer, [(writer.doubles(count), count)], header=False)


def encode_float64_array(dims: tuple[tuple[str, int, int], ...], data_offset: int, data: FloatArray) -> bytes:
    """std_msgs/Float64MultiArray: layout ``dims`` (label, size, stride) and ``data_offset``, then ``data``."""
    flat = np.asarray(data, dtype=np.float64).reshape(-1)
    template = cached_template(("float64_array", dims, data_offset, flat.size),
                         lambda: float64_array_template(dims, data_offset, flat.size))
    buf, (doubles,) = template.fill(None)  # no header: no stamp to write
    doubles[:] = flat
    return bytes(buf)


IMU_DOUBLES = 4 + 9 + 3 + 9 + 3 + 9
"""orientation, its covariance, angular_velocity, its covariance, linear_acceleration, its covariance."""


def imu_template(frame_id: str) -> Template:
    """sensor_msgs/Imu: a header, then ``IMU_DOUBLES`` doubles."""
    writer = _header_writer(frame_id)
    return Template(writer, [(writer.doubles(IMU_DOUBLES), IMU_DOUBLES)])


def encode_imu(stamp_ns: int, frame_id: str, orientation_xyzw: FloatArray, angular_velocity: FloatArray,
               linear_acceleration: FloatArray) -> bytes:
    """sensor_msgs/Imu with zero covariances."""
    buf, (doubles,) = cached_template(("imu", frame_id), lambda: imu_template(frame_id)).fill(stamp_ns)
    doubles[0:4] = orientation_xyzw
    doubles[13:16] = angular_velocity
    doubles[25:28] = linear_acceleration
    return bytes(buf)


def encode_clock(stamp_ns: int) -> bytes:
    """rosgraph_msgs/Clock."""
    return ENCAPSULATION_CDR_LE + STAMP.pack(*_stamp_parts(stamp_ns))
