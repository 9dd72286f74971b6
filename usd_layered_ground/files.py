"""Writing a file whole or not at all: under a temporary name beside it, then renamed over it.

Every file the package writes in one go goes through :func:`atomic_write`: the
reports, the images of ``usdlayer preview`` and ``usdlayer maps``, the stage
``usdlayer init`` writes and the merge of region files. A reader never sees half
a file, and a failure (or Ctrl-C) leaves the old file, if any, as it was and no
temporary file behind. Two writers keep their own: a bake's partial file, which
outlives a failed run on purpose (``--resume`` continues it), and the Blender
add-on (``dcc/blender.py``), which cannot import this package.

A leaf: it imports nothing of the package, so every stage may use it.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, *, temp: str | os.PathLike | None = None) -> Iterator[str]:
    """Write ``path`` whole or not at all: the block writes the temporary file it is
    given, which then replaces ``path`` (``os.replace``: atomic within a filesystem).

    ``temp`` names the temporary file (it must not exist, or be free to overwrite:
    USD's ``Sdf.Layer.CreateNew`` wants a new name with the output's extension);
    by default it is a fresh hidden name in ``path``'s folder, ``.{stem}.XXXX{suffix}``,
    made with the usual permissions (0666 less the umask, as ``open`` gives), not
    ``mkstemp``'s private ones, and without touching the process's umask.
    An exception in the block or in the rename removes the temporary file and
    propagates; the caller maps it to its own error.

        with atomic_write(out) as tmp:
            image.write(tmp)
    """
    path = Path(path)
    tmp = os.fspath(temp) if temp is not None else _fresh(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _fresh(path: Path) -> str:
    """A new empty file beside ``path``: ``.{stem}.XXXXXXXX{suffix}``, the extension kept
    (it picks the format an image or a USD layer is written in)."""
    folder = path.parent.resolve()
    while True:
        tmp = folder / f".{path.stem}.{secrets.token_hex(4)}{path.suffix}"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return str(tmp)
