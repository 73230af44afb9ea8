"""One exception base for the project, with specific subclasses."""


class AnymalLqrError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(AnymalLqrError, ValueError):
    """A configuration field or command has an invalid value; the message names the field."""


class ModelError(AnymalLqrError):
    """The robot model could not be loaded or does not have the expected structure."""
