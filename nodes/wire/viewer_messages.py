"""The plan topics of one cycle -> ``anymal_lqr.viewer.plan_scene.PlanSnapshot``: shared by the viewer node (live
/viewer/plan_markers and Foxglove) and the bag recorder (the derived /viewer/plan_markers)."""

from __future__ import annotations

from typing import Any

import numpy as np

import msgs_schema
from anymal_lqr.model import LEGS
from anymal_lqr.viewer.plan_scene import PlanSnapshot
from nodes.wire import plan_messages as pm

PLAN_TOPICS = (msgs_schema.GAIT_PHASE, msgs_schema.FOOTHOLDS, msgs_schema.ZMP_PLAN, msgs_schema.REFERENCE)
"""The topics of one stamp a snapshot needs (the contact forces come separately: realtime publishes them less
often)."""
MARKER_PERIOD_NS = 50_000_000
"""The bag's /viewer/plan_markers: the states stamped on this grid of simulated time (20 Hz)."""


class LiftoffHeights:
    """Each leg's foot height when it last stood (from the footholds, which carry a stance leg's FOOT position):
    the height a swing started from, for ``planned_swing_path``. NaN until the leg was seen in stance."""

    def __init__(self) -> None:
        self.heights = np.full(len(LEGS), np.nan)

    def update(self, stance: np.ndarray, footholds_world: np.ndarray) -> np.ndarray:
        """Note this cycle's stance feet; the heights to use for this cycle's swing legs."""
        stance = np.asarray(stance, dtype=bool)
        self.heights[stance] = footholds_world[stance, 2]
        return self.heights.copy()


def plan_snapshot(msgs: dict[str, Any], contact_forces: Any | None, liftoff: LiftoffHeights,
                  control_period_s: float) -> PlanSnapshot:
    """The snapshot of the ``PLAN_TOPICS`` messages of one stamp (messages or CDR bytes) and the newest
    /controller/contact_forces (or None). Raises ``conversions.MessageError`` for a malformed message."""
    stamp_s, phase = pm.gait_phase_from_msg(msgs[msgs_schema.GAIT_PHASE])
    footholds = pm.footholds_from_msg(msgs[msgs_schema.FOOTHOLDS])
    p0, plan, ground = pm.zmp_plan_from_msg(msgs[msgs_schema.ZMP_PLAN])
    zmp = np.column_stack([np.vstack([p0.reshape(1, 2), plan.reshape(-1, 2)]), np.full(1 + len(plan), ground)])
    swing = pm.reference_from_msg(msgs[msgs_schema.REFERENCE]).swing
    forces, mu = None, float("nan")
    if contact_forces is not None:
        _, mu, forces = pm.contact_forces_from_msg(contact_forces)
    return PlanSnapshot(stamp_s, phase.stance.copy(), footholds, zmp, swing, phase.swing_elapsed_s,
                        phase.swing_duration_s, control_period_s, liftoff.update(phase.stance, footholds),
                        forces, mu)

