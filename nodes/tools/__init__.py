"""Tools around the graph: the soak run, the graph's floor benchmark, the teleop, the bag recorder."""
