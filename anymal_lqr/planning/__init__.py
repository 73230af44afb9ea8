"""The planner half of the paper (Sec. II): gait schedule, LIPM (Eqs. (1)-(6)), the foothold MPC
(Eqs. (7)-(9)), footholds and references (Eq. (10)) and swing splines.

Imports only the package root (model, base state, projected dynamics, errors).
"""
