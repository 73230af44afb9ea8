"""Node classes for fault tests, loaded by a container or a node process as ``NAME=faulty_nodes:Class`` (the
launcher puts this folder on the nodes' PYTHONPATH through the test's environment)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from nodes.shells.controller_node import ControllerNode

FAULT_AFTER_CYCLES_ENV = "ANYMAL_TEST_FAULT_AFTER_CYCLES"
FAULT_ONCE_ENV = "ANYMAL_TEST_FAULT_ONCE_FILE"


class InjectedFault(RuntimeError):
    """The bug a faulty node has."""


class RaisingController(ControllerNode):
    """The stack's controller, raising ``InjectedFault`` in its control step once it has controlled
    ``$ANYMAL_TEST_FAULT_AFTER_CYCLES`` states (default 200). With ``$ANYMAL_TEST_FAULT_ONCE_FILE`` set it raises
    only while that file does not exist, and creates it: a respawned one controls on."""

    def _control(self, *args: Any, **kwargs: Any) -> None:
        if self.cycles >= int(os.environ.get(FAULT_AFTER_CYCLES_ENV, "200")):
            once = os.environ.get(FAULT_ONCE_ENV)
            if once is None or not Path(once).exists():
                if once is not None:
                    Path(once).touch()
                raise InjectedFault(f"injected fault after {self.cycles} cycles")
        super()._control(*args, **kwargs)
