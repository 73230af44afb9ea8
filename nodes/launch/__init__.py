"""``anymal-lqr-launch``: run the node graph as separate processes, record the run, print a report.

``cli``: the whole launcher, moved here from ``nodes/launch.py`` (split into modules next).
``__main__``: ``python -m nodes.launch`` runs ``cli.main``.
"""
