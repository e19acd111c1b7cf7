"""The project's exceptions.

Bad input in Python raises ``ValueError`` (or a subclass of it, so callers need not import
anything); the command line turns these into one line on stderr and exit status 2.
"""


class VinjectorError(Exception):
    """Base of vinjector's own errors."""


class UsageError(VinjectorError, ValueError):
    """A value given on the command line or in a file is not what was expected."""


class ModelRangeError(VinjectorError, ValueError):
    """An input lies outside the range the physics model is valid for."""
