"""The simulated world: the MuJoCo hardware emulator, its seeded faults, the in-process loop and the
metrics of a run.

Imports the package root, ``planning`` and ``control``.
"""
