"""The node shells: each graph node's rclpy class over the core (``anymal_lqr``), what they share (``base``), and
the host that runs one or several of them in a process (``host``, ``main``: ``anymal-lqr-node``)."""
