"""One exception tree for everything a user can get wrong or meet, and the warning
that a name was renamed.

The CLI maps :class:`UsageError` to exit code 2 and every other
:class:`LayeredGroundError` to exit code 1. Messages name things in USD
notation (``</World/Ball>``, ``@file.usda@``) and say what is allowed.
"""

import os


class LayeredGroundError(Exception):
    """Base of every error this package raises on purpose."""

    exit_code = 1


class UsageError(LayeredGroundError):
    """Bad flags, parameters or paths: nothing was computed or written."""

    exit_code = 2


class ParameterError(UsageError):
    """A parameter value is out of range or of the wrong shape."""


class RenamedWarning(FutureWarning):
    """A deprecated spelling was used (``--layers``, ``cell=``, a TOML key ``tile``): it
    still works, and the message names the new one (docs/names.md). A FutureWarning, so
    that Python shows it by default, as it is meant for the user of a flag or keyword."""


class InputError(LayeredGroundError):
    """The input stage cannot be read or lacks what a bake needs."""


class SceneError(InputError):
    """The stage opened but its ground or colliders are unusable."""


class BakeError(LayeredGroundError):
    """A bake failed while running (bad collider data, a write error)."""


class ColliderFrameError(SceneError):
    """A collider's data is unusable at one time: a non-finite transform or
    point, a negative radius, no points. ``usdlayer bake --skip-bad-frames``
    ignores the collider at such frames instead of failing."""

    def __init__(self, message: str, *, path: str, time: float):
        super().__init__(message)
        self.path = path
        self.time = time

    def __reduce__(self):  # a region task's error reaches the Dask client whole
        return _rebuild, (type(self), str(self), {"path": self.path, "time": self.time})


class OutputExistsError(UsageError):
    """A file a call would write exists, and replacing it was not asked for. Each caller
    gets its own words: ``str()`` tells a Python caller to pass ``overwrite=True``, and
    :attr:`cli` tells the command line's user to pass ``--overwrite``."""

    def __init__(self, what: str, *, them: bool = False):
        it = "them" if them else "it"
        super().__init__(f"{what} exists; pass overwrite=True to replace {it}")
        self.what, self.them = what, them
        self.cli = f"{what} exists; pass --overwrite to replace {it}"

    def __reduce__(self):
        return _rebuild, (type(self), self.what, {"them": self.them})


def check_replaceable(path, *, overwrite: bool, name: str = "output") -> None:
    """Refuse to write the file ``path`` names (``name`` says what it is in the message):
    UsageError when it is a directory, whatever ``overwrite``; OutputExistsError when it
    exists and ``overwrite`` is false."""
    if os.path.isdir(path):
        raise UsageError(f"{name} @{path}@ is a directory; give a file name")
    if os.path.exists(path) and not overwrite:
        raise OutputExistsError(f"{name} @{path}@")


class OutputLockedError(UsageError):
    """Another bake holds OUT's lock file: nothing was computed or written."""


class ResumeError(UsageError):
    """``--resume`` cannot continue a partial bake: it belongs to another input
    or other parameters, or it is damaged. The partial file is left as it is."""


class EditsError(UsageError):
    """An edits layer (``usdlayer bake --edits``, ``usdlayer edits``) holds an
    edit that does not fit the output contract: nothing was written."""


class WriteError(BakeError):
    """Writing the partial file or moving it onto OUT failed (disk full, I/O).

    ``kept`` tells whether the partial file was kept, rolled back to its last
    checkpoint, for ``--resume``.
    """

    def __init__(self, message: str, *, kept: bool = False):
        super().__init__(message)
        self.kept = kept

    def __reduce__(self):
        return _rebuild, (type(self), str(self), {"kept": self.kept})


class CoverChangedError(WriteError):
    """A tile under the rest cover of a sparse bake (contract v7) changed at frame ``time``:
    no collider's reach holds tile (``row``, ``col``) of layer ``layer``; a re-bake's edits can
    make one change (:mod:`.baking.with_edits` says so)."""

    def __init__(self, message: str, *, layer: int, row: int, col: int, time: float):
        super().__init__(message)
        self.layer, self.row, self.col, self.time = layer, row, col, time

    def __reduce__(self):
        return _rebuild, (type(self), str(self), {"layer": self.layer, "row": self.row, "col": self.col,
                                                  "time": self.time})


class Interrupted(BakeError):
    """The bake stopped on a signal. Exit code 128 + the signal number (130 for
    SIGINT, 143 for SIGTERM), as a shell reports a process killed by it."""

    def __init__(self, message: str, *, signum: int):
        super().__init__(message)
        self.signum = signum
        self.exit_code = 128 + signum

    def __reduce__(self):
        return _rebuild, (type(self), str(self), {"signum": self.signum})


def tf_reason(exc: Exception) -> str:
    """USD's own reason for a Tf error, on one line: the first error's message
    without the C++ function, file and line that precede it."""
    text = " ".join(str(exc).split())
    first = text.split(" Error in '")[0]
    reason = first.split(" : ", 1)[-1].strip().strip("'")
    return (reason or type(exc).__name__)[:300]


def _rebuild(cls, message: str, kw: dict):
    """Unpickle an error whose constructor takes keyword arguments."""
    return cls(message, **kw)
