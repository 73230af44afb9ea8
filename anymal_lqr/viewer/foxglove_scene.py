"""The live Foxglove stream's messages (foxglove-sdk's own schemas, no ROS types): the transform tree, the robot's
link primitives and the plan markers as ``foxglove.messages`` objects. ``nodes.shells.viewer_node`` logs them on the
channels msgs_schema lists under ``foxglove_channels``.

* ``frame_transforms``: a ``TransformTree``'s transforms (static and moving) as one FrameTransforms;
* ``LinkPrimitive`` / ``link_primitives``: each URDF link's collision boxes, cylinders and spheres, in the link's
  frame, drawn by ``robot_scene`` (entities frame-locked to their links, so the transforms move them);
* ``plan_scene``: ``plan_scene.Marker`` lists as one SceneEntity per namespace, frame odom.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from foxglove import messages as fm
from numpy.typing import NDArray

from anymal_lqr.model import urdf_path
from anymal_lqr.viewer.plan_scene import FRAME, Marker, MarkerKind
from anymal_lqr.viewer.transforms import VISUAL_RGBA, Transform, rpy_quaternion

FloatArray = NDArray[np.float64]
ROBOT_RGBA = tuple(float(x) for x in VISUAL_RGBA.split())


@dataclass(frozen=True)
class LinkPrimitive:
    """One collision primitive of a link: ``kind`` box (size = edges), cylinder (size = diameter, diameter,
    length; axis z) or sphere (size = diameter x 3), at ``xyz`` / ``quaternion_xyzw`` in the link frame [m]."""

    link: str
    kind: str
    size: tuple[float, float, float]
    xyz: FloatArray
    quaternion_xyzw: FloatArray


def link_primitives(urdf_text: str | None = None) -> list[LinkPrimitive]:
    """Every <collision> box, cylinder and sphere of the URDF (meshes are skipped)."""
    root = ET.fromstring(urdf_text if urdf_text is not None else Path(urdf_path()).read_text())
    out: list[LinkPrimitive] = []
    for link in root.iter("link"):
        for collision in link.findall("collision"):
            origin = collision.find("origin")
            xyz = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
            rpy = np.array([float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()])
            geometry = collision.find("geometry")
            if geometry is None:
                continue
            for shape in geometry:
                if shape.tag == "box":
                    size = tuple(float(v) for v in shape.get("size", "0 0 0").split())
                elif shape.tag == "cylinder":
                    d = 2.0 * float(shape.get("radius", "0"))
                    size = (d, d, float(shape.get("length", "0")))
                elif shape.tag == "sphere":
                    size = (2.0 * float(shape.get("radius", "0")),) * 3
                else:
                    continue
                out.append(LinkPrimitive(link.get("name", ""), shape.tag, size, xyz, rpy_quaternion(rpy)))  # type: ignore[arg-type]
    return out


def _timestamp(stamp_ns: int) -> fm.Timestamp:
    return fm.Timestamp(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def _pose(xyz: FloatArray, xyzw: FloatArray) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                   orientation=fm.Quaternion(x=float(xyzw[0]), y=float(xyzw[1]), z=float(xyzw[2]), w=float(xyzw[3])))


def _color(rgba: tuple[float, ...]) -> fm.Color:
    return fm.Color(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


_IDENTITY = (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))


def frame_transforms(transforms: list[Transform], stamp_ns: int) -> fm.FrameTransforms:
    stamp = _timestamp(stamp_ns)
    return fm.FrameTransforms(transforms=[
        fm.FrameTransform(timestamp=stamp, parent_frame_id=t.parent, child_frame_id=t.child,
                          translation=fm.Vector3(x=float(t.translation[0]), y=float(t.translation[1]),
                                                 z=float(t.translation[2])),
                          rotation=fm.Quaternion(x=float(t.rotation_xyzw[0]), y=float(t.rotation_xyzw[1]),
                                                 z=float(t.rotation_xyzw[2]), w=float(t.rotation_xyzw[3])))
        for t in transforms])


def robot_scene(primitives: list[LinkPrimitive], stamp_ns: int) -> fm.SceneUpdate:
    """One frame-locked entity per link holding its primitives (id ``robot/<link>``)."""
    by_link: dict[str, list[LinkPrimitive]] = {}
    for p in primitives:
        by_link.setdefault(p.link, []).append(p)
    color = _color(ROBOT_RGBA)
    entities = []
    for link, prims in by_link.items():
        cubes, cylinders, spheres = [], [], []
        for p in prims:
            size = fm.Vector3(x=p.size[0], y=p.size[1], z=p.size[2])
            pose = _pose(p.xyz, p.quaternion_xyzw)
            if p.kind == "box":
                cubes.append(fm.CubePrimitive(pose=pose, size=size, color=color))
            elif p.kind == "cylinder":
                cylinders.append(fm.CylinderPrimitive(pose=pose, size=size, bottom_scale=1.0, top_scale=1.0,
                                                      color=color))
            else:
                spheres.append(fm.SpherePrimitive(pose=pose, size=size, color=color))
        entities.append(fm.SceneEntity(timestamp=_timestamp(stamp_ns), frame_id=link, id=f"robot/{link}",
                                       frame_locked=True, cubes=cubes, cylinders=cylinders, spheres=spheres))
    return fm.SceneUpdate(entities=entities)


def _arrow_orientation(direction: FloatArray) -> FloatArray:
    """(x, y, z, w) of the rotation that takes +x onto ``direction`` (Foxglove arrows point along +x)."""
    x, y, z = (float(v) for v in direction)
    n = math.sqrt(x * x + y * y + z * z)
    s = math.hypot(y, z) / n  # |(1, 0, 0) x d|, the axis being (0, -z, y) / |(y, z)|
    c = x / n
    if s < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0]) if c > 0 else np.array([0.0, 0.0, 1.0, 0.0])
    half = 0.5 * math.atan2(s, c)
    k = math.sin(half) / math.hypot(y, z)
    return np.array([0.0, -z * k, y * k, math.cos(half)])


def plan_scene(markers: list[Marker], stamp_ns: int) -> fm.SceneUpdate:
    """The plan markers, one entity per namespace (id ``plan/<namespace>``); entities of the previous update
    that this one lacks are deleted first (all of them: a deletion of everything before ``stamp_ns``)."""
    stamp = _timestamp(stamp_ns)
    groups: dict[str, dict[str, list[object]]] = {}
    for m in markers:
        g = groups.setdefault(m.namespace, {"spheres": [], "lines": [], "arrows": [], "triangles": []})
        color = _color(m.rgba)
        if m.kind is MarkerKind.SPHERE or m.kind is MarkerKind.SPHERE_LIST:
            for p in m.points:
                g["spheres"].append(fm.SpherePrimitive(pose=_pose(p, _IDENTITY[1]),
                                                       size=fm.Vector3(x=m.scale[0], y=m.scale[1], z=m.scale[2]),
                                                       color=color))
        elif m.kind is MarkerKind.LINE_STRIP or m.kind is MarkerKind.LINE_LIST:
            g["lines"].append(fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineStrip if m.kind is MarkerKind.LINE_STRIP
                else fm.LinePrimitiveLineType.LineList,
                pose=_pose(*_IDENTITY), thickness=m.scale[0], scale_invariant=False,
                points=[fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in m.points], color=color))
        elif m.kind is MarkerKind.ARROW:
            tail, head = m.points[0], m.points[1]
            length = float(np.linalg.norm(head - tail))
            if length <= 0.0:
                continue
            head_length = min(m.scale[2], 0.5 * length)
            g["arrows"].append(fm.ArrowPrimitive(pose=_pose(tail, _arrow_orientation(head - tail)),
                                                 shaft_length=length - head_length, shaft_diameter=m.scale[0],
                                                 head_length=head_length, head_diameter=m.scale[1], color=color))
        elif m.kind is MarkerKind.TRIANGLE_LIST:
            g["triangles"].append(fm.TriangleListPrimitive(
                pose=_pose(*_IDENTITY), points=[fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                                                for p in m.points], color=color))
    entities = [fm.SceneEntity(timestamp=stamp, frame_id=FRAME, id=f"plan/{ns}", **g)  # type: ignore[arg-type]
                for ns, g in groups.items()]
    deletion = fm.SceneEntityDeletion(timestamp=stamp, type=fm.SceneEntityDeletionType.All, id="")
    return fm.SceneUpdate(deletions=[deletion], entities=entities)
