"""``anymal-lqr-node NAME [--ros-args ...]``: run one node of the graph, as ``ros2 run`` would; or
``anymal-lqr-node container NAME NODE [--ros-args ... --] NODE ...``: several in one process, as a ROS 2 component
container does, each with its own arguments only (``nodes.shells.host``).

NAME is one of emulator, footstep_mpc, trajectory_generator, controller, or the optional bridge (zenoh link to
``anymal-lqr operator``), state_estimator (with ``state_source: estimator``) and viewer (plan markers, Foxglove).
``NAME=module:Class`` builds that class (a user's own node) under the name NAME instead.
Parameters come from ``--ros-args --params-file params/anymal_lqr.yaml -p name:=value``. Exit codes: 0 after a clean
shutdown (Ctrl-C, SIGTERM), 1 a node raised (the message names it), 2 for bad usage, an invalid or unknown
parameter (the message names it) or a missing robot model.
"""

from __future__ import annotations

import sys

USAGE = ("usage: anymal-lqr-node {emulator,footstep_mpc,trajectory_generator,controller,bridge,state_estimator,viewer}"
         "[=module:Class] [--ros-args ...]\n"
         "       anymal-lqr-node container NAME NODE[=module:Class] [--ros-args ... --] [NODE ...]")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        print(__doc__)
        return 0 if argv else 2
    from nodes.shells.host import CONTAINER, run_container, run_single

    if argv[0] == CONTAINER:
        return run_container(argv[1:])
    return run_single(argv[0], argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
