"""The ROS 2 side of anymal_lqr, thin shells over the ``anymal_lqr`` library, in four parts:

``nodes.shells``
    The graph's rclpy nodes (emulator, footstep_mpc, trajectory_generator, controller, state_estimator, viewer,
    bridge), what they share (``base``), and their host (``host``, ``main``: ``anymal-lqr-node``, one node or a
    container of several).
``nodes.wire``
    The messages: CDR encoding and decoding, message <-> core-type conversions, sampling and cycle keys.
``nodes.launch``
    ``anymal-lqr-launch``, in place of ``ros2 launch``: the launch description, the processes, the run recorder.
``nodes.tools``
    The bag recorder, the soak run, the teleop and the graph's floor benchmark.

Imports run one way (``tests/test_layout.py``): the wire needs no other part, the shells only the wire.
"""
