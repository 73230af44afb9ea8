"""The controller's safe mode: stand on four feet when the planner's references stop coming.

When the footstep_mpc or trajectory_generator node dies or hangs, the controller still has the
state but no fresh gait phase, swing splines or base reference X_d (Eq. (23)). Holding the last
references for long leaves the swing legs frozen in the air, and the robot falls over its two stance
feet. ``SafeStand`` instead

1. lowers every swing foot from where it is to the ground straight below it (a smoothstep over
   ``touchdown_time_s``, ending ``touchdown_depth_m`` below the ground so it really lands),
2. turns each such leg to stance once its time is up (or at once for the stance legs), and
3. brings the base to rest over the middle of the stance feet, level, at the height above the ground
   and the yaw the last reference asked for, with zero desired velocity.

It builds an ordinary ``LocomotionReference``, so the same LQR / projected inverse dynamics /
constraint QP computes the torques; nothing else changes in the controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.base_state import STATE_DIM
from anymal_lqr.errors import ConfigError
from anymal_lqr.model import LEGS, Leg
from anymal_lqr.planning.gait import GaitName, GaitPhase
from anymal_lqr.planning.planner import LocomotionReference, desired_orientation_xyzw, orientation_rpy
from anymal_lqr.planning.swing import FootReference

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SafeStandConfig:
    """Attributes:
    touchdown_time_s: time over which a swing foot is lowered to the ground [s].
    touchdown_depth_m: the lowering ends this far below the ground height [m] (as the swing splines).
    """

    touchdown_time_s: float = 0.15
    touchdown_depth_m: float = 0.02

    def __post_init__(self) -> None:
        if not (math.isfinite(self.touchdown_time_s) and 0.01 <= self.touchdown_time_s <= 1.0):
            raise ConfigError(f"touchdown_time_s={self.touchdown_time_s} must be in [0.01, 1] s")
        if not (math.isfinite(self.touchdown_depth_m) and 0.0 <= self.touchdown_depth_m <= 0.1):
            raise ConfigError(f"touchdown_depth_m={self.touchdown_depth_m} must be in [0, 0.1] m")


def _smoothstep(s: float) -> tuple[float, float, float]:
    """3s^2 - 2s^3 on [0, 1] and its first two derivatives with respect to s."""
    s = min(max(s, 0.0), 1.0)
    return 3 * s**2 - 2 * s**3, 6 * s - 6 * s**2, 6 - 12 * s


@dataclass(frozen=True)
class _Lowering:
    start_world: FloatArray
    target_world: FloatArray


class SafeStand:
    """Safe-stand references from the moment ``engage`` is called; see the module docstring."""

    def __init__(self, config: SafeStandConfig) -> None:
        self.config = config
        self.engaged_at_s: float | None = None
        self._ground_m = 0.0
        self._base_z_m = 0.0
        self._yaw = 0.0
        self._lowering: dict[Leg, _Lowering] = {}
        self._stance0 = np.ones(4, dtype=bool)

    @property
    def active(self) -> bool:
        return self.engaged_at_s is not None

    def engage(self, time_s: float, last: LocomotionReference, foot_positions_world: FloatArray) -> None:
        """Start the safe mode from the last references and the measured FOOT-frame positions (4, 3)."""
        cfg = self.config
        self.engaged_at_s = time_s
        stance = last.phase.stance
        self._stance0 = stance.copy()
        self._ground_m = float(np.mean(foot_positions_world[stance, 2])) if stance.any() else 0.0
        self._base_z_m = float(last.base_state_desired[2])  # the planner's height above this ground
        self._yaw = float(last.base_state_desired[5])
        self._lowering = {}
        for leg in LEGS:
            if not stance[int(leg)]:
                start = foot_positions_world[int(leg)].copy()
                target = np.array([start[0], start[1], self._ground_m - cfg.touchdown_depth_m])
                self._lowering[leg] = _Lowering(start, target)

    def release(self) -> None:
        """Leave the safe mode (fresh references are back)."""
        self.engaged_at_s = None
        self._lowering = {}

    def reference(self, time_s: float, base_position_world: FloatArray, com_world: FloatArray,
                  foot_positions_world: FloatArray) -> LocomotionReference:
        """The safe-stand reference at ``time_s`` for the measured base position, CoM and feet."""
        if self.engaged_at_s is None:
            raise RuntimeError("SafeStand.reference called before engage")
        cfg = self.config
        elapsed = time_s - self.engaged_at_s
        stance = self._stance0.copy()
        swing: dict[Leg, FootReference] = {}
        if elapsed < cfg.touchdown_time_s:
            s, ds, dds = _smoothstep(elapsed / cfg.touchdown_time_s)
            rate = 1.0 / cfg.touchdown_time_s
            for leg, low in self._lowering.items():
                delta = low.target_world - low.start_world
                swing[leg] = FootReference(low.start_world + s * delta, ds * rate * delta, dds * rate**2 * delta)
        else:
            stance[:] = True
        stance_feet = foot_positions_world[stance]
        support_middle = stance_feet[:, :2].mean(axis=0)
        x_d = np.zeros(STATE_DIM)
        x_d[0:2] = base_position_world[:2] + (support_middle - com_world[:2])
        x_d[2] = self._base_z_m
        x_d[3:6] = orientation_rpy(desired_orientation_xyzw(0.0, 0.0, self._yaw))
        swing_legs = tuple(leg for leg in LEGS if not stance[int(leg)])
        phase = GaitPhase(stance, swing_legs, 1, max(cfg.touchdown_time_s - elapsed, 0.0), max(elapsed, 0.0), -1,
                          None, cfg.touchdown_time_s, GaitName.STAND)
        return LocomotionReference(phase, x_d, np.zeros(6), swing, foot_positions_world.copy(), np.zeros((0, 2)),
                                   support_middle, None)
