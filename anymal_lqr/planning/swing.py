"""Cubic-spline swing-foot trajectories (Sec. II.B) that keep following the updated foothold.

Horizontal: every control cycle a cubic Hermite segment is rebuilt from the current desired foot
position and velocity to the latest foothold (zero velocity at touchdown), over the remaining
swing time, so the foothold may move during swing (the MPC is re-solved at 400 Hz) without a jump
in the reference. In the last ``freeze_before_touchdown_s`` the target no longer follows the foothold
freely, because a Hermite segment over a vanishing interval would demand unbounded accelerations;
it still moves towards it at at most ``late_retarget_speed_mps`` until ``late_retarget_until_s`` before
touchdown, and is frozen after that (ours). The LIPM makes the touchdown state sensitive to where the
foot lands: at T_s = 0.3 s, every centimetre of CoM offset from the ZMP at touchdown is 0.098 m/s at the
end of that support (omega sinh(omega T_s)), and after a 1 m/s push the CoM moves some 2.5 cm in the
last 25 ms of a swing (docs/robustness.md).

Vertical: cubic pieces, lift-off height -> apex (lift-off height + ``apex_height_m``) at mid
swing, held there until ``max_descent_s`` before touchdown when the swing is longer than
2 ``max_descent_s``, -> foothold height less ``touchdown_depth_m``; zero vertical velocity at the
apex and at both ends.

``sample`` returns the reference one control period ahead, as the paper feeds the controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SwingConfig:
    """Attributes:
    apex_height_m: swing apex above the lift-off height [m].
    freeze_before_touchdown_s: the target stops following the foothold freely this long before touchdown [s].
    late_retarget_speed_mps: after that the target moves horizontally towards the foothold at at most this
        speed [m/s] (0: frozen at once)...
    late_retarget_until_s: ...until this long before touchdown [s] (none at or above freeze_before_touchdown_s).
    touchdown_depth_m: the spline ends this far below the foothold height, so the foot is pressed
        onto the ground, and loaded, when it is switched to stance [m].
    max_descent_s: the descent from the apex takes half the swing, but at most this long [s].
        With the descent stretched over half of a long swing, the feet met (and loaded) the ground
        a fixed fraction of the swing early: about 100 ms at T_s = 0.6 s with a 0.02 m depth. The
        load moved the real ZMP to the next support while the MPC's Eq. (6) still held it at p0;
        over a long step that error grows like sinh(omega T_s), and an in-place trot fell at
        T_s = 0.6 s. Capping the descent keeps the early contact as short as at T_s = 0.3 s.
    """

    apex_height_m: float = 0.08
    freeze_before_touchdown_s: float = 0.05
    touchdown_depth_m: float = 0.01
    max_descent_s: float = 0.15
    late_retarget_speed_mps: float = 0.25
    late_retarget_until_s: float = 0.025

    def __post_init__(self) -> None:
        if not (math.isfinite(self.apex_height_m) and 0.0 < self.apex_height_m <= 0.3):
            raise ConfigError(f"apex_height_m={self.apex_height_m} must be in (0, 0.3] m")
        if not (math.isfinite(self.freeze_before_touchdown_s) and self.freeze_before_touchdown_s >= 0.0):
            raise ConfigError(f"freeze_before_touchdown_s={self.freeze_before_touchdown_s} must be >= 0")
        if not (math.isfinite(self.touchdown_depth_m) and 0.0 <= self.touchdown_depth_m <= 0.1):
            raise ConfigError(f"touchdown_depth_m={self.touchdown_depth_m} must be in [0, 0.1] m")
        if not (math.isfinite(self.max_descent_s) and 0.01 <= self.max_descent_s <= 5.0):
            raise ConfigError(f"max_descent_s={self.max_descent_s} must be in [0.01, 5] s")
        if not (math.isfinite(self.late_retarget_speed_mps) and 0.0 <= self.late_retarget_speed_mps <= 10.0):
            raise ConfigError(f"late_retarget_speed_mps={self.late_retarget_speed_mps} must be in [0, 10] m/s")
        if not (math.isfinite(self.late_retarget_until_s) and 0.0 <= self.late_retarget_until_s <= 1.0):
            raise ConfigError(f"late_retarget_until_s={self.late_retarget_until_s} must be in [0, 1] s")


@dataclass(frozen=True)
class FootReference:
    """Desired foot position [m], velocity [m/s] and acceleration [m/s^2] in the world frame."""

    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray


def hermite(p0: float, v0: float, p1: float, v1: float, duration: float, t: float) -> tuple[float, float, float]:
    """Cubic Hermite segment on [0, duration] evaluated at t: (position, velocity, acceleration)."""
    t = min(max(t, 0.0), duration)
    d = duration
    a2 = (3.0 * (p1 - p0) - (2.0 * v0 + v1) * d) / d**2
    a3 = (2.0 * (p0 - p1) + (v0 + v1) * d) / d**3
    return (
        p0 + v0 * t + a2 * t**2 + a3 * t**3,
        v0 + 2.0 * a2 * t + 3.0 * a3 * t**2,
        2.0 * a2 + 6.0 * a3 * t,
    )


def late_retarget(target: FloatArray, foothold_world: FloatArray, max_step_m: float) -> FloatArray:
    """``target`` moved horizontally towards ``foothold_world`` by at most ``max_step_m`` (height kept)."""
    moved = np.asarray(target, dtype=np.float64).copy()
    delta = np.asarray(foothold_world, dtype=np.float64)[:2] - moved[:2]
    distance = math.hypot(float(delta[0]), float(delta[1]))
    moved[:2] += delta if distance <= max_step_m else delta * (max_step_m / distance)
    return moved


class SwingTrajectory:
    """The swing reference of one foot, from lift-off to touchdown."""

    def __init__(self, config: SwingConfig, liftoff_position: FloatArray, swing_duration_s: float) -> None:
        self.config = config
        self.duration = swing_duration_s
        self.liftoff = np.asarray(liftoff_position, dtype=np.float64).copy()
        self._xy = self.liftoff[:2].copy()
        self._vxy = np.zeros(2)
        self._t = 0.0
        self.target = self.liftoff.copy()

    def sample(self, elapsed_s: float, foothold_world: FloatArray, dt_s: float) -> FootReference:
        """Advance the reference to ``elapsed_s + dt_s`` towards ``foothold_world`` (x, y, z)."""
        cfg = self.config
        remaining = self.duration - self._t
        if remaining > cfg.freeze_before_touchdown_s:
            self.target = np.asarray(foothold_world, dtype=np.float64).copy()
        elif remaining > cfg.late_retarget_until_s and cfg.late_retarget_speed_mps > 0.0:
            self.target = late_retarget(self.target, foothold_world, cfg.late_retarget_speed_mps * dt_s)
        t_next = min(elapsed_s + dt_s, self.duration)
        step = t_next - self._t
        pos = np.empty(3)
        vel = np.empty(3)
        acc = np.empty(3)
        for k in range(2):
            if remaining > 1e-9:
                pos[k], vel[k], acc[k] = hermite(self._xy[k], self._vxy[k], self.target[k], 0.0, remaining, step)
            else:
                pos[k], vel[k], acc[k] = self.target[k], 0.0, 0.0
        half = 0.5 * self.duration
        descent = min(half, cfg.max_descent_s)
        apex = self.liftoff[2] + cfg.apex_height_m
        if t_next <= half:
            pos[2], vel[2], acc[2] = hermite(self.liftoff[2], 0.0, apex, 0.0, half, t_next)
        elif t_next <= self.duration - descent:
            pos[2], vel[2], acc[2] = apex, 0.0, 0.0
        else:
            end_z = self.target[2] - cfg.touchdown_depth_m
            pos[2], vel[2], acc[2] = hermite(apex, 0.0, end_z, 0.0, descent, t_next - (self.duration - descent))
        if step > 0.0:
            self._xy = pos[:2].copy()
            self._vxy = vel[:2].copy()
            self._t = t_next
        return FootReference(pos, vel, acc)


def _hermite_positions(p0: float, v0: float, p1: float, v1: float, duration: float, t: FloatArray) -> FloatArray:
    """``hermite``'s position at each of the times ``t`` (clipped to [0, duration])."""
    t = np.clip(t, 0.0, duration)
    d = duration
    a2 = (3.0 * (p1 - p0) - (2.0 * v0 + v1) * d) / d**2
    a3 = (2.0 * (p0 - p1) + (v0 + v1) * d) / d**3
    return p0 + v0 * t + a2 * t**2 + a3 * t**3


def planned_swing_path(config: SwingConfig, reference: FootReference, reference_time_s: float, swing_duration_s: float,
                       liftoff_height_m: float, foothold_world: FloatArray, samples: int = 16) -> FloatArray:
    """The rest of a swing as ``SwingTrajectory.sample`` will generate it if the foothold stays where it is:
    (samples, 3) world positions from the reference at ``reference_time_s`` after lift-off (its position and
    velocity) to touchdown. Horizontal: the Hermite segment to the foothold over the remaining time; vertical:
    the lift-off -> apex -> foothold profile. For viewers (the plan markers), not for control."""
    if samples < 2:
        raise ValueError(f"samples={samples} must be >= 2")
    remaining = swing_duration_s - reference_time_s
    foothold = np.asarray(foothold_world, dtype=np.float64)
    half = 0.5 * swing_duration_s
    descent = min(half, config.max_descent_s)
    apex = liftoff_height_m + config.apex_height_m
    t = np.linspace(reference_time_s, swing_duration_s, samples)
    path = np.empty((samples, 3))
    for k in range(2):
        path[:, k] = (_hermite_positions(float(reference.position[k]), float(reference.velocity[k]), float(foothold[k]),
                                         0.0, remaining, t - reference_time_s) if remaining > 1e-9 else foothold[k])
    rising, falling = t <= half, t > swing_duration_s - descent
    path[:, 2] = apex
    path[rising, 2] = _hermite_positions(liftoff_height_m, 0.0, apex, 0.0, half, t[rising])
    path[falling & ~rising, 2] = _hermite_positions(apex, 0.0, float(foothold[2]) - config.touchdown_depth_m, 0.0,
                                                    descent, t[falling & ~rising] - (swing_duration_s - descent))
    return path
