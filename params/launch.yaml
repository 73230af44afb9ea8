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
