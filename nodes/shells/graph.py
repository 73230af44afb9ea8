"""Build the four nodes in one process (tests, examples): ``make_graph(context, parameter_overrides)``."""

from __future__ import annotations

from typing import Any

from rclpy.parameter import Parameter

from nodes.shells.bridge_node import BridgeNode
from nodes.shells.controller_node import ControllerNode
from nodes.shells.emulator_node import EmulatorNode
from nodes.shells.footstep_mpc_node import FootstepMpcNode
from nodes.shells.state_estimator_node import StateEstimatorNode
from nodes.shells.trajectory_generator_node import TrajectoryGeneratorNode
from nodes.shells.viewer_node import ViewerNode

NODE_CLASSES = {
    "emulator": EmulatorNode,
    "footstep_mpc": FootstepMpcNode,
    "trajectory_generator": TrajectoryGeneratorNode,
    "controller": ControllerNode,
}
OPTIONAL_NODE_CLASSES = {"bridge": BridgeNode, "state_estimator": StateEstimatorNode, "viewer": ViewerNode}
"""Nodes a launch may add (``msgs_schema.OPTIONAL_NODE_NAMES``); ``anymal-lqr-node`` runs them too."""


def make_graph(context: Any, overrides: dict[str, dict[str, Any]] | None = None,
               estimator: bool = False) -> dict[str, Any]:
    """All four nodes with ``overrides[node]`` as parameter overrides (e.g. {"footstep_mpc": {"command": [...]}});
    ``estimator``: also the state_estimator, with ``state_source: estimator`` for every node."""
    overrides = {name: dict(values) for name, values in (overrides or {}).items()}
    classes = dict(NODE_CLASSES)
    if estimator:
        classes = {"state_estimator": StateEstimatorNode, **classes}
        for name in classes:
            overrides.setdefault(name, {}).setdefault("state_source", "estimator")
    nodes = {}
    for name, cls in classes.items():
        params = [Parameter(k, value=v) for k, v in overrides.get(name, {}).items()]
        nodes[name] = cls(context=context, parameter_overrides=params)
    return nodes
