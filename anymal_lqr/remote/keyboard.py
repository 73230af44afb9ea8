"""Keyboard driving shared by `anymal-lqr-teleop` (ROS) and `anymal-lqr operator` (zenoh): keys, raw tty.

No ROS import: the operator runs without rclpy.
"""

from __future__ import annotations

import atexit
import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, replace

from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.sim.loop import CommandLimits

KEY_LINEAR_STEP_MPS = 0.1
KEY_YAW_STEP_RADPS = 0.2
KEY_PUSH_FORCE_N = (0.0, 150.0, 0.0)
KEY_GAITS = {"1": "trot", "2": "pace", "3": "stand"}
KEYS_HELP = (
    "w/s: vx +-0.1, a/d: vy +-0.1, q/e: yaw rate +-0.2, space: stop, 1/2/3: trot/pace/stand, "
    "p: push 150 N along +y, x or Ctrl-C: quit"
)


@dataclass(frozen=True)
class KeyState:
    """What the keys have set so far: the velocity command (heading frame), the gait, quit."""

    command: VelocityCommand = VelocityCommand()
    gait: str | None = None
    quit: bool = False


def apply_key(state: KeyState, key: str, limits: CommandLimits) -> tuple[KeyState, str | None]:
    """One key press -> new state and an action ('gait' or 'push'); velocities are clamped to the limits."""
    c = state.command
    steps = {
        "w": (KEY_LINEAR_STEP_MPS, 0, 0),
        "s": (-KEY_LINEAR_STEP_MPS, 0, 0),
        "a": (0, KEY_LINEAR_STEP_MPS, 0),
        "d": (0, -KEY_LINEAR_STEP_MPS, 0),
        "q": (0, 0, KEY_YAW_STEP_RADPS),
        "e": (0, 0, -KEY_YAW_STEP_RADPS),
    }
    if key in steps:
        dvx, dvy, dwz = steps[key]
        moved = VelocityCommand(round(c.vx + dvx, 6), round(c.vy + dvy, 6), round(c.yaw_rate + dwz, 6))
        return replace(state, command=limits.clamp(moved)), None
    if key == " ":
        return replace(state, command=VelocityCommand()), None
    if key in KEY_GAITS:
        return replace(state, gait=KEY_GAITS[key]), "gait"
    if key == "p":
        return state, "push"
    if key in ("x", "X", "\x03", "\x04"):
        return replace(state, quit=True), None
    return state, None


@contextlib.contextmanager
def raw_terminal(fd: int) -> Iterator[None]:
    """Character-at-a-time input without echo; the previous settings come back on exit (also via atexit)."""
    import termios
    import tty

    saved = termios.tcgetattr(fd)

    def restore() -> None:
        with contextlib.suppress(termios.error):
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)

    atexit.register(restore)
    tty.setcbreak(fd)
    try:
        yield
    finally:
        restore()
        atexit.unregister(restore)
