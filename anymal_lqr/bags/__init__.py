"""ROS 2 bags without ROS: writing and reading (rosbags), the decoded run, plots and video.

Imports the package root, ``planning`` and ``sim``.
"""
