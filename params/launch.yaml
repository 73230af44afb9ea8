# Launch description of the anymal_lqr node graph, read by `anymal-lqr-launch` (it stands in for
# `ros2 launch`, which has no PyPI wheel). Each entry is one node process:
#
#   name               one of emulator, footstep_mpc, trajectory_generator, controller, or the optional
#                      bridge (zenoh link to `anymal-lqr operator`; `anymal-lqr-launch --bridge` adds it)
#   ros_args           extra ROS arguments, appended after `--params-file PARAMS` and before the
#                      launcher's own `-p mode:=... -p use_sim_time:=true ...`, e.g. ["-p", "lockstep_wait_s:=1.0"]
#   use_sim_time       pass -p use_sim_time:=true (optional, default true). The emulator is the /clock
#                      source: its stepping timer runs on the node clock, which under use_sim_time would
#                      wait for a /clock that only that timer publishes, so it keeps wall time.
#   wait_for_previous  start this node only once every node listed above publishes all of its
#                      schema topics (optional, default false)
#   respawn            restart the node when it dies (optional, default false: a dying node stops
#                      the graph); not for the emulator. Same as `anymal-lqr-launch --respawn NAME`.
#   respawn_max        restarts allowed before the graph is stopped (optional, default 3)
#
#   plugin             optional module:Class of a node class that stands in for the stack's under this name
#                      (e.g. your own controller; it must publish and read the node's schema topics)
#
# containers: processes that host several nodes, as ros2 launch's ComposableNodeContainer. Each node listed
# (and launched) runs in that container, still its own rclpy node with its own name, parameters and topics;
# its messages still go through DDS. A container starts where its first launched node is listed and restarts
# whole if one of its nodes may respawn. `anymal-lqr-launch --layout processes` ignores the containers (one
# process per node); `--standalone NODE` takes one node out of its container. The emulator, the robot, always
# runs alone. One node's crash takes its whole container down.
#
# Nodes start in the order listed. The emulator starts last, once the other three nodes are up, so
# that its first state reaches every subscriber and a lockstep run is deterministic: its own
# start-up check counts subscribers, and the launcher's recorder is one of them.

nodes:
  - name: footstep_mpc
    ros_args: []
  - name: trajectory_generator
    ros_args: []
  - name: controller
    ros_args: []
  - name: emulator
    ros_args: []
    use_sim_time: false
    wait_for_previous: true

containers:
  - name: stack
    nodes: [state_estimator, footstep_mpc, trajectory_generator, controller, viewer]
