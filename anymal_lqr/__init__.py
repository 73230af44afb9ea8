"""anymal_lqr: foothold MPC + LQR in projected inverse dynamics for ANYmal B (Xin et al., RA-L 2021).

Pure library: nothing here imports rclpy or ROS message types.
"""

__version__ = "0.1.0"
