"""Experiments on top of the library: the scenarios and the suite behind ``docs/results.md``, the
benchmark and the performance study behind ``docs/performance.md``.

Imports every other layer; nothing in the library imports it.
"""
