"""The options of one closed-loop run, as ``anymal-lqr run`` takes them and as a sweep varies them.

``RunOptions`` is what a user chooses (command, gait, pushes, friction, planner, controller, hardware, seed, numerics,
and any parameter of the parameter file by its dotted name); ``RunOptions.config`` resolves it against a parameter
file into the ``SimulationConfig`` that ``anymal_lqr.sim.loop.run_simulation`` runs. ``parameter_overrides`` gives a
parameter file with some of its values replaced, checked against the file's own names and types.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, cast

from anymal_lqr.control.controller import BaseControllerKind
from anymal_lqr.errors import ConfigError
from anymal_lqr.model import Numerics
from anymal_lqr.params import NODE_NAMES, ParameterFile, locomotion_parameters, with_friction, with_hardware
from anymal_lqr.planning.planner import PlannerKind, VelocityCommand
from anymal_lqr.sim.loop import Push, SimulationConfig, StateSource

SHARED = "shared"
"""Dotted-name prefix of a parameter of the file's ``/**`` section: it is set in every node that has it."""


def _same_kind(old: Any, new: Any) -> bool:
    if isinstance(old, bool) or isinstance(new, bool):
        return isinstance(old, bool) and isinstance(new, bool)
    if isinstance(old, float):
        return isinstance(new, int | float)
    if isinstance(old, list):
        return isinstance(new, list) and all(_same_kind(o, n) for o, n in zip(old, new, strict=False))
    return type(old) is type(new)


def parameter_overrides(params: ParameterFile, overrides: dict[str, Any]) -> ParameterFile:
    """``params`` with each ``NODE.NAME`` (or ``shared.NAME``: every node) of ``overrides`` set to its value.

    A name the file does not have, or a value of another type than the file's (an int for a float is fine),
    is refused with a ConfigError that names it."""
    nodes = {name: dict(values) for name, values in params.nodes.items()}
    for dotted, value in overrides.items():
        node, _, name = dotted.partition(".")
        targets = [n for n in NODE_NAMES if name in nodes.get(n, {})] if node == SHARED else [node]
        if node != SHARED and node not in NODE_NAMES:
            raise ConfigError(f"parameter {dotted!r}: {node!r} is not a node of the parameter file; use one of "
                              f"{[*NODE_NAMES, SHARED]} followed by the parameter's name")
        if not name or not targets or any(name not in nodes.get(n, {}) for n in targets):
            raise ConfigError(f"parameter {dotted!r}: {params.path} has no parameter {name!r} in "
                              f"{'any node' if node == SHARED else node}")
        for target in targets:
            old = nodes[target][name]
            if not _same_kind(old, value):
                raise ConfigError(f"parameter {dotted!r}: {value!r} is a {type(value).__name__}, the file's value "
                                  f"{old!r} a {type(old).__name__}")
            nodes[target][name] = float(value) if isinstance(old, float) else value
    return ParameterFile(params.path, nodes)


@dataclass(frozen=True)
class RunOptions:
    """One run as a user specifies it; None leaves a choice to the parameter file."""

    duration_s: float = 10.0
    gait: str = "trot"
    command: VelocityCommand = VelocityCommand()
    pushes: tuple[Push, ...] = ()
    friction: float | None = None
    planner: str | None = None
    controller: str | None = None
    hardware: str | None = None
    state_source: str | None = None
    """None: the estimator with the anymal hardware, else the parameter file's."""
    numerics: str | None = None
    """fast (compiled), python (its oracle) or reference (central differences and a fresh CARE)."""
    seed: int = 0
    parameters: tuple[tuple[str, Any], ...] = ()
    """(dotted name, value) of parameter-file values to replace (``parameter_overrides``)."""

    def config(self, params: ParameterFile) -> SimulationConfig:
        """The ``SimulationConfig`` of these options on ``params``."""
        if not (self.duration_s > 0.0):
            raise ConfigError(f"duration_s={self.duration_s!r} must be > 0")
        resolved = locomotion_parameters(parameter_overrides(params, dict(self.parameters)), self.gait)
        if self.friction is not None:
            resolved = with_friction(resolved, self.friction)
        if self.hardware is not None:  # before the controller is read: the QP takes the drives' envelope
            resolved = with_hardware(resolved, self.hardware)
        # controller, planner and state_source are str here: the configs' __post_init__ parse them into enums
        controller = resolved.controller if self.controller is None else replace(
            resolved.controller, kind=cast(BaseControllerKind, self.controller))
        if self.numerics == "reference":
            controller = controller.reference_path()
        elif self.numerics == "fast":
            controller = replace(controller.fast_path(), numerics=Numerics.COMPILED)
        elif self.numerics == "python":
            controller = replace(controller.fast_path(), numerics=Numerics.PYTHON)
        elif self.numerics is not None:
            raise ConfigError(f"numerics={self.numerics!r} must be fast, python or reference")
        planner = resolved.planner if self.planner is None else replace(resolved.planner,
                                                                         kind=cast(PlannerKind, self.planner))
        state_source = self.state_source or ("estimator" if self.hardware == "anymal" else resolved.state_source)
        return SimulationConfig(
            duration_s=self.duration_s,
            command=self.command,
            pushes=self.pushes,
            seed=self.seed,
            planner=planner,
            controller=controller,
            emulator=resolved.emulator,
            estimator=resolved.estimator,
            state_source=cast(StateSource, state_source),
        )
