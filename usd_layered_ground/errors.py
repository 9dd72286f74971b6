"""One exception tree for everything a user can get wrong or meet.

The CLI maps :class:`UsageError` to exit code 2 and every other
:class:`LayeredGroundError` to exit code 1. Messages name things in USD
notation (``</World/Ball>``, ``@file.usda@``) and say what is allowed.
"""


class LayeredGroundError(Exception):
    """Base of every error this package raises on purpose."""

    exit_code = 1


class UsageError(LayeredGroundError):
    """Bad flags, parameters or paths: nothing was computed or written."""

    exit_code = 2


class ParameterError(UsageError):
    """A parameter value is out of range or of the wrong shape."""


class InputError(LayeredGroundError):
    """The input stage cannot be read or lacks what a bake needs."""


class SceneError(InputError):
    """The stage opened but its ground or colliders are unusable."""


class BakeError(LayeredGroundError):
    """A bake failed while running (bad collider data, a write error)."""
