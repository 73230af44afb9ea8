"""The remote operator: the zenoh link (payloads, validation, access control), the operator console and
its keyboard.

Imports the package root, ``planning`` and ``sim``.
"""
