"""ANYmal B's drives (ANYdrive SEAs): the torque they can apply at a joint speed.

One envelope serves both sides of the robot: the emulated hardware clips the SEA torque to it
(``anymal_lqr.sim.hardware``, whose docstring gives the sources of the values), and the controller's
constraint QP bounds its torques by it (``anymal_lqr.control.constraint_qp``, the torque limits of
Eq. (12)'s QP), so that what the controller asks for is what the drives can give.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TorqueLimits:
    """Per joint, the torque a drive can apply now [N m]: ``lower`` <= tau <= ``upper``."""

    lower: FloatArray
    upper: FloatArray

    def ratio(self, torque_nm: FloatArray) -> FloatArray:
        """|tau| over what is available in its direction (a torque where none is available: 1e6)."""
        available = np.where(torque_nm >= 0.0, self.upper, -self.lower)
        return np.abs(torque_nm) / np.maximum(available, 1e-6 * np.max(np.abs(self.upper - self.lower)))


@dataclass(frozen=True)
class TorqueEnvelope:
    """An ANYdrive's torque against its joint speed (module doc): motoring tau_p (1 - |w| / w_max), clipped at 0;
    braking tau_p; ``max_speed_radps`` 0: tau_p either way at any speed."""

    peak_torque_nm: float
    max_speed_radps: float = 0.0

    def limits(self, joint_velocity_radps: FloatArray) -> TorqueLimits:
        w = np.asarray(joint_velocity_radps, dtype=np.float64)
        peak = np.full(w.shape, self.peak_torque_nm)
        if self.max_speed_radps == 0.0:
            return TorqueLimits(-peak, peak)
        motoring = self.peak_torque_nm * np.clip(1.0 - np.abs(w) / self.max_speed_radps, 0.0, 1.0)
        return TorqueLimits(np.where(w < 0.0, -motoring, -peak), np.where(w > 0.0, motoring, peak))
