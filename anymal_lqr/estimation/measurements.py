"""What the robot's sensors report each cycle: the readings the state estimator consumes and the emulator's
sensor model (``anymal_lqr.sim.hardware``) produces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ImuReading:
    """IMU-like measurement of the base (site at the base frame origin, axes of the base frame)."""

    orientation_xyzw: FloatArray
    """Base orientation, body to world, (x, y, z, w)."""
    angular_velocity_body: FloatArray
    """Gyro: base angular velocity in the base frame [rad/s]."""
    linear_acceleration_body: FloatArray
    """Accelerometer: proper acceleration (a - g) in the base frame [m/s^2]; +9.81 z at rest, level."""


@dataclass(frozen=True)
class JointReading:
    """Encoder measurement of the joints (canonical order)."""

    position_rad: FloatArray
    velocity_radps: FloatArray
