"""Gait scheduler: which legs swing, the support phase s and the remaining swing time t0 (Sec. II).

A gait alternates two support phases of equal length T_s (instant switching, as the MPC of
Sec. II.A assumes). Pacing starts with ``transition_steps`` trot steps during which the planner
narrows the stance to the pacing width: the paper needs a transition motion to start pacing
(Sec. IV.E, Fig. 10); switching back to trot widens the stance again over as many trot steps
(``FootstepPlanner``). ``support_sign`` is the paper's s of Eq. (9): +1 while the *left* leg of the
pair that contains LF is in stance (LF+RH for trot, LF+LH for pace), -1 in the other phase.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.errors import ConfigError, parse_choice
from anymal_lqr.model import LEGS, Leg


class GaitName(str, enum.Enum):
    TROT = "trot"
    PACE = "pace"
    STAND = "stand"

    @classmethod
    def parse(cls, value: str | GaitName) -> GaitName:
        return parse_choice(cls, value, "gait")


# Legs swinging in phase 0 and phase 1 of each gait; phase 0 has LF in stance (s = +1).
SWING_PAIRS: dict[GaitName, tuple[tuple[Leg, Leg], tuple[Leg, Leg]]] = {
    GaitName.TROT: ((Leg.RF, Leg.LH), (Leg.LF, Leg.RH)),
    GaitName.PACE: ((Leg.RF, Leg.RH), (Leg.LF, Leg.LH)),
}


@dataclass(frozen=True)
class GaitConfig:
    """Timing of the gait.

    Attributes:
        gait: trot, pace or stand.
        swing_duration_s: T_s, the length of one support phase [s] (paper: 0.3 trot, 0.22 pace,
            i.e. a 0.44 s pacing period).
        start_delay_s: time spent standing before the first lift-off [s].
        transition_steps: trot steps before pacing starts (ignored for trot and stand).
    """

    gait: GaitName = GaitName.TROT
    swing_duration_s: float = 0.3
    start_delay_s: float = 0.5
    transition_steps: int = 8

    def __post_init__(self) -> None:
        object.__setattr__(self, "gait", GaitName.parse(self.gait))
        if not (math.isfinite(self.swing_duration_s) and 0.05 <= self.swing_duration_s <= 2.0):
            raise ConfigError(f"swing_duration_s={self.swing_duration_s} must be in [0.05, 2.0] s")
        if not (math.isfinite(self.start_delay_s) and self.start_delay_s >= 0.0):
            raise ConfigError(f"start_delay_s={self.start_delay_s} must be finite and >= 0")
        if isinstance(self.transition_steps, bool) or not isinstance(self.transition_steps, int):
            raise ConfigError(f"transition_steps={self.transition_steps!r} must be an int")
        if not 0 <= self.transition_steps <= 100:
            raise ConfigError(f"transition_steps={self.transition_steps} must be in [0, 100]")

    @property
    def period_s(self) -> float:
        return 2.0 * self.swing_duration_s


@dataclass(frozen=True)
class GaitPhase:
    """The gait at one instant.

    Attributes:
        stance: (4,) bool, True for legs in stance, in ``Leg`` order.
        swing_legs: the legs in swing (empty while standing).
        support_sign: s of Eq. (9), +1 or -1.
        remaining_swing_s: t0 of Eq. (6), time until the next touchdown [s].
        swing_elapsed_s: time since the last lift-off [s].
        step_index: number of completed support phases since walking started (-1 before).
        transition_fraction: during the trot steps that lead into pacing, how far the transition
            has progressed, in (0, 1]; None otherwise.
        swing_duration_s: T_s of the gait this phase belongs to.
        gait: the gait this phase belongs to.
    """

    stance: NDArray[np.bool_]
    swing_legs: tuple[Leg, ...]
    support_sign: int
    remaining_swing_s: float
    swing_elapsed_s: float
    step_index: int
    transition_fraction: float | None = None
    swing_duration_s: float = 0.3
    gait: GaitName = GaitName.TROT

    @property
    def stance_legs(self) -> tuple[Leg, ...]:
        return tuple(leg for leg in LEGS if self.stance[int(leg)])


class GaitScheduler:
    """Time-based phase of the gait given by ``GaitConfig``."""

    def __init__(self, config: GaitConfig) -> None:
        self.config = config

    def phase(self, time_s: float) -> GaitPhase:
        cfg = self.config
        ts = cfg.swing_duration_s
        walking_time = time_s - cfg.start_delay_s
        if cfg.gait is GaitName.STAND or walking_time < 0.0:
            remaining = ts if cfg.gait is GaitName.STAND else min(ts, -walking_time)
            return GaitPhase(np.ones(4, dtype=bool), (), 1, remaining, 0.0, -1, None, ts, cfg.gait)
        step_index = int(math.floor(walking_time / ts + 1e-9))
        elapsed = max(0.0, walking_time - step_index * ts)
        phase = step_index % 2
        transition = None
        gait = cfg.gait
        if gait is GaitName.PACE and step_index < cfg.transition_steps:
            gait = GaitName.TROT
            transition = (step_index + 1) / cfg.transition_steps
        swing = SWING_PAIRS[gait][phase]
        stance = np.ones(4, dtype=bool)
        for leg in swing:
            stance[int(leg)] = False
        return GaitPhase(
            stance, swing, 1 if phase == 0 else -1, ts - elapsed, elapsed, step_index, transition, ts, cfg.gait
        )
