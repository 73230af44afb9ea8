"""The plan as viewers draw it: footholds, ZMPs, swing paths, the support polygon, contact forces and friction
pyramids, as a list of ``Marker`` primitives in the odom frame.

``plan_markers`` turns one cycle's plan (``PlanSnapshot``, decoded from the plan topics) into markers;
``nodes.shells.viewer_node`` publishes them as visualization_msgs/MarkerArray (live, /viewer/plan_markers), the bag
recorder writes the same topic at 20 Hz of simulated time, and ``anymal_lqr.viewer.foxglove_scene`` sends them
to Foxglove as a SceneUpdate. Marker kinds carry visualization_msgs/Marker's type numbers.

* footholds: one sphere per swing leg at its Eq. (10) foothold;
* ZMP plan: the current ZMP p0 and the optimal p1..pN of Eqs. (5)-(9), joined in order;
* swing paths: the rest of each swing as the trajectory generator will produce it if the foothold stays
  (``anymal_lqr.planning.swing.planned_swing_path``);
* support polygon: the stance feet, closed (a segment in a trot);
* contact forces: the constraint QP's stance forces (Eq. (12)) as arrows, ``force_scale_m_per_n`` long per N;
* friction pyramids: the 8-sided pyramid inscribed in each stance foot's friction cone, as the QP enforces it
  (``anymal_lqr.control.constraint_qp``), ``cone_height_m`` high.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.control.constraint_qp import PYRAMID_FACES
from anymal_lqr.model import LEGS, Leg
from anymal_lqr.planning.swing import FootReference, SwingConfig, planned_swing_path

FloatArray = NDArray[np.float64]
FRAME = "odom"
LEG_RGBA = {Leg.LF: (0.9, 0.3, 0.2, 1.0), Leg.RF: (0.2, 0.5, 0.9, 1.0),
            Leg.LH: (0.95, 0.7, 0.1, 1.0), Leg.RH: (0.3, 0.75, 0.35, 1.0)}


class MarkerKind(enum.IntEnum):
    """visualization_msgs/Marker type constants."""

    ARROW = 0
    SPHERE = 2
    LINE_STRIP = 4
    LINE_LIST = 5
    SPHERE_LIST = 7
    TRIANGLE_LIST = 11


@dataclass(frozen=True)
class Marker:
    """One primitive in ``FRAME``, identity pose. ``points``: (n, 3) [m] (ARROW: tail, head); ``scale``: the
    visualization_msgs meaning (line width in x; sphere diameters; arrow shaft and head diameters, head length)."""

    namespace: str
    marker_id: int
    kind: MarkerKind
    points: FloatArray
    rgba: tuple[float, float, float, float]
    scale: tuple[float, float, float]


@dataclass(frozen=True)
class PlanSnapshot:
    """One cycle's plan, as the plan topics carry it.

    Attributes:
        stamp_s: the state's time [s].
        stance: (4,) bool in leg order.
        footholds_world: (4, 3) Eq. (10) footholds of swing legs, current FOOT positions of stance legs.
        zmp_world: (N + 1, 3) p0, p1..pN at the ground height.
        swing: swing-leg references one control period ahead (the swing feet of /trajectory_generator/reference).
        swing_elapsed_s: time since lift-off at ``stamp_s`` [s]; swing_duration_s: T_s [s].
        control_period_s: how far ahead the swing references are [s].
        liftoff_height_m: (4,) each leg's foot height when it lifted off (NaN: unknown, the foothold's is used).
        contact_forces_world: (4, 3) the ground's force on each stance foot [N], NaN rows for swing legs, or None.
        friction_coefficient: mu of the controller's cones (with the forces).
    """

    stamp_s: float
    stance: NDArray[np.bool_]
    footholds_world: FloatArray
    zmp_world: FloatArray
    swing: dict[Leg, FootReference]
    swing_elapsed_s: float
    swing_duration_s: float
    control_period_s: float
    liftoff_height_m: FloatArray = field(default_factory=lambda: np.full(4, np.nan))
    contact_forces_world: FloatArray | None = None
    friction_coefficient: float = float("nan")


@dataclass(frozen=True)
class SceneConfig:
    """Sizes of the drawn plan (all ours)."""

    foothold_diameter_m: float = 0.05
    zmp_diameter_m: float = 0.03
    line_width_m: float = 0.01
    swing_samples: int = 16
    force_scale_m_per_n: float = 0.002
    cone_height_m: float = 0.1


def support_polygon(points_xy: FloatArray) -> FloatArray:
    """The stance feet ordered counter-clockwise about their centroid, the first repeated at the end (a closed
    strip); one or two feet are returned as they are."""
    pts = np.asarray(points_xy, dtype=np.float64)
    if len(pts) <= 2:
        return pts.copy()
    centre = pts[:, :2].mean(axis=0)
    order = np.argsort(np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))
    ring = pts[order]
    return np.vstack([ring, ring[:1]])


def friction_pyramid_triangles(apex_world: FloatArray, mu: float, height_m: float) -> FloatArray:
    """(3 * PYRAMID_FACES, 3) triangle vertices of the pyramid the constraint QP enforces about the z normal:
    faces n_k . f_t <= mu cos(pi / 8) f_n at angles 2 pi k / 8, so its edges lie on the cone |f_t| = mu f_n at
    angles (2k + 1) pi / 8, drawn from the foot up to ``height_m``."""
    apex = np.asarray(apex_world, dtype=np.float64)
    angles = (2.0 * np.arange(PYRAMID_FACES) + 1.0) * math.pi / PYRAMID_FACES
    rim = apex + np.column_stack([mu * height_m * np.cos(angles), mu * height_m * np.sin(angles),
                                  np.full(PYRAMID_FACES, height_m)])
    tris = np.empty((3 * PYRAMID_FACES, 3))
    for k in range(PYRAMID_FACES):
        tris[3 * k] = apex
        tris[3 * k + 1] = rim[k]
        tris[3 * k + 2] = rim[(k + 1) % PYRAMID_FACES]
    return tris


def plan_markers(snapshot: PlanSnapshot, swing_config: SwingConfig, config: SceneConfig = SceneConfig()
                 ) -> list[Marker]:
    """The plan of one cycle as markers (namespaces footholds, zmp_plan, swing_path, support_polygon,
    contact_forces, friction_pyramids)."""
    width = config.line_width_m
    markers: list[Marker] = []
    stance_legs = [leg for leg in LEGS if snapshot.stance[int(leg)]]
    swing_legs = [leg for leg in LEGS if not snapshot.stance[int(leg)]]
    for leg in swing_legs:
        markers.append(Marker("footholds", int(leg), MarkerKind.SPHERE, snapshot.footholds_world[int(leg)][None, :],
                              LEG_RGBA[leg], (config.foothold_diameter_m,) * 3))
    zmp = np.asarray(snapshot.zmp_world, dtype=np.float64).reshape(-1, 3)
    markers.append(Marker("zmp_plan", 0, MarkerKind.SPHERE_LIST, zmp, (0.8, 0.2, 0.8, 1.0),
                          (config.zmp_diameter_m,) * 3))
    if len(zmp) >= 2:
        markers.append(Marker("zmp_plan", 1, MarkerKind.LINE_STRIP, zmp, (0.8, 0.2, 0.8, 1.0), (width, 0.0, 0.0)))
    reference_time_s = snapshot.swing_elapsed_s + snapshot.control_period_s
    for leg, reference in snapshot.swing.items():
        foothold = snapshot.footholds_world[int(leg)]
        liftoff = float(snapshot.liftoff_height_m[int(leg)])
        path = planned_swing_path(swing_config, reference, min(reference_time_s, snapshot.swing_duration_s),
                                  snapshot.swing_duration_s, liftoff if math.isfinite(liftoff) else float(foothold[2]),
                                  foothold, config.swing_samples)
        markers.append(Marker("swing_path", int(leg), MarkerKind.LINE_STRIP, path, LEG_RGBA[leg], (width, 0.0, 0.0)))
    if stance_legs:
        feet = snapshot.footholds_world[[int(leg) for leg in stance_legs]]
        ring = support_polygon(feet)
        kind = MarkerKind.LINE_STRIP if len(ring) >= 2 else MarkerKind.SPHERE_LIST
        markers.append(Marker("support_polygon", 0, kind, ring, (0.1, 0.1, 0.1, 1.0),
                              (width, 0.0, 0.0) if kind is MarkerKind.LINE_STRIP else (width,) * 3))
    forces = snapshot.contact_forces_world
    mu = snapshot.friction_coefficient
    if forces is not None:
        for leg in stance_legs:
            force = forces[int(leg)]
            if not np.all(np.isfinite(force)):
                continue
            foot = snapshot.footholds_world[int(leg)]
            markers.append(Marker("contact_forces", int(leg), MarkerKind.ARROW,
                                  np.vstack([foot, foot + config.force_scale_m_per_n * force]), LEG_RGBA[leg],
                                  (0.01, 0.02, 0.03)))
            if math.isfinite(mu) and mu > 0.0:
                markers.append(Marker("friction_pyramids", int(leg), MarkerKind.TRIANGLE_LIST,
                                      friction_pyramid_triangles(foot, mu, config.cone_height_m),
                                      (0.2, 0.8, 0.9, 0.3), (1.0, 1.0, 1.0)))
    return markers
