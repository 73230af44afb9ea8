"""``plan_scene.Marker`` lists as visualization_msgs/MarkerArray CDR bytes (rosbags' Jazzy typestore): what the bag
recorder writes and the viewer node publishes on /viewer/plan_markers.

Each array starts with a DELETEALL marker, so a viewer drops the previous cycle's markers (a leg that landed
has no swing path any more) before it draws these."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from anymal_lqr.viewer.plan_scene import FRAME, Marker
from anymal_lqr.viewer.transforms import jazzy_typestore

MARKER_ARRAY_TYPE = "visualization_msgs/msg/MarkerArray"
DELETE_ALL = 3


def marker_array_cdr_reference(markers: list[Marker], stamp_ns: int) -> bytes:
    """``marker_array_cdr`` through rosbags' message classes: its oracle in the tests (some 2 ms per array)."""
    store = jazzy_typestore()
    t = store.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000,
                                                                              nanosec=stamp_ns % 1_000_000_000),
                                      frame_id=FRAME)
    pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                       orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
    empty_image = t["sensor_msgs/msg/CompressedImage"](header=header, format="", data=_empty_bytes())
    mesh_file = t["visualization_msgs/msg/MeshFile"](filename="", data=_empty_bytes())
    zero = t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
    point, color, vector = t["geometry_msgs/msg/Point"], t["std_msgs/msg/ColorRGBA"], t["geometry_msgs/msg/Vector3"]

    def marker(ns: str, marker_id: int, kind: int, action: int, points: list[Any], rgba: tuple[float, ...],
               scale: tuple[float, float, float]) -> Any:
        return t["visualization_msgs/msg/Marker"](
            header=header, ns=ns, id=marker_id, type=kind, action=action, pose=pose,
            scale=vector(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
            color=color(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3])), lifetime=zero,
            frame_locked=False, points=points, colors=[], texture_resource="", texture=empty_image,
            uv_coordinates=[], text="", mesh_resource="", mesh_file=mesh_file, mesh_use_embedded_materials=False)

    out = [marker("", 0, 0, DELETE_ALL, [], (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))]
    for m in markers:
        out.append(marker(m.namespace, m.marker_id, int(m.kind), 0,
                          [point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in m.points], m.rgba, m.scale))
    return bytes(store.serialize_cdr(t[MARKER_ARRAY_TYPE](markers=out), MARKER_ARRAY_TYPE))


def _empty_bytes() -> Any:
    return np.zeros(0, dtype=np.uint8)


class _CdrBuffer:
    """Little-endian CDR (XCDR1, alignment counted after the 4-byte encapsulation header)."""

    def __init__(self) -> None:
        self.out = bytearray(b"\x00\x01\x00\x00")

    def align(self, size: int) -> None:
        self.out += b"\x00" * (-(len(self.out) - 4) % size)

    def pack(self, fmt: str, size: int, *values: Any) -> None:
        self.align(size)
        self.out += struct.pack("<" + fmt, *values)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self.pack("I", 4, len(raw))
        self.out += raw


def marker_array_cdr(markers: list[Marker], stamp_ns: int) -> bytes:
    """The MarkerArray of ``markers`` (frame ``odom``, identity poses, lifetime 0), stamped ``stamp_ns``, written
    field by field (some 0.1 ms for a trot's dozen markers; equal to ``marker_array_cdr_reference``)."""
    sec, nanosec = stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000
    buf = _CdrBuffer()
    buf.pack("I", 4, len(markers) + 1)

    def marker(ns: str, marker_id: int, kind: int, action: int, points: np.ndarray,
               rgba: tuple[float, ...], scale: tuple[float, float, float]) -> None:
        buf.pack("iI", 4, sec, nanosec)
        buf.string(FRAME)
        buf.string(ns)
        buf.pack("iii", 4, marker_id, kind, action)
        buf.pack("7d", 8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        buf.pack("3d", 8, *(float(x) for x in scale))
        buf.pack("4f", 4, *(float(x) for x in rgba))
        buf.pack("iI", 4, 0, 0)  # lifetime
        buf.pack("?", 1, False)  # frame_locked
        buf.pack("I", 4, len(points))
        if len(points):
            buf.align(8)
            buf.out += np.ascontiguousarray(points, dtype="<f8").tobytes()
        buf.pack("I", 4, 0)  # colors
        buf.string("")  # texture_resource
        buf.pack("iI", 4, sec, nanosec)  # texture.header
        buf.string(FRAME)
        buf.string("")  # texture.format
        buf.pack("I", 4, 0)  # texture.data
        buf.pack("I", 4, 0)  # uv_coordinates
        buf.string("")  # text
        buf.string("")  # mesh_resource
        buf.string("")  # mesh_file.filename
        buf.pack("I", 4, 0)  # mesh_file.data
        buf.pack("?", 1, False)  # mesh_use_embedded_materials

    marker("", 0, 0, DELETE_ALL, np.zeros((0, 3)), (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for m in markers:
        marker(m.namespace, m.marker_id, int(m.kind), 0, m.points, m.rgba, m.scale)
    return bytes(buf.out)
