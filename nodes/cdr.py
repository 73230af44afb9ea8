"""The ROS 2 wire format (CDR, little endian) of the 400 Hz streams, written and read with struct/NumPy.

rclpy converts a message between Python and C field by field: publishing an Odometry cost the
emulator some 230 us of CPU here and taking one cost the controller 200 us, several times the
serialisation itself. The graph's 400 Hz messages (/joint_states, /odom, /controller/joint_command)
are therefore published and, in realtime mode, taken as bytes (``Publisher.publish(bytes)``,
``raw=True`` subscriptions). The bytes are the standard messages, equal to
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
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.errors import AnymalLqrError

FloatArray = NDArray[np.float64]
ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
NS_PER_S = 1_000_000_000
ODOMETRY_DOUBLES = 3 + 4 + 36 + 3 + 3 + 36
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


def _put(buf: bytearray, offset: int, values: FloatArray, count: int, name: str) -> None:
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.size != count:
        raise CdrError(f"{name} has {array.size} values, the encoder was built for {count}")
    np.frombuffer(buf, dtype="<f8", count=count, offset=offset)[:] = array


class JointStateEncoder:
    """sensor_msgs/JointState with fixed ``frame_id`` and ``names``; each of position, velocity and
    effort either has one value per name or is empty (``sizes``), as in a torque command."""

    def __init__(self, frame_id: str, names: tuple[str, ...], sizes: tuple[int, int, int]) -> None:
        writer = _Writer()
        writer.buf.extend(bytes(_STAMP.size))
        writer.string(frame_id)
        writer.u32(len(names))
        for name in names:
            writer.string(name)
        self.sizes = sizes
        self._offsets = []
        for count in sizes:
            writer.u32(count)
            self._offsets.append(writer.doubles(count))
        self._template = bytes(writer.buf)

    def encode(self, stamp_ns: int, position: FloatArray, velocity: FloatArray, effort: FloatArray) -> bytes:
        buf = bytearray(self._template)
        _STAMP.pack_into(buf, 4, *_stamp_parts(stamp_ns))
        for field, values, offset, count in zip(("position", "velocity", "effort"), (position, velocity, effort),
                                                self._offsets, self.sizes, strict=True):
            if count:
                _put(buf, offset, values, count, f"JointState.{field}")
        return bytes(buf)


class OdometryEncoder:
    """nav_msgs/Odometry with fixed frames and zero covariances."""

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        writer = _Writer()
        writer.buf.extend(bytes(_STAMP.size))
        writer.string(frame_id)
        writer.string(child_frame_id)
        self._offset = writer.doubles(ODOMETRY_DOUBLES)
        self._template = bytes(writer.buf)

    def encode(self, stamp_ns: int, position: FloatArray, orientation_xyzw: FloatArray, linear: FloatArray,
               angular: FloatArray) -> bytes:
        buf = bytearray(self._template)
        _STAMP.pack_into(buf, 4, *_stamp_parts(stamp_ns))
        doubles = np.frombuffer(buf, dtype="<f8", count=ODOMETRY_DOUBLES, offset=self._offset)
        doubles[0:3] = position
        doubles[3:7] = orientation_xyzw
        doubles[43:46] = linear
        doubles[46:49] = angular
        return bytes(buf)


# ---------------------------------------------------------------------------------------------- reading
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

    def stamp_ns(self) -> int:
        self._need(_STAMP.size)
        sec, nanosec = _STAMP.unpack_from(self.data, self.pos)
        self.pos += _STAMP.size
        if nanosec >= NS_PER_S:
            raise CdrError(f"{self.what}: header.stamp.nanosec={nanosec} is not below 1e9")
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


def header_stamp_ns(data: bytes) -> int:
    """``header.stamp`` [ns] of a message whose first field is a std_msgs/Header, read from its first bytes."""
    return _Reader(data, "a header-first message").stamp_ns()


def decode_joint_state(data: bytes) -> JointStateData:
    reader = _Reader(data, "JointState")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    names = tuple(reader.string() for _ in range(reader.sequence_count("name", MAX_JOINTS)))
    arrays = [reader.doubles(reader.sequence_count(field, MAX_JOINTS)) for field in ("position", "velocity", "effort")]
    return JointStateData(stamp_ns, frame_id, names, *arrays)


def decode_odometry(data: bytes) -> OdometryData:
    reader = _Reader(data, "Odometry")
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    child_frame_id = reader.string()
    doubles = reader.doubles(ODOMETRY_DOUBLES)
    return OdometryData(stamp_ns, frame_id, child_frame_id, doubles[0:3], doubles[3:7], doubles[43:46],
                        doubles[46:49])
