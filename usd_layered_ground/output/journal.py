"""The save journal: what keeps a crate partial file whole when a save is cut short.

A crate save of a file already on disk appends in place: it writes the new
data over the file's old structural sections (its tail, from the first
section to the end) and then rewrites the 88-byte bootstrap header. A process
killed in between leaves a file whose header points into overwritten bytes.
So before each save, the header and the tail are copied into a *journal*
beside the partial file (``out.partial.usdc.journal``), which is fsynced
(with its folder) before the save begins; once the save is done and the
partial file fsynced, the journal is removed (the fsync and the removal in a
thread while the bake goes on: :meth:`.authoring.Author.save`). Whatever moment a save stops
at, the journal (complete, checked by its digest) puts the file back as it was
at its last checkpoint (:func:`rollback`), and a journal cut short means the
save had not begun. The copy is streamed in chunks of :data:`CHUNK` bytes, so
memory stays bounded whatever the tail's size; it costs the tail's bytes
written once more, and two fsyncs a checkpoint.

The journal names the partial file by its inode: one beside another file
(the partial file replaced since, or a finished bake moved onto OUT) is
dropped unread.

Test hook (for the test suite only; never set in production):
``USDLAYER_TEST_KILL_AT=POINT[:ARG][@N]`` SIGKILLs the saving process the
N-th time (default 1) it reaches POINT inside a save (:func:`point`):
``journal`` (half the journal written), ``journaled`` (the journal durable,
the save not begun), ``saved`` (the save done, not fsynced), ``torn:F`` (at
``saved``, the file first made as a kill partway through the save leaves it:
the old file with the first fraction F of the new bytes written over its
tail, the old header), ``synced`` (the partial fsynced, the journal still
there), ``moved`` (a finished bake moved onto OUT, its journal still there),
``restoring`` (half a rollback written back). With ``USDLAYER_TEST_KILL_ONCE=PATH``
as well, only the process that creates PATH first is killed (a retried region task on
another Dask worker is not). Nothing reads these variables but :func:`point`.
"""

from __future__ import annotations

import hashlib
import os
import signal
import struct
from pathlib import Path

CHUNK = 1 << 20  #: bytes copied at a time
_MAGIC = b"LGJRNL01"
_FIELDS = struct.Struct("<QQQQ")  # inode, old size, tail start, tail length
_DIGEST = 16
_CRATE_MAGIC = b"PXR-USDC"
_BOOTSTRAP = 88  # ident[8], version[8], tocOffset int64, reserved int64[8]
_HOOK, _HOOK_ONCE = "USDLAYER_TEST_KILL_AT", "USDLAYER_TEST_KILL_ONCE"  # (test-only: :func:`point`)
_reached: dict[str, int] = {}


def journal_path(partial: str | os.PathLike) -> Path:
    """The journal of a partial file: its name + ``.journal``, beside it."""
    partial = Path(partial)
    return partial.with_name(partial.name + ".journal")


def crate_tail(path: Path) -> tuple[bytes, int, int] | None:
    """(bootstrap header, start of the first structural section, file size) of a crate file:
    what a save in place overwrites is the header and ``[start, size)``. None when the
    file is missing or no crate file this code understands."""
    try:
        with open(path, "rb") as f:
            head = f.read(_BOOTSTRAP)
            if len(head) < _BOOTSTRAP or head[:8] != _CRATE_MAGIC:
                return None
            toc = struct.unpack_from("<q", head, 16)[0]
            size = os.fstat(f.fileno()).st_size
            if not _BOOTSTRAP <= toc < size:
                return None
            f.seek(toc)
            count = struct.unpack("<Q", f.read(8))[0]
            if count > 64:
                return None
            sections = [struct.unpack("<16sqq", f.read(32)) for _ in range(count)]
            start = min((sec[1] for sec in sections), default=_BOOTSTRAP)
            if not _BOOTSTRAP <= start <= toc:
                return None
            return head, start, size
    except (OSError, struct.error):
        return None


def begin(partial: Path) -> bool:
    """Write the journal of ``partial`` before a save, durably. False (no journal) when
    the file is no crate file on disk: a new file's save writes it whole, then renames
    it into place. Raises OSError when the journal cannot be written (it is removed;
    the partial file is untouched)."""
    got = crate_tail(partial)
    if got is None:
        return False
    head, start, size = got
    jpath = journal_path(partial)
    h = hashlib.blake2b(digest_size=_DIGEST)
    try:
        src = os.open(partial, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        try:
            out = os.open(jpath, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
            try:
                def put(data: bytes) -> None:
                    h.update(data)
                    view = memoryview(data)
                    while view:
                        view = view[os.write(out, view):]

                put(_MAGIC + _FIELDS.pack(os.fstat(src).st_ino, size, start, size - start) + head)
                at, half = start, start + (size - start) // 2
                while at < size:
                    data = os.pread(src, min(CHUNK, size - at, half - at if at < half else CHUNK), at)
                    if not data:
                        raise OSError(f"@{partial}@ ended at byte {at} while its journal was written")
                    put(data)
                    at += len(data)
                    if at == half:
                        point("journal")
                os.write(out, h.digest())
                os.fsync(out)
            finally:
                os.close(out)
        finally:
            os.close(src)
        _sync_folder(jpath)
    except BaseException:
        _unlink(jpath)
        raise
    point("journaled")
    return True


def sync(partial: Path) -> None:
    """fsync the partial file (its save done), before its journal goes."""
    fd = os.open(partial, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def drop(partial: Path) -> None:
    """Remove the journal (the save it guarded is durable). Its removal is not fsynced: a
    journal that comes back after a power loss rolls back one checkpoint more, to a whole
    file still, and the next journal, of the same name, is durable before its save begins."""
    _unlink(journal_path(partial))


def rollback(partial: Path) -> bool:
    """Put ``partial`` back as its journal holds it, then remove the journal; True when it
    was put back. A journal cut short (its save never began) or of another file is just
    removed. Writes only inside the file's old extent, so it needs no free space; a
    rollback cut short is done again from the journal, still there. Raises OSError
    when the file cannot be written."""
    jpath = journal_path(partial)
    if not os.path.lexists(jpath):
        return False
    fields = _check(jpath)
    done = False
    if fields is not None and not os.path.islink(partial) and os.path.isfile(partial):
        ino, size, start, length = fields
        fd = os.open(partial, os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC)
        try:
            if os.fstat(fd).st_ino == ino:
                with open(jpath, "rb") as j:
                    j.seek(len(_MAGIC) + _FIELDS.size)
                    head = j.read(_BOOTSTRAP)
                    at, half = start, start + length // 2
                    while at < size:
                        data = j.read(min(CHUNK, size - at, half - at if at < half else CHUNK))
                        os.pwrite(fd, data, at)
                        at += len(data)
                        if at == half:
                            point("restoring")
                os.ftruncate(fd, size)
                os.pwrite(fd, head, 0)
                os.fsync(fd)
                done = True
        finally:
            os.close(fd)
    drop(partial)
    return done


def _check(jpath: Path) -> tuple[int, int, int, int] | None:
    """The journal's fields when it is complete and its digest holds, else None."""
    h = hashlib.blake2b(digest_size=_DIGEST)
    try:
        with open(jpath, "rb") as j:
            first = j.read(len(_MAGIC) + _FIELDS.size + _BOOTSTRAP)
            if len(first) < len(_MAGIC) + _FIELDS.size + _BOOTSTRAP or first[:len(_MAGIC)] != _MAGIC:
                return None
            fields = _FIELDS.unpack_from(first, len(_MAGIC))
            ino, size, start, length = fields
            if size - start != length or os.fstat(j.fileno()).st_size != len(first) + length + _DIGEST:
                return None
            h.update(first)
            left = length
            while left:
                data = j.read(min(CHUNK, left))
                if not data:
                    return None
                h.update(data)
                left -= len(data)
            return fields if j.read(_DIGEST) == h.digest() else None
    except (OSError, struct.error):
        return None


def _unlink(path: Path) -> bool:
    try:
        os.unlink(path)
        return True
    except FileNotFoundError:
        return False


def _sync_folder(path: Path) -> None:
    try:
        fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # (a folder some filesystems cannot fsync)
    finally:
        os.close(fd)


def point(name: str, partial: Path | None = None, old: tuple[int, int] | None = None) -> None:
    """The test hook (module docstring): SIGKILL this process at ``name`` when
    ``USDLAYER_TEST_KILL_AT`` asks for it. ``partial`` and ``old`` (the tail's start
    and the old size) let ``torn:F`` tear the file at ``saved``. Does nothing unless
    the variable is set."""
    want = os.environ.get(_HOOK)
    if not want:
        return
    what, _, nth = want.partition("@")
    kind, _, arg = what.partition(":")
    if (kind == "torn" and name != "saved") or (kind != "torn" and kind != name):
        return
    _reached[name] = _reached.get(name, 0) + 1
    if _reached[name] != int(nth or 1):
        return
    once = os.environ.get(_HOOK_ONCE)
    if once:
        try:
            os.close(os.open(once, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            return
    if kind == "torn" and partial is not None and old is not None:
        _tear(partial, float(arg or 0.5), *old)
    os.kill(os.getpid(), signal.SIGKILL)


def _tear(partial: Path, fraction: float, start: int, size: int) -> None:
    """Make ``partial`` (just saved) as a save stopped after a fraction of its new bytes
    leaves it: the journal's old tail and header, the first new bytes over them."""
    with open(partial, "rb") as f:
        f.seek(start)
        new = f.read()
    with open(journal_path(partial), "rb") as j:
        j.seek(len(_MAGIC) + _FIELDS.size)
        head, tail = j.read(_BOOTSTRAP), j.read(size - start)
    with open(partial, "r+b") as f:
        f.truncate(size)
        f.seek(start)
        f.write(tail)
        f.seek(start)
        f.write(new[:int(len(new) * fraction)])
        f.seek(0)
        f.write(head)
