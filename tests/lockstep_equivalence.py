"""The lockstep graph against the in-process loop (``anymal-lqr run``): what the emulator node applied and where
the base went, step by step, beside ``LocomotionLoop``'s steps for as many cycles."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Steps:
    """Per control step: the joint torques applied and the base position after the step."""

    torques: list[np.ndarray] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)


def record_emulator_steps(emulator: Any) -> Steps:
    """Wrap the emulator node's step: from now on each one appends to the returned ``Steps``."""
    steps = Steps()
    advance = emulator._advance

    def recording_advance() -> None:
        steps.torques.append(emulator.command.copy())
        advance()
        steps.positions.append(emulator.state.base_position_world.copy())

    emulator._advance = recording_advance
    return steps


def loop_steps(loop: Any, count: int) -> Steps:
    """``count`` steps of the in-process loop."""
    steps = Steps()
    for _ in range(count):
        steps.torques.append(loop.step().output.joint_torque)
        steps.positions.append(loop.state.base_position_world.copy())
    return steps


def assert_same_steps(graph: Steps, reference: Steps, tolerance: float = 1e-9) -> None:
    """Torques and positions equal to ``tolerance``, and the comparison not one of zeros."""
    assert len(graph.torques) == len(reference.torques) > 0
    assert np.max(np.abs(np.array(graph.torques) - np.array(reference.torques))) <= tolerance
    assert np.max(np.abs(np.array(graph.positions) - np.array(reference.positions))) <= tolerance
    assert np.max(np.abs(np.array(reference.torques))) > 1.0
