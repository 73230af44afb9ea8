"""The controller half of the paper (Secs. III-IV): the base dynamics and its linearisation (Eqs. (15)-(21)),
the LQR (Eqs. (22)-(23)), the constraint-space QP, the whole-body controller, the safe stand and one
planner + controller cycle.

Imports the package root and ``planning`` (the references it tracks).
"""
