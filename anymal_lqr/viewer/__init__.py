"""What viewers (Foxglove, rviz2) draw: the robot's /tf tree and /robot_description (``transforms``), the plan as
markers (``plan_scene``, ``ros_markers``) and the live Foxglove stream's content (``foxglove_scene``).

Imports the package root, ``planning``, ``control`` (the friction pyramid's shape); rosbags' typestore for the CDR."""
