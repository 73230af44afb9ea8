"""One exception base for the project, with specific subclasses."""

from __future__ import annotations

import enum
from typing import TypeVar

Choice = TypeVar("Choice", bound=enum.Enum)


class AnymalLqrError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(AnymalLqrError, ValueError):
    """A configuration field or command has an invalid value; the message names the field."""


class ModelError(AnymalLqrError):
    """The robot model could not be loaded or does not have the expected structure."""


def parse_choice(choices: type[Choice], value: object, field: str) -> Choice:
    """``value`` (a member or its value) as a member of the enum ``choices``; a ConfigError naming ``field``
    and the valid values otherwise."""
    try:
        return choices(value)
    except ValueError:
        names = ", ".join(repr(c.value) for c in choices)
        raise ConfigError(f"{field}={value!r} is not known; choose {names}") from None
